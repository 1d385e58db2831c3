add_library(retrace_mine mining.cpp mine_command.cpp)
target_link_libraries(retrace_mine PUBLIC retrace_drivers retrace_platform CLI11::CLI11
  PRIVATE nlohmann_json::nlohmann_json opencv_imgproc opencv_video)
target_compile_definitions(retrace_mine PRIVATE RETRACE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
