# Drivers: camera and CAN interfaces, their backends, and the recording format the replay backends read.
add_library(retrace_drivers
  recording/recording.cpp
  recording/recording_writer.cpp
  camera/replay/replay_camera.cpp
  replay/replay_clock.cpp
  replay/replay_devices.cpp
  can/candump/candump.cpp
  can/candump/candump_bus.cpp
  can/odometry/j1939.cpp
  can/odometry/odometry.cpp
  can/odometry/signals.cpp
  can/bit_field.cpp
  can/dbc/dbc.cpp
  can/socketcan/socketcan_bus.cpp
  can/slcan/slcan.cpp
  can/slcan/slcan_bus.cpp
  device/reconnect.cpp
  camera/convert.cpp
  camera/live_options.cpp
  camera/v4l2/v4l2_camera.cpp
)
target_link_libraries(retrace_drivers PUBLIC retrace_platform opencv_core opencv_imgcodecs PRIVATE yaml-cpp)
target_link_libraries(retrace_drivers PRIVATE opencv_imgproc)

# Optional camera libraries of the live drivers: RETRACE_WITH_<LIB> = AUTO (use if found), ON (fail
# if missing) or OFF. Each found one compiles its driver in and defines RETRACE_<LIB>_ENABLED.
set(RETRACE_WITH_TURBOJPEG AUTO CACHE STRING "libturbojpeg for MJPEG cameras: AUTO, ON or OFF")
set(RETRACE_WITH_ARAVIS AUTO CACHE STRING "Aravis 0.8 for GigE Vision / USB3 Vision cameras: AUTO, ON or OFF")
set(RETRACE_WITH_LIBCAMERA AUTO CACHE STRING "libcamera for CSI cameras: AUTO, ON or OFF")
set(RETRACE_TURBOJPEG_ENABLED OFF)
set(RETRACE_ARAVIS_ENABLED OFF)
set(RETRACE_LIBCAMERA_ENABLED OFF)
foreach(lib TURBOJPEG ARAVIS LIBCAMERA)
  if(lib STREQUAL "TURBOJPEG")
    set(module libturbojpeg)
    set(package libturbojpeg0-dev)
  elseif(lib STREQUAL "ARAVIS")
    set(module aravis-0.8)
    set(package "libaravis-dev libusb-1.0-0-dev")
  else()
    set(module libcamera)
    set(package libcamera-dev)
  endif()
  if(NOT RETRACE_WITH_${lib} STREQUAL "OFF")
    pkg_check_modules(RETRACE_${lib} QUIET IMPORTED_TARGET ${module})
    if(RETRACE_${lib}_FOUND)
      set(RETRACE_${lib}_ENABLED ON)
    elseif(RETRACE_WITH_${lib} STREQUAL "ON")
      message(FATAL_ERROR "RETRACE_WITH_${lib}=ON but ${module} was not found (apt-get install ${package})")
    else()
      message(STATUS "retrace: ${module} not found, its camera support is left out (apt-get install ${package})")
    endif()
  endif()
endforeach()
if(RETRACE_TURBOJPEG_ENABLED)
  target_link_libraries(retrace_drivers PRIVATE PkgConfig::RETRACE_TURBOJPEG)
  target_compile_definitions(retrace_drivers PUBLIC RETRACE_TURBOJPEG_ENABLED=1)
endif()
if(RETRACE_ARAVIS_ENABLED)
  target_sources(retrace_drivers PRIVATE camera/aravis/aravis_camera.cpp)
  target_link_libraries(retrace_drivers PUBLIC PkgConfig::RETRACE_ARAVIS)
  target_compile_definitions(retrace_drivers PUBLIC RETRACE_ARAVIS_ENABLED=1)
endif()
if(RETRACE_LIBCAMERA_ENABLED)
  target_sources(retrace_drivers PRIVATE camera/libcamera/libcamera_camera.cpp)
  target_link_libraries(retrace_drivers PUBLIC PkgConfig::RETRACE_LIBCAMERA)
  target_compile_definitions(retrace_drivers PUBLIC RETRACE_LIBCAMERA_ENABLED=1)
endif()
message(STATUS "retrace: live cameras: v4l2 (MJPEG ${RETRACE_TURBOJPEG_ENABLED}), "
  "aravis ${RETRACE_ARAVIS_ENABLED}, libcamera ${RETRACE_LIBCAMERA_ENABLED}")
set(RETRACE_ARAVIS_ENABLED ${RETRACE_ARAVIS_ENABLED} PARENT_SCOPE)
set(RETRACE_LIBCAMERA_ENABLED ${RETRACE_LIBCAMERA_ENABLED} PARENT_SCOPE)
set(RETRACE_TURBOJPEG_ENABLED ${RETRACE_TURBOJPEG_ENABLED} PARENT_SCOPE)
