# Pipeline: stages, keyframe selection, keyframe database, confidence sharing, map store, sinks.
add_library(retrace_pipeline
  candidate_sources.cpp
  confidence_sharing.cpp
  events.cpp
  ground_check.cpp
  keyframe_database.cpp
  keyframe_selector.cpp
  map_store.cpp
  odometry_source.cpp
  opposite_evidence.cpp
  pipeline.cpp
  pipeline_config.cpp
  run_state.cpp
  stages.cpp
  structure_check.cpp
  verification.cpp
  verifiers.cpp
)
target_link_libraries(retrace_pipeline PUBLIC retrace_platform retrace_models retrace_drivers
  PRIVATE nlohmann_json::nlohmann_json SQLite::SQLite3 opencv_imgproc opencv_imgcodecs opencv_features2d opencv_calib3d)
