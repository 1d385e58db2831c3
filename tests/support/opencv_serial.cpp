// Linked into every test of a ThreadSanitizer build (tests/support/CMakeLists.txt says why).
#include <opencv2/core/utility.hpp>

namespace {
const bool opencv_serial = [] {
  cv::setNumThreads(1);
  return true;
}();
}  // namespace
