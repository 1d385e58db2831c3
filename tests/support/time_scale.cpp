#include "tests/support/time_scale.h"

namespace retrace::testing {

int time_scale() { return RETRACE_TEST_TIME_SCALE; }

}  // namespace retrace::testing
