// IEEE binary16 for storage: _Float16 on x86 (GCC 12), __fp16 on ARM, where GCC 12's C++ has no
// _Float16; both convert to and from float. Internal to pipeline/: the match stage keeps its
// branch vectors in it (pipeline/stages.h), nothing outside the pipeline sees the type.
#pragma once

namespace retrace::pipeline::detail {

#if defined(__aarch64__) || defined(__arm__)
using Half = __fp16;
#else
using Half = _Float16;
#endif

}  // namespace retrace::pipeline::detail
