// Fixed-point requantisation of the int8 engines, exactly gemmlowp's (fixedpoint/fixedpoint.h) and
// TFLite's (MultiplyByQuantizedMultiplier): a real multiplier m > 0 is held as a Q31 integer
// M0 in [2^30, 2^31) and a power of two, m = M0 * 2^(shift - 31), and an int32 accumulator is
// scaled by it with integer operations only. These functions define the int8 reference's
// rounding; docs/quantization.md states them with worked cases. All are pure and constexpr-safe.
#pragma once

#include <cmath>
#include <cstdint>
#include <limits>

namespace retrace::models::int8 {

inline constexpr std::int32_t kInt32Min = std::numeric_limits<std::int32_t>::min();
inline constexpr std::int32_t kInt32Max = std::numeric_limits<std::int32_t>::max();

// round(a * b / 2^31) with ties rounded up (towards +infinity, gemmlowp's nudge then a division
// that truncates towards zero), saturating the one overflowing case a = b = -2^31.
inline std::int32_t saturating_rounding_doubling_high_mul(std::int32_t a, std::int32_t b) {
  if (a == kInt32Min && b == kInt32Min) return kInt32Max;
  const std::int64_t ab = static_cast<std::int64_t>(a) * b;
  const std::int64_t nudge = ab >= 0 ? (std::int64_t{1} << 30) : (1 - (std::int64_t{1} << 30));
  return static_cast<std::int32_t>((ab + nudge) / (std::int64_t{1} << 31));
}

// round(x / 2^exponent), ties away from zero; 0 <= exponent <= 31.
inline std::int32_t rounding_divide_by_pot(std::int32_t x, int exponent) {
  const auto mask = static_cast<std::int32_t>((std::int64_t{1} << exponent) - 1);
  const std::int32_t remainder = x & mask;
  const std::int32_t threshold = (mask >> 1) + (x < 0 ? 1 : 0);
  return (x >> exponent) + (remainder > threshold ? 1 : 0);
}

struct QuantizedMultiplier {
  std::int32_t multiplier = 0;  // M0, Q31, in [2^30, 2^31) (0 for m = 0)
  int shift = 0;                // m = M0 * 2^(shift - 31); > 0 shifts left before the high mul
};

// m = q * 2^shift with q in [0.5, 1) (frexp), M0 = round(q * 2^31). Multipliers below 2^-32
// become 0 (every accumulator would round to 0 anyway); above 2^30 they saturate. m must be >= 0.
inline QuantizedMultiplier quantize_multiplier(double m) {
  if (!(m > 0.0)) return {};
  int shift = 0;
  const double q = std::frexp(m, &shift);
  auto q_fixed = static_cast<std::int64_t>(std::llround(q * 2147483648.0));
  if (q_fixed == (std::int64_t{1} << 31)) {  // q rounded up to 1.0
    q_fixed /= 2;
    ++shift;
  }
  if (shift < -31) return {};
  if (shift > 30) return {kInt32Max, 30};
  return {static_cast<std::int32_t>(q_fixed), shift};
}

// x * m, rounded as gemmlowp: a saturating left shift for shift > 0, the doubling high mul, then
// a rounding right shift for shift < 0.
inline std::int32_t multiply_by_quantized_multiplier(std::int32_t x, QuantizedMultiplier m) {
  const int left = m.shift > 0 ? m.shift : 0;
  const int right = m.shift > 0 ? 0 : -m.shift;
  const std::int64_t shifted = static_cast<std::int64_t>(x) * (std::int64_t{1} << left);
  const auto saturated = static_cast<std::int32_t>(
      shifted > kInt32Max ? kInt32Max : (shifted < kInt32Min ? kInt32Min : shifted));
  return rounding_divide_by_pot(saturating_rounding_doubling_high_mul(saturated, m.multiplier), right);
}

// round(x / scale) + zero_point clamped to [qmin, qmax], ties away from zero (std::lround): how
// a float becomes a quantised value at the fp32 boundaries (the input image, NetVLAD's tensors).
inline int quantize_value(float x, float scale, int zero_point, int qmin, int qmax) {
  const float scaled = x / scale;
  // Clamped in float first so lround never sees a value outside long's range (or NaN).
  const float bounded = std::fmax(std::fmin(scaled, 1e9F), -1e9F);
  const long q = std::lround(bounded) + zero_point;
  return static_cast<int>(q < qmin ? qmin : (q > qmax ? qmax : q));
}

}  // namespace retrace::models::int8
