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
)
target_link_libraries(retrace_drivers PUBLIC retrace_platform opencv_core opencv_imgcodecs PRIVATE yaml-cpp)
