# `retrace record` and `retrace run` on Aravis' fake camera and a replayed CAN log.
if(RETRACE_ARAVIS_ENABLED)
  retrace_test(vehicle_record_test SOURCES record_test.cpp LIBS retrace_vehicle opencv_imgproc)
  retrace_test(vehicle_run_test SOURCES run_test.cpp LIBS retrace_vehicle nlohmann_json::nlohmann_json)
  target_compile_definitions(vehicle_run_test PRIVATE RETRACE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  retrace_test(vehicle_record_kill_test SOURCES record_kill_test.cpp LIBS retrace_drivers opencv_imgcodecs)
  target_compile_definitions(vehicle_record_kill_test PRIVATE RETRACE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
endif()
# `retrace run` with a rig of replayed cameras (no hardware or Aravis needed).
retrace_test(vehicle_rig_run_test SOURCES rig_run_test.cpp LIBS nlohmann_json::nlohmann_json)
target_compile_definitions(vehicle_rig_run_test PRIVATE RETRACE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
