add_library(retrace_platform
  buffer_pool.cpp
  clock.cpp
  config.cpp
  geometry.cpp
  log.cpp
  telemetry.cpp
  text.cpp
)
target_link_libraries(retrace_platform PUBLIC Eigen3::Eigen spdlog::spdlog fmt::fmt Threads::Threads
  PRIVATE tomlplusplus::tomlplusplus nlohmann_json::nlohmann_json)
