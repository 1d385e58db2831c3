# Pipeline: stages, keyframe selection, keyframe database, confidence sharing, map store, sinks.
add_library(retrace_pipeline
  confidence_sharing.cpp
  events.cpp
  keyframe_database.cpp
  keyframe_selector.cpp
)
target_link_libraries(retrace_pipeline PUBLIC retrace_platform PRIVATE nlohmann_json::nlohmann_json)
