#include "pipeline/keyframe_database.h"

#include <algorithm>
#include <cassert>
#include <cmath>
#include <queue>

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#elif defined(__aarch64__)
#include <arm_neon.h>
#if defined(__linux__)
#include <sys/auxv.h>
#endif
#endif

namespace retrace::pipeline {
namespace {

constexpr std::size_t kRowAlignment = 64;

std::size_t padded(int dimension) {
  return (static_cast<std::size_t>(dimension) + kRowAlignment - 1) / kRowAlignment * kRowAlignment;
}

// Chosen once, the best this CPU runs: the CPU does not change under a running process.
const NamedDotInt8Kernel kDot = available_dot_int8_kernels().back();

}  // namespace

bool cpu_has_avx2() {
#if defined(__x86_64__) || defined(__i386__)
  return __builtin_cpu_supports("avx2");
#else
  return false;
#endif
}

bool cpu_has_dotprod() {
#if defined(__aarch64__) && defined(__ARM_FEATURE_DOTPROD)
  return true;  // the whole build assumes it (-march=armv8.2-a+dotprod or later)
#elif defined(__aarch64__) && defined(__linux__)
#ifndef HWCAP_ASIMDDP
  constexpr unsigned long HWCAP_ASIMDDP = 1UL << 20;  // <asm/hwcap.h>, Linux 4.15
#endif
  return (getauxval(AT_HWCAP) & HWCAP_ASIMDDP) != 0;
#else
  return false;
#endif
}

std::vector<NamedDotInt8Kernel> available_dot_int8_kernels() {
  std::vector<NamedDotInt8Kernel> kernels{{"scalar", dot_int8_scalar}};
#if defined(__x86_64__) || defined(__i386__)
  if (cpu_has_avx2()) kernels.push_back({"avx2", dot_int8_avx2});
#elif defined(__aarch64__)
  kernels.push_back({"neon", dot_int8_neon});
#if defined(RETRACE_HAVE_DOT_INT8_NEON_DOTPROD)
  if (cpu_has_dotprod()) kernels.push_back({"neon-dotprod", dot_int8_neon_dotprod});
#endif
#endif
  return kernels;
}

std::int32_t dot_int8_scalar(const std::int8_t* a, const std::int8_t* b, std::size_t n) {
  std::int32_t sum = 0;
  for (std::size_t i = 0; i < n; ++i) sum += static_cast<std::int32_t>(a[i]) * b[i];
  return sum;
}

#if defined(__x86_64__) || defined(__i386__)
__attribute__((target("avx2"))) std::int32_t dot_int8_avx2(const std::int8_t* a, const std::int8_t* b,
                                                            std::size_t n) {
  __m256i acc0 = _mm256_setzero_si256();
  __m256i acc1 = _mm256_setzero_si256();
  for (std::size_t i = 0; i < n; i += 32) {
    const __m256i va = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(a + i));
    const __m256i vb = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(b + i));
    // Widen to int16 so products are exact; madd sums adjacent pairs into int32 (|.| <= 2·128²).
    const __m256i a_lo = _mm256_cvtepi8_epi16(_mm256_castsi256_si128(va));
    const __m256i a_hi = _mm256_cvtepi8_epi16(_mm256_extracti128_si256(va, 1));
    const __m256i b_lo = _mm256_cvtepi8_epi16(_mm256_castsi256_si128(vb));
    const __m256i b_hi = _mm256_cvtepi8_epi16(_mm256_extracti128_si256(vb, 1));
    acc0 = _mm256_add_epi32(acc0, _mm256_madd_epi16(a_lo, b_lo));
    acc1 = _mm256_add_epi32(acc1, _mm256_madd_epi16(a_hi, b_hi));
  }
  const __m256i acc = _mm256_add_epi32(acc0, acc1);
  __m128i sum = _mm_add_epi32(_mm256_castsi256_si128(acc), _mm256_extracti128_si256(acc, 1));
  sum = _mm_hadd_epi32(sum, sum);
  sum = _mm_hadd_epi32(sum, sum);
  return _mm_cvtsi128_si32(sum);
}
#endif

#if defined(__aarch64__)
std::int32_t dot_int8_neon(const std::int8_t* a, const std::int8_t* b, std::size_t n) {
  int32x4_t acc0 = vdupq_n_s32(0);
  int32x4_t acc1 = vdupq_n_s32(0);
  for (std::size_t i = 0; i < n; i += 16) {
    const int8x16_t va = vld1q_s8(a + i);
    const int8x16_t vb = vld1q_s8(b + i);
    // int8 x int8 products fit int16 exactly (|.| <= 128²); pairwise add-accumulate into int32.
    acc0 = vpadalq_s16(acc0, vmull_s8(vget_low_s8(va), vget_low_s8(vb)));
    acc1 = vpadalq_s16(acc1, vmull_high_s8(va, vb));
  }
  return vaddvq_s32(vaddq_s32(acc0, acc1));
}

#if defined(RETRACE_HAVE_DOT_INT8_NEON_DOTPROD)
// Built for SDOT whatever -march says; called only where cpu_has_dotprod() (HWCAP_ASIMDDP).
#if defined(__ARM_FEATURE_DOTPROD)
#define RETRACE_TARGET_DOTPROD
#elif defined(__clang__)
#define RETRACE_TARGET_DOTPROD __attribute__((target("dotprod")))
#else
#define RETRACE_TARGET_DOTPROD __attribute__((target("arch=armv8.2-a+dotprod")))
#endif
RETRACE_TARGET_DOTPROD std::int32_t dot_int8_neon_dotprod(const std::int8_t* a, const std::int8_t* b,
                                                          std::size_t n) {
  int32x4_t acc0 = vdupq_n_s32(0);
  int32x4_t acc1 = vdupq_n_s32(0);
  for (std::size_t i = 0; i < n; i += 32) {
    // Each int32 lane sums four int8 products: exact, like the scalar loop.
    acc0 = vdotq_s32(acc0, vld1q_s8(a + i), vld1q_s8(b + i));
    acc1 = vdotq_s32(acc1, vld1q_s8(a + i + 16), vld1q_s8(b + i + 16));
  }
  return vaddvq_s32(vaddq_s32(acc0, acc1));
}
#undef RETRACE_TARGET_DOTPROD
#endif  // RETRACE_HAVE_DOT_INT8_NEON_DOTPROD
#endif  // __aarch64__

