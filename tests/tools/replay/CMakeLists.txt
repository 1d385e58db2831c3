# The events of a stepped replay of forest-small with the shipped models, against checked-in files.
retrace_test(replay_events_test SOURCES replay_events_test.cpp LIBS nlohmann_json::nlohmann_json fmt::fmt FOREST_SMALL)
target_compile_definitions(replay_events_test PRIVATE RETRACE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
# The run summary's text, which scripts read.
retrace_test(run_summary_test SOURCES run_summary_test.cpp LIBS retrace_vehicle)
# Opposite-direction closures from the forward camera on a repeating road, scored by eval loop.
retrace_test(opposite_closures_test SOURCES opposite_closures_test.cpp LIBS nlohmann_json::nlohmann_json fmt::fmt FOREST_SMALL)
target_compile_definitions(opposite_closures_test PRIVATE RETRACE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
