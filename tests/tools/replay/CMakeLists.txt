# The events of a stepped replay of forest-small with the shipped models, against checked-in files.
retrace_test(replay_events_test SOURCES replay_events_test.cpp LIBS nlohmann_json::nlohmann_json fmt::fmt FOREST_SMALL)
target_compile_definitions(replay_events_test PRIVATE RETRACE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
# The run summary's text, which scripts read.
retrace_test(run_summary_test SOURCES run_summary_test.cpp LIBS retrace_vehicle)
# Opposite-direction closures from the forward camera on a repeating road, scored by eval loop.
retrace_test(opposite_closures_test SOURCES opposite_closures_test.cpp LIBS nlohmann_json::nlohmann_json fmt::fmt FOREST_SMALL)
target_compile_definitions(opposite_closures_test PRIVATE RETRACE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
# A full disk under replay --map --events: the run goes on, reports what was lost, exits non-zero.
retrace_test(full_disk_test SOURCES full_disk_test.cpp LIBS nlohmann_json::nlohmann_json fmt::fmt FOREST_SMALL)
target_compile_definitions(full_disk_test PRIVATE RETRACE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
# SIGKILL of replay --map at random moments: the map opens whole and keeps every keyframe whose event was out.
retrace_test(kill_replay_test SOURCES kill_replay_test.cpp LIBS retrace_pipeline nlohmann_json::nlohmann_json fmt::fmt FOREST_SMALL)
target_compile_definitions(kill_replay_test PRIVATE RETRACE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
