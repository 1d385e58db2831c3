retrace_test(pipeline_test
  SOURCES confidence_sharing_test.cpp events_test.cpp keyframe_database_test.cpp keyframe_selector_test.cpp
          match_stage_test.cpp run_state_test.cpp stages_test.cpp verification_test.cpp ground_check_test.cpp
          candidate_sources_test.cpp opposite_evidence_test.cpp structure_check_test.cpp verifiers_test.cpp
  LIBS retrace_pipeline nlohmann_json::nlohmann_json opencv_imgproc opencv_imgcodecs)
retrace_test(map_store_test SOURCES map_store_test.cpp map_store_kill_test.cpp LIBS retrace_pipeline SQLite::SQLite3)
retrace_test(pipeline_run_test SOURCES pipeline_run_test.cpp LIBS retrace_pipeline nlohmann_json::nlohmann_json FOREST_SMALL)
target_compile_definitions(pipeline_run_test PRIVATE RETRACE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
retrace_test(pipeline_faults_test SOURCES pipeline_faults_test.cpp LIBS retrace_pipeline nlohmann_json::nlohmann_json)
