retrace_test(pipeline_test
  SOURCES confidence_sharing_test.cpp events_test.cpp keyframe_database_test.cpp keyframe_selector_test.cpp
  LIBS retrace_pipeline nlohmann_json::nlohmann_json)
