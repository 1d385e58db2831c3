retrace_test(platform_test
  SOURCES bounded_queue_test.cpp buffer_pool_test.cpp config_test.cpp file_io_test.cpp geometry_test.cpp realtime_test.cpp side_thread_test.cpp text_test.cpp
  LIBS retrace_platform)
retrace_test(telemetry_test SOURCES telemetry_test.cpp LIBS retrace_platform nlohmann_json::nlohmann_json)
