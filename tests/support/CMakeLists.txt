add_library(retrace_test_support test_support.cpp)
target_link_libraries(retrace_test_support PUBLIC retrace_platform GTest::gtest)
target_compile_definitions(retrace_test_support PRIVATE RETRACE_FOREST_SMALL_DIR="${RETRACE_FOREST_SMALL}"
  RETRACE_TEST_DATA_DIR="${PROJECT_SOURCE_DIR}/tests/data")
