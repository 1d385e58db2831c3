// Time limits of tests that wait on a `retrace` they started. A cross build's tests run it through
// the emulator (tests/CMakeLists.txt, retrace-emulated), which is 5-30 times slower than the host,
// so those limits are scaled there; natively they are as written.
#pragma once

#include <chrono>

namespace retrace::testing {

// 1 natively; 20 in a build whose programs run through CMAKE_CROSSCOMPILING_EMULATOR.
int time_scale();

inline std::chrono::seconds scaled(std::chrono::seconds limit) { return limit * time_scale(); }

}  // namespace retrace::testing
