retrace_test(eval_metrics_test SOURCES metrics_test.cpp LIBS retrace_eval)
retrace_test(eval_place_test SOURCES eval_place_test.cpp LIBS retrace_eval retrace_models nlohmann_json::nlohmann_json
  FOREST_SMALL)
