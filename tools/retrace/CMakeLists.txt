# Where the program finds its data (plots, configs): the installed share/retrace next to bin/, or
# the source tree for a binary run from this build folder (script_path.h).
file(RELATIVE_PATH RETRACE_DATA_FROM_BINDIR ${CMAKE_INSTALL_FULL_BINDIR} ${CMAKE_INSTALL_FULL_DATADIR}/retrace)
add_library(retrace_paths install_paths.cpp)
target_compile_definitions(retrace_paths PRIVATE RETRACE_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  RETRACE_BINARY_DIR="${PROJECT_BINARY_DIR}" RETRACE_DATA_FROM_BINDIR="${RETRACE_DATA_FROM_BINDIR}"
  RETRACE_INSTALL_DATADIR="${CMAKE_INSTALL_FULL_DATADIR}/retrace")

# The on-vehicle commands' shared parts (record, pipeline setup, signals), a library so tests drive
# `retrace record` in-process (the Aravis fake camera exists only inside the process that enables it).
add_library(retrace_vehicle record.cpp pipeline_setup.cpp stop_signals.cpp)
target_link_libraries(retrace_vehicle PUBLIC retrace_pipeline retrace_drivers retrace_platform CLI11::CLI11)

# The vehicle's subcommands (run, record, replay, model); the tools build adds synth, mine, train,
# eval, quantize, report and bench (main.cpp, RETRACE_TOOLS).
# Busy worker processes for `bench pipeline --interference` (interference.h), a library for its test.
add_library(retrace_interference interference.cpp)
target_link_libraries(retrace_interference PUBLIC retrace_platform)

add_executable(retrace main.cpp replay_command.cpp record_command.cpp run_command.cpp model_command.cpp)
target_link_libraries(retrace PRIVATE retrace_vehicle retrace_interference retrace_pipeline retrace_closure_truth retrace_paths
  retrace_drivers retrace_platform CLI11::CLI11 nlohmann_json::nlohmann_json)
if(RETRACE_TOOLS)
  target_sources(retrace PRIVATE train_command.cpp)
  target_link_libraries(retrace PRIVATE retrace_synth retrace_mine retrace_eval retrace_quantize retrace_bench)
  target_compile_definitions(retrace PRIVATE RETRACE_TOOLS=1)
else()
  target_compile_definitions(retrace PRIVATE RETRACE_TOOLS=0)
endif()
if(RETRACE_ONNX_ENABLED)
  target_link_libraries(retrace PRIVATE retrace_models_onnx)
  target_compile_definitions(retrace PRIVATE RETRACE_ONNX_ENABLED=1)
endif()
