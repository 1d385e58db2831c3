# tests of drivers
retrace_test(drivers_test
  SOURCES candump_test.cpp clock_mapper_test.cpp j1939_test.cpp odometry_test.cpp recording_test.cpp replay_test.cpp
  LIBS retrace_drivers)
retrace_test(undistortion_test SOURCES undistortion_test.cpp LIBS retrace_drivers opencv_imgproc opencv_calib3d)
retrace_test(vehicle_can_test
  SOURCES vehicle/socketcan_test.cpp vehicle/slcan_test.cpp vehicle/dbc_test.cpp vehicle/odometry_signals_test.cpp
  LIBS retrace_drivers)
retrace_test(vehicle_devices_test SOURCES vehicle/open_devices_test.cpp LIBS retrace_drivers)
target_compile_definitions(vehicle_devices_test PRIVATE RETRACE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
retrace_test(vehicle_camera_test
  SOURCES vehicle/v4l2_test.cpp
  LIBS retrace_drivers opencv_imgproc opencv_imgcodecs)
if(RETRACE_ARAVIS_ENABLED)
  retrace_test(vehicle_aravis_test SOURCES vehicle/aravis_test.cpp LIBS retrace_drivers opencv_imgproc FOREST_SMALL
    LOCK gige_loopback)
endif()
if(RETRACE_LIBCAMERA_ENABLED)
  retrace_test(vehicle_libcamera_test SOURCES vehicle/libcamera_test.cpp LIBS retrace_drivers)
endif()
