# Drivers: camera and CAN interfaces, their backends, and the recording format the replay backends read.
add_library(retrace_drivers
  recording/recording.cpp
  recording/recording_writer.cpp
  camera/replay/replay_camera.cpp
  replay/replay_clock.cpp
  replay/replay_devices.cpp
  replay/live_replay.cpp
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
  device/open_devices.cpp
  device/device_kinds.cpp
  camera/convert.cpp
  camera/undistortion.cpp
  camera/live_options.cpp
  camera/v4l2/v4l2_camera.cpp
)
target_link_libraries(retrace_drivers PUBLIC retrace_platform opencv_core opencv_imgcodecs PRIVATE yaml-cpp)
target_link_libraries(retrace_drivers PRIVATE opencv_imgproc opencv_calib3d)

# Optional camera libraries of the live drivers: RETRACE_WITH_<LIB> = AUTO (use if found), ON (fail
# if missing) or OFF. Each found one compiles its driver in and defines RETRACE_<LIB>_ENABLED.
foreach(lib TURBOJPEG ARAVIS LIBCAMERA)
  if(lib STREQUAL "TURBOJPEG")
    set(module libturbojpeg)
    set(package libturbojpeg0-dev)
    set(purpose "libturbojpeg for MJPEG cameras")
  elseif(lib STREQUAL "ARAVIS")
    set(module aravis-0.8)
    set(package "libaravis-dev libusb-1.0-0-dev")
    set(purpose "Aravis 0.8 for GigE Vision / USB3 Vision cameras")
  else()
    set(module libcamera)
    set(package libcamera-dev)
    set(purpose "libcamera for CSI cameras")
  endif()
  retrace_optional_begin(${lib} "${purpose}")
  if(RETRACE_LOOK_FOR)
    pkg_check_modules(RETRACE_${lib} QUIET IMPORTED_TARGET ${module})
  endif()
  retrace_optional_end(${lib} RETRACE_${lib}_FOUND "${module}" "${package}" "its camera support is left out")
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
