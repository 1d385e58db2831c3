// Fixed-point requantization of the int8 engines, exactly gemmlowp's (fixedpoint/fixedpoint.h) and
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
// a float becomes a quantized value at the fp32 boundaries (the input image, NetVLAD's tensors).
inline int quantize_value(float x, float scale, int zero_point, int qmin, int qmax) {
  const float scaled = x / scale;
  // Clamped in float first so lround never sees a value outside long's range (or NaN).
  const float bounded = std::fmax(std::fmin(scaled, 1e9F), -1e9F);
  const long q = std::lround(bounded) + zero_point;
  return static_cast<int>(q < qmin ? qmin : (q > qmax ? qmax : q));
}

// The quantized residual add (TFLite's ADD): both inputs are brought to a common scale of
// 2 * max(s_a, s_b) / 2^20 by multipliers below one, summed in int32 and requantized to the
// output's scale. 20 bits of headroom keep the rounding of each rescale below 2^-12 LSB of the
// output, so the sum is within 1 LSB of round((s_a (q_a - z_a) + s_b (q_b - z_b)) / s_out) + z_out.
inline constexpr int kAddLeftShift = 20;

struct AddRequantization {
  QuantizedMultiplier a;
  QuantizedMultiplier b;
  QuantizedMultiplier out;
  int zero_a = 0;
  int zero_b = 0;
  int zero_out = 0;
  int qmin = -128;
  int qmax = 127;
};

// The multipliers of an add with input scales s_a, s_b and output scale s_out (all > 0).
inline AddRequantization add_requantization(float s_a, int zero_a, float s_b, int zero_b, float s_out,
                                            int zero_out, int qmin, int qmax) {
  const double twice_max = 2.0 * std::fmax(static_cast<double>(s_a), static_cast<double>(s_b));
  AddRequantization r;
  r.a = quantize_multiplier(static_cast<double>(s_a) / twice_max);
  r.b = quantize_multiplier(static_cast<double>(s_b) / twice_max);
  r.out = quantize_multiplier(twice_max / (static_cast<double>(std::int64_t{1} << kAddLeftShift) * s_out));
  r.zero_a = zero_a;
  r.zero_b = zero_b;
  r.zero_out = zero_out;
  r.qmin = qmin;
  r.qmax = qmax;
  return r;
}

// One element of the add: exact integer arithmetic, the int8 reference's definition.
inline int add_quantized(int q_a, int q_b, const AddRequantization& r) {
  const std::int32_t a = multiply_by_quantized_multiplier((q_a - r.zero_a) * (1 << kAddLeftShift), r.a);
  const std::int32_t b = multiply_by_quantized_multiplier((q_b - r.zero_b) * (1 << kAddLeftShift), r.b);
  const int v = r.zero_out + multiply_by_quantized_multiplier(a + b, r.out);
  return v < r.qmin ? r.qmin : (v > r.qmax ? r.qmax : v);
}

}  // namespace retrace::models::int8
