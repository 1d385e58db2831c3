retrace_test(models_test
  SOURCES network_test.cpp model_file_test.cpp pose_scaling_test.cpp reference_ops_test.cpp
          reference_engine_test.cpp
  LIBS retrace_models opencv_core)
