add_library(retrace_eval metrics.cpp place_eval.cpp eval_command.cpp)
target_link_libraries(retrace_eval PUBLIC retrace_mine retrace_models retrace_drivers retrace_platform CLI11::CLI11
  PRIVATE nlohmann_json::nlohmann_json)
target_compile_definitions(retrace_eval PRIVATE RETRACE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
