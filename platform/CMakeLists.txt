add_library(retrace_platform
  buffer_pool.cpp
  clock.cpp
  config.cpp
  file_io.cpp
  geometry.cpp
  planar_pose.cpp
  realtime.cpp
  log.cpp
  service_notify.cpp
  side_thread.cpp
  telemetry.cpp
  text.cpp
)
target_link_libraries(retrace_platform PUBLIC Eigen3::Eigen spdlog::spdlog fmt::fmt Threads::Threads
  PRIVATE tomlplusplus::tomlplusplus nlohmann_json::nlohmann_json)

# sd_notify for `retrace run` as a systemd service (platform/service_notify.h): AUTO, ON or OFF.
retrace_optional_begin(SYSTEMD "libsystemd for systemd service notification")
if(RETRACE_LOOK_FOR)
  pkg_check_modules(RETRACE_SYSTEMD QUIET IMPORTED_TARGET libsystemd)
endif()
retrace_optional_end(SYSTEMD RETRACE_SYSTEMD_FOUND "libsystemd" "libsystemd-dev"
  "`retrace run` will not notify systemd")
if(RETRACE_SYSTEMD_ENABLED)
  target_link_libraries(retrace_platform PRIVATE PkgConfig::RETRACE_SYSTEMD)
  target_compile_definitions(retrace_platform PRIVATE RETRACE_SYSTEMD_ENABLED=1)
endif()
message(STATUS "retrace: systemd notification ${RETRACE_SYSTEMD_ENABLED}")
set(RETRACE_SYSTEMD_ENABLED ${RETRACE_SYSTEMD_ENABLED} PARENT_SCOPE)