std::string_view KeyframeDatabase::kernel_name() { return kDot.name; }

float quantize_int8(std::span<const float> values, std::span<std::int8_t> codes) {
  assert(codes.size() >= values.size());
  float max_abs = 0;
  for (float v : values) max_abs = std::max(max_abs, std::abs(v));
  if (max_abs == 0) {
    std::fill(codes.begin(), codes.end(), 0);
    return 0;
  }
  const float scale = max_abs / 127.0f;
  for (std::size_t i = 0; i < values.size(); ++i) {
    codes[i] = static_cast<std::int8_t>(std::clamp(std::lround(values[i] / scale), -127L, 127L));
  }
  std::fill(codes.begin() + static_cast<std::ptrdiff_t>(values.size()), codes.end(), 0);
  return scale;
}

KeyframeDatabase::KeyframeDatabase(int dimension) : dimension_(dimension), stride_(padded(dimension)) {}

void KeyframeDatabase::reserve(std::size_t rows) {
  codes_.reserve(rows * stride_);
  scales_.reserve(rows);
  norms_sq_.reserve(rows);
  infos_.reserve(rows);
}

void KeyframeDatabase::add(const KeyframeInfo& info, std::span<const float> descriptor) {
  assert(static_cast<int>(descriptor.size()) == dimension_);
  std::vector<std::int8_t> row(stride_);
  const float scale = quantize_int8(descriptor, row);
  add_quantized(info, std::span<const std::int8_t>(row.data(), static_cast<std::size_t>(dimension_)), scale);
}

void KeyframeDatabase::add_quantized(const KeyframeInfo& info, std::span<const std::int8_t> codes,
                                     float scale) {
  assert(static_cast<int>(codes.size()) == dimension_);
  const std::size_t offset = codes_.size();
  codes_.resize(offset + stride_, 0);
  std::copy(codes.begin(), codes.end(), codes_.begin() + static_cast<std::ptrdiff_t>(offset));
  const std::int32_t self = dot_int8_scalar(codes_.data() + offset, codes_.data() + offset, stride_);
  scales_.push_back(scale);
  norms_sq_.push_back(scale * scale * static_cast<float>(self));
  infos_.push_back(info);
}

std::span<const std::int8_t> KeyframeDatabase::codes(std::size_t row) const {
  return {codes_.data() + row * stride_, static_cast<std::size_t>(dimension_)};
}

std::vector<SearchHit> KeyframeDatabase::search(std::span<const float> query, int top_n,
                                                const SearchFilter& filter) const {
  assert(static_cast<int>(query.size()) == dimension_);
  std::vector<SearchHit> hits;
  if (top_n <= 0 || infos_.empty()) return hits;
  std::vector<std::int8_t> q(stride_);
  const float q_scale = quantize_int8(query, q);
  const float q_norm_sq = q_scale * q_scale * static_cast<float>(dot_int8_scalar(q.data(), q.data(), stride_));

  // A heap of the best top_n so far, ordered by `nearer`, so the farthest kept hit is on top.
  auto nearer = [](const SearchHit& a, const SearchHit& b) {
    return a.distance_sq < b.distance_sq || (a.distance_sq == b.distance_sq && a.row < b.row);
  };
  std::priority_queue<SearchHit, std::vector<SearchHit>, decltype(nearer)> best(nearer);
  const double recent_from = filter.query_s - filter.exclude_recent_m;
  for (std::size_t row = 0; row < infos_.size(); ++row) {
    const KeyframeInfo& info = infos_[row];
    if (info.session == filter.current_session && (filter.earlier_sessions_only || info.s_m > recent_from))
      continue;
    const std::int32_t dot = kDot.kernel(q.data(), codes_.data() + row * stride_, stride_);
    const float d = std::max(0.0f, q_norm_sq + norms_sq_[row] - 2.0f * q_scale * scales_[row] * static_cast<float>(dot));
    const SearchHit hit{row, d};
    if (static_cast<int>(best.size()) < top_n) {
      best.push(hit);
    } else if (nearer(hit, best.top())) {
      best.pop();
      best.push(hit);
    }
  }
  hits.resize(best.size());
  for (std::size_t i = hits.size(); i-- > 0;) {
    hits[i] = best.top();
    best.pop();
  }
  return hits;
}

SearchHit KeyframeDatabase::score_row(std::span<const float> query, std::size_t row) const {
  assert(static_cast<int>(query.size()) == dimension_ && row < infos_.size());
  std::vector<std::int8_t> q(stride_);
  const float q_scale = quantize_int8(query, q);
  const float q_norm_sq =
      q_scale * q_scale * static_cast<float>(dot_int8_scalar(q.data(), q.data(), stride_));
  const std::int32_t dot = kDot.kernel(q.data(), codes_.data() + row * stride_, stride_);
  return {row, std::max(0.0f, q_norm_sq + norms_sq_[row] -
                                  2.0f * q_scale * scales_[row] * static_cast<float>(dot))};
}

}  // namespace retrace::pipeline
