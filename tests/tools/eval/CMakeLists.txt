retrace_test(eval_metrics_test SOURCES metrics_test.cpp LIBS retrace_eval)
retrace_test(eval_place_test SOURCES eval_place_test.cpp LIBS retrace_eval retrace_models nlohmann_json::nlohmann_json
  opencv_imgcodecs
  FOREST_SMALL)
retrace_test(eval_tools_test SOURCES eval_tools_test.cpp LIBS retrace_eval retrace_drift fmt::fmt)
retrace_test(eval_loop_cli_test SOURCES eval_loop_cli_test.cpp LIBS retrace_drivers nlohmann_json::nlohmann_json fmt::fmt
  FOREST_SMALL)
retrace_test(eval_closure_truth_test SOURCES closure_truth_test.cpp LIBS retrace_eval)
