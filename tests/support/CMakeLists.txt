add_library(retrace_test_support test_support.cpp time_scale.cpp)
target_link_libraries(retrace_test_support PUBLIC retrace_platform GTest::gtest)
target_compile_definitions(retrace_test_support PRIVATE RETRACE_FOREST_SMALL_DIR="${RETRACE_FOREST_SMALL}"
  RETRACE_TEST_DATA_DIR="${PROJECT_SOURCE_DIR}/tests/data")
# An emulated program runs 5-30x slower (tests/support/time_scale.h). On this file only, so the other
# test sources keep their compile commands (and their ccache entries) in both builds.
if(CMAKE_CROSSCOMPILING_EMULATOR)
  set(RETRACE_TEST_TIME_SCALE 20)
else()
  set(RETRACE_TEST_TIME_SCALE 1)
endif()
set_source_files_properties(time_scale.cpp PROPERTIES COMPILE_DEFINITIONS RETRACE_TEST_TIME_SCALE=${RETRACE_TEST_TIME_SCALE})

# Under ThreadSanitizer every test runs OpenCV on its calling thread, as the pipeline does
# (Pipeline::create: cv::setNumThreads(1)). OpenCV's TBB workers synchronise inside uninstrumented
# libtbb, so TSan reports each image a worker fills and the caller then reads as a race: reports
# about TBB's barriers, not Retrace's (docs/reliability.md, "Sanitizers"). An object library, so
# its static initialiser is linked into every test even though nothing refers to it.
if(RETRACE_SANITIZE MATCHES "thread")
  add_library(retrace_test_opencv_serial OBJECT opencv_serial.cpp)
  target_link_libraries(retrace_test_opencv_serial PUBLIC opencv_core)
endif()
