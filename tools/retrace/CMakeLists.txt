# The on-vehicle commands' shared parts (record, pipeline setup, signals), a library so tests drive
# `retrace record` in-process (the Aravis fake camera exists only inside the process that enables it).
add_library(retrace_vehicle record.cpp pipeline_setup.cpp stop_signals.cpp)
target_link_libraries(retrace_vehicle PUBLIC retrace_pipeline retrace_drivers retrace_platform CLI11::CLI11)

add_executable(retrace main.cpp replay_command.cpp record_command.cpp run_command.cpp train_command.cpp model_command.cpp)
target_link_libraries(retrace PRIVATE retrace_vehicle retrace_pipeline retrace_synth retrace_mine retrace_eval retrace_quantize retrace_bench retrace_drivers retrace_platform CLI11::CLI11 nlohmann_json::nlohmann_json)
target_compile_definitions(retrace PRIVATE RETRACE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
if(RETRACE_ONNX_ENABLED)
  target_link_libraries(retrace PRIVATE retrace_models_onnx)
  target_compile_definitions(retrace PRIVATE RETRACE_ONNX_ENABLED=1)
endif()
