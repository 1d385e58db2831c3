// The int8 path: gemmlowp fixed-point primitives on hand-computed cases, the residual add against
// its real-valued definition, ReLU6's clamp, quantize/dequantize round trips, the int8 reference
// against naive integer convolutions and adds (exact, VGG and MobileNetV2) and against the fp32
// reference (close), quantized MobileNetV2 files, and the loader's refusal of broken int8 files.
#include <cmath>
#include <map>
#include <random>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "models/backbone_graph.h"
#include "models/engine.h"
#include "models/int8/fixed_point.h"
#include "models/int8/int8_engine.h"
#include "models/int8/quantize.h"
#include "models/model_file.h"
#include "models/quantization.h"
#include "models/random_model.h"
#include "models/reference/reference_engine.h"
#include "tests/models/int8_fixture.h"
#include "tests/models/naive.h"
#include "tests/models/tiny_networks.h"
#include "tests/support/test_support.h"

namespace retrace::models::int8 {
namespace {

constexpr std::int32_t k2p30 = std::int32_t{1} << 30;

TEST(FixedPoint, SaturatingRoundingDoublingHighMulRoundsHalfUpAndSaturates) {
  // round(a * b / 2^31): with b = 2^30 that is a / 2.
  EXPECT_EQ(saturating_rounding_doubling_high_mul(100, k2p30), 50);
  EXPECT_EQ(saturating_rounding_doubling_high_mul(1, k2p30), 1);    // 0.5 -> 1
  EXPECT_EQ(saturating_rounding_doubling_high_mul(3, k2p30), 2);    // 1.5 -> 2
  EXPECT_EQ(saturating_rounding_doubling_high_mul(-1, k2p30), 0);   // -0.5 -> 0 (ties towards +inf)
  EXPECT_EQ(saturating_rounding_doubling_high_mul(-3, k2p30), -1);  // -1.5 -> -1
  EXPECT_EQ(saturating_rounding_doubling_high_mul(-5, k2p30), -2);  // -2.5 -> -2
  EXPECT_EQ(saturating_rounding_doubling_high_mul(7, -k2p30), -3);  // -3.5 -> -3
  EXPECT_EQ(saturating_rounding_doubling_high_mul(kInt32Max, kInt32Max), kInt32Max - 1);
  // The one overflow: (-2^31)^2 / 2^31 = 2^31 does not fit.
  EXPECT_EQ(saturating_rounding_doubling_high_mul(kInt32Min, kInt32Min), kInt32Max);
  EXPECT_EQ(saturating_rounding_doubling_high_mul(kInt32Min, kInt32Max), kInt32Min + 1);
}

TEST(FixedPoint, RoundingDivideByPotRoundsHalfAwayFromZero) {
  EXPECT_EQ(rounding_divide_by_pot(5, 1), 3);    // 2.5
  EXPECT_EQ(rounding_divide_by_pot(-5, 1), -3);  // -2.5
  EXPECT_EQ(rounding_divide_by_pot(-3, 1), -2);  // -1.5
  EXPECT_EQ(rounding_divide_by_pot(6, 2), 2);    // 1.5
  EXPECT_EQ(rounding_divide_by_pot(-6, 2), -2);  // -1.5
  EXPECT_EQ(rounding_divide_by_pot(-7, 2), -2);  // -1.75
  EXPECT_EQ(rounding_divide_by_pot(5, 2), 1);    // 1.25
  EXPECT_EQ(rounding_divide_by_pot(-5, 2), -1);  // -1.25
  EXPECT_EQ(rounding_divide_by_pot(12345, 0), 12345);
  EXPECT_EQ(rounding_divide_by_pot(kInt32Max, 31), 1);   // 0.99999...
  EXPECT_EQ(rounding_divide_by_pot(kInt32Min, 31), -1);  // exactly -1
}

TEST(FixedPoint, QuantizeMultiplierIsQ31AndAPowerOfTwo) {
  const auto check = [](double m, std::int32_t multiplier, int shift) {
    const QuantizedMultiplier q = quantize_multiplier(m);
    EXPECT_EQ(q.multiplier, multiplier) << m;
    EXPECT_EQ(q.shift, shift) << m;
  };
  check(0.5, k2p30, 0);
  check(0.75, 1610612736, 0);  // 0.75 * 2^31
  check(1.0, k2p30, 1);
  check(0.25, k2p30, -1);
  check(3.0, 1610612736, 2);
  check(0.0, 0, 0);
  check(1e-12, 0, 0);                           // below 2^-32: every product rounds to 0
  check(1.0 - std::ldexp(1.0, -40), k2p30, 1);  // the mantissa rounds up to 1.0: renormalised
  // m = M0 * 2^(shift - 31) holds to within half a unit of M0.
  for (const double m : {0.0123, 0.9, 1.7e-5, 42.0}) {
    const QuantizedMultiplier q = quantize_multiplier(m);
    EXPECT_NEAR(std::ldexp(static_cast<double>(q.multiplier), q.shift - 31), m,
                std::ldexp(0.5, q.shift - 31));
  }
}

TEST(FixedPoint, MultiplyByQuantizedMultiplierMatchesGemmlowp) {
  EXPECT_EQ(multiply_by_quantized_multiplier(100, quantize_multiplier(0.5)), 50);
  EXPECT_EQ(multiply_by_quantized_multiplier(-3, quantize_multiplier(0.5)), -1);  // -1.5 -> -1
  // Two roundings: 5 * 0.25 = 1.25, but the high mul gives round(2.5) = 3 and then round(1.5) = 2.
  // This is gemmlowp's (and TFLite's) result, so it is the reference's.
  EXPECT_EQ(multiply_by_quantized_multiplier(5, quantize_multiplier(0.25)), 2);
  EXPECT_EQ(multiply_by_quantized_multiplier(-5, quantize_multiplier(0.25)), -1);  // -2.5 -> -2, -1.0 -> -1
  EXPECT_EQ(multiply_by_quantized_multiplier(1000, quantize_multiplier(3.0)), 3000);  // left shift
  // A left shift that overflows saturates before the high mul: (2^31 - 1) * 2^30 / 2^31.
  EXPECT_EQ(multiply_by_quantized_multiplier(k2p30, quantize_multiplier(4.0)), k2p30);
  EXPECT_EQ(multiply_by_quantized_multiplier(-k2p30, quantize_multiplier(4.0)), -k2p30);
  // Large accumulators against the real product.
  std::mt19937_64 rng = retrace::testing::seeded_rng(11);
  std::uniform_int_distribution<std::int32_t> acc(-(1 << 24), 1 << 24);
  std::uniform_real_distribution<double> mult(1e-4, 0.9);
  for (int i = 0; i < 1000; ++i) {
    const std::int32_t x = acc(rng);
    const double m = mult(rng);
    EXPECT_NEAR(multiply_by_quantized_multiplier(x, quantize_multiplier(m)), x * m, 1.0) << x << " * " << m;
  }
}

TEST(FixedPoint, QuantizeValueRoundsHalfAwayAndClamps) {
  EXPECT_EQ(quantize_value(0.25F, 0.5F, 3, -128, 127), 4);   // 0.5 -> 1, + 3
  EXPECT_EQ(quantize_value(-0.25F, 0.5F, 3, -128, 127), 2);  // -0.5 -> -1
  EXPECT_EQ(quantize_value(1000.0F, 0.5F, 0, -128, 127), 127);
  EXPECT_EQ(quantize_value(-1.0F, 0.5F, 0, 0, 255), 0);
  EXPECT_EQ(quantize_value(std::nanf(""), 1.0F, 0, 0, 255), 255);  // NaN saturates, never UB
}

// --- The residual add --------------------------------------------------------------------------

TEST(FixedPoint, AddQuantizedOnHandComputedCases) {
  // Equal unit scales, zero points 0: the plain integer sum, clamped to I8.
  const AddRequantization unit = add_requantization(1.0F, 0, 1.0F, 0, 1.0F, 0, -128, 127);
  EXPECT_EQ(add_quantized(3, 4, unit), 7);
  EXPECT_EQ(add_quantized(-3, 4, unit), 1);
  EXPECT_EQ(add_quantized(100, 100, unit), 127);
  EXPECT_EQ(add_quantized(-100, -100, unit), -128);
  // Zero points are removed from the inputs and added to the output: 0.5 (10 - 2) + 0.25 (-4 - 4)
  // = 2, / 0.5 = 4, + 3.
  const AddRequantization r = add_requantization(0.5F, 2, 0.25F, 4, 0.5F, 3, -128, 127);
  EXPECT_EQ(add_quantized(10, -4, r), 7);
  // The real zero (q = zero point) of both inputs is the output's zero point.
  EXPECT_EQ(add_quantized(2, 4, r), 3);
}

// The definition in fixed_point.h against the real-valued sum it implements,
// round((s_a (q_a - z_a) + s_b (q_b - z_b)) / s_out) + z_out clamped, over random scales (ratios up
// to 50 between the inputs, or powers of two), zero points, U8 and I8 inputs and values.
TEST(FixedPoint, AddQuantizedIsWithinOneLsbOfTheRealSumAndAlmostAlwaysExact) {
  std::mt19937_64 rng = retrace::testing::seeded_rng(12);
  std::uniform_real_distribution<double> log_scale(std::log(1e-3), std::log(1.0));
  std::uniform_real_distribution<double> log_ratio(std::log(1.0 / 50.0), std::log(50.0));
  std::uniform_real_distribution<double> log_out(std::log(0.3), std::log(3.0));
  std::uniform_int_distribution<int> i8(-128, 127);
  std::uniform_int_distribution<int> u8(0, 255);
  std::uniform_int_distribution<int> power(-2, 2);
  std::bernoulli_distribution coin(0.25);
  long cases = 0;
  long exact = 0;
  int worst = 0;
  for (int set = 0; set < 2000; ++set) {
    const auto s_a = static_cast<float>(std::exp(log_scale(rng)));
    // A quarter of the sets relate the scales by powers of two, so real quotients land on ties.
    const bool ties = coin(rng);
    const float s_b = ties ? std::ldexp(s_a, power(rng)) : static_cast<float>(s_a * std::exp(log_ratio(rng)));
    const float s_out = ties ? std::ldexp(std::max(s_a, s_b), power(rng))
                             : static_cast<float>(std::max(s_a, s_b) * std::exp(log_out(rng)));
    const bool a_unsigned = coin(rng);
    const bool b_unsigned = coin(rng);
    const int z_a = a_unsigned ? 0 : i8(rng);
    const int z_b = b_unsigned ? 0 : i8(rng);
    const int z_out = i8(rng);
    const AddRequantization r = add_requantization(s_a, z_a, s_b, z_b, s_out, z_out, -128, 127);
    for (int i = 0; i < 50; ++i) {
      const int q_a = a_unsigned ? u8(rng) : i8(rng);
      const int q_b = b_unsigned ? u8(rng) : i8(rng);
      const double real = static_cast<double>(s_a) * (q_a - z_a) + static_cast<double>(s_b) * (q_b - z_b);
      const double expected = std::clamp(std::round(real / s_out) + z_out, -128.0, 127.0);
      const int got = add_quantized(q_a, q_b, r);
      const int error = std::abs(got - static_cast<int>(expected));
      worst = std::max(worst, error);
      ASSERT_LE(error, 1) << "s_a " << s_a << " z_a " << z_a << " q_a " << q_a << ", s_b " << s_b << " z_b "
                          << z_b << " q_b " << q_b << ", s_out " << s_out << " z_out " << z_out;
      ++cases;
      exact += error == 0 ? 1 : 0;
    }
  }
  // Off by one only where the real quotient is within the rescales' rounding (about 2^-12 LSB) of
  // a rounding tie.
  EXPECT_GT(static_cast<double>(exact) / static_cast<double>(cases), 0.999)
      << exact << " of " << cases << " exact, worst " << worst << " LSB";
}

// --- ReLU6 -------------------------------------------------------------------------------------

TEST(Requantize, ReluSixClampsAtTheQuantizedSix) {
  Int8ReferenceEngine::Layer layer;
  layer.out = 1;
  layer.activation = Activation::kRelu6;
  layer.output = {true, 0.05F, 0};  // U8, 6 / 0.05 = 120
  layer.multiplier = {quantize_multiplier(1.0)};
  layer.negative_multiplier = {quantize_multiplier(0.0)};
  EXPECT_EQ(requantize(-5, layer, 0), 0);
  EXPECT_EQ(requantize(0, layer, 0), 0);
  EXPECT_EQ(requantize(50, layer, 0), 50);
  EXPECT_EQ(requantize(120, layer, 0), 120);
  EXPECT_EQ(requantize(121, layer, 0), 120);
  EXPECT_EQ(requantize(100000, layer, 0), 120);
  // A plain ReLU on the same tensor only clamps at the type's end.
  layer.activation = Activation::kRelu;
  EXPECT_EQ(requantize(121, layer, 0), 121);
  EXPECT_EQ(requantize(100000, layer, 0), 255);
  // The calibrated scale of a ReLU6 tensor (max 6 over 255 steps): 6 is the top of U8.
  layer.activation = Activation::kRelu6;
  layer.output.scale = 6.0F / 255.0F;
  EXPECT_EQ(requantize(254, layer, 0), 254);
  EXPECT_EQ(requantize(100000, layer, 0), 255);
  // round(6 / scale) from the stored float: 6 / 0.048F = 124.999999 -> 125.
  layer.output.scale = 0.048F;
  EXPECT_EQ(requantize(100000, layer, 0), 125);
}

TEST(QuantizeRoundTrip, ActivationsMapZeroExactlyAndStayWithinHalfAStep) {
  std::mt19937_64 rng = retrace::testing::seeded_rng(5);
  const ActivationQuant relu = activation_params({0.0F, 6.0F}, true);
  EXPECT_TRUE(relu.is_unsigned);
  EXPECT_EQ(relu.zero_point, 0);
  EXPECT_FLOAT_EQ(relu.scale, 6.0F / 255.0F);
  const ActivationQuant any = activation_params({-1.5F, 4.0F}, false);
  EXPECT_FALSE(any.is_unsigned);
  EXPECT_FLOAT_EQ(any.scale, 5.5F / 255.0F);
  // The range ends map to the ends of I8; 0 maps exactly to the zero point.
  EXPECT_EQ(quantize_value(-1.5F, any.scale, any.zero_point, -128, 127), -128);
  EXPECT_EQ(quantize_value(4.0F, any.scale, any.zero_point, -128, 127), 127);
  for (const ActivationQuant& q : {relu, any}) {
    FeatureMap m(2, 3, 50);
    std::uniform_real_distribution<float> u(q.is_unsigned ? 0.0F : -1.5F, q.is_unsigned ? 6.0F : 4.0F);
    for (float& v : m.data) v = u(rng);
    m.data[0] = 0.0F;
    const QTensor t = quantize(m, q);
    const FeatureMap back = dequantize(t);
    EXPECT_EQ(back.data[0], 0.0F);
    for (std::size_t i = 0; i < m.data.size(); ++i)
      EXPECT_LE(std::fabs(back.data[i] - m.data[i]), q.scale * 0.5001F);
    // Dequantized values are fixed points of the round trip.
    EXPECT_EQ(quantize(back, q).data, t.data);
  }
  // A range that does not contain 0 is widened to it.
  const ActivationQuant positive = activation_params({2.0F, 3.0F}, false);
  EXPECT_EQ(quantize_value(0.0F, positive.scale, positive.zero_point, -128, 127), positive.zero_point);
  EXPECT_EQ(positive.zero_point, -128);
}

TEST(QuantizeRoundTrip, WeightsPerOutputChannelSymmetric) {
  std::mt19937_64 rng = retrace::testing::seeded_rng(6);
  std::vector<float> w = naive::random_values(rng, 4 * 10);
  for (int i = 10; i < 20; ++i) w[i] *= 100.0F;  // channel 1 much larger: its own scale
  for (int i = 20; i < 30; ++i) w[i] = 0.0F;     // an all-zero channel
  const QuantizedWeights q = quantize_weights(w, 4, 8);
  ASSERT_EQ(q.scales.size(), 4U);
  EXPECT_GT(q.scales[1], 50.0F * q.scales[0]);
  EXPECT_EQ(q.scales[2], 1.0F);
  for (int o = 0; o < 4; ++o) {
    int max_abs = 0;
    for (int i = 0; i < 10; ++i) {
      const int v = q.values[o * 10 + i];
      max_abs = std::max(max_abs, std::abs(v));
      EXPECT_LE(std::fabs(static_cast<float>(v) * q.scales[o] - w[o * 10 + i]), q.scales[o] * 0.5001F);
    }
    EXPECT_EQ(max_abs, o == 2 ? 0 : 127) << "channel " << o;
  }
  // 7 bits: the same channels on [-63, 63], each with twice the step.
  const QuantizedWeights q7 = quantize_weights(w, 4, 7);
  for (int o = 0; o < 4; ++o) {
    int max_abs = 0;
    for (int i = 0; i < 10; ++i)
      max_abs = std::max(max_abs, std::abs(static_cast<int>(q7.values[o * 10 + i])));
    EXPECT_EQ(max_abs, o == 2 ? 0 : 63) << "channel " << o;
    if (o != 2) {
      EXPECT_FLOAT_EQ(q7.scales[o], q.scales[o] * 127.0F / 63.0F);
    }
  }
  const std::vector<float> bias = {1.0F, -2.0F, 0.0F, 1e30F};
  const std::vector<std::int32_t> b = quantize_bias(bias, 0.5F, q.scales);
  EXPECT_EQ(b[0], static_cast<std::int32_t>(std::lround(1.0 / (0.5 * q.scales[0]))));
  EXPECT_EQ(b[2], 0);
  EXPECT_EQ(b[3], kInt32Max);  // saturated, not wrapped
}

// --- Whole networks -------------------------------------------------------------------------

using testing::cosine;
using testing::loaded_int8_file;
using testing::make_quantized;
using testing::Quantized;
using testing::random_inputs;

TEST(Int8Reference, FirstConvolutionEqualsANaiveIntegerConvolution) {
  std::mt19937_64 rng = retrace::testing::seeded_rng(21);
  const NetworkDescription network = testing::tiny_netvlad();
  Quantized q = make_quantized(network, random_inputs(rng, network, 4));
  auto engine = Int8ReferenceEngine::create(q.int8);
  ASSERT_TRUE(engine) << engine.message();
  QIntermediates quantized;
  ASSERT_TRUE(engine->encode(random_inputs(rng, network, 1)[0], nullptr, &quantized));
  const QTensor& in = quantized.at("input");
  const QTensor& out = quantized.at("backbone.conv1_1");
  auto params = quantization_from_json(q.int8.metadata().quantization, network);
  ASSERT_TRUE(params);
  const auto w = *q.int8.read_i8("backbone.conv1_1.weight");
  const auto b = *q.int8.read_i32("backbone.conv1_1.bias");
  const std::vector<float>& ws = params->weights.at("backbone.conv1_1.weight");
  ASSERT_TRUE(out.q.is_unsigned);
  int checked = 0;
  for (int o = 0; o < out.channels; ++o) {
    const QuantizedMultiplier m = quantize_multiplier(static_cast<double>(in.q.scale) * ws[o] / out.q.scale);
    for (int y = 0; y < out.height; ++y) {
      for (int x = 0; x < out.width; ++x) {
        std::int64_t acc = b[o];
        for (int c = 0; c < in.channels; ++c)
          for (int ky = 0; ky < 3; ++ky)
            for (int kx = 0; kx < 3; ++kx) {
              const int sy = y + ky - 1;
              const int sx = x + kx - 1;
              if (sy < 0 || sy >= in.height || sx < 0 || sx >= in.width) continue;
              acc += static_cast<std::int64_t>(w[((o * in.channels + c) * 3 + ky) * 3 + kx]) *
                     (in.data[(c * in.height + sy) * in.width + sx] - in.q.zero_point);
            }
        const int expected =
            std::clamp(multiply_by_quantized_multiplier(static_cast<std::int32_t>(acc), m), 0, 255);
        ASSERT_EQ(out.data[(o * out.height + y) * out.width + x], expected)
            << "o " << o << " y " << y << " x " << x;
        ++checked;
      }
    }
  }
  EXPECT_EQ(checked, out.channels * out.height * out.width);
}

TEST(Int8Reference, PlaceDescriptorsCloseToFp32OnASmallRandomNetwork) {
  std::mt19937_64 rng = retrace::testing::seeded_rng(22);
  auto network = network_preset("netvlad:vgg16-w1/16@32");
  ASSERT_TRUE(network) << network.message();
  for (const RangeMethod method : {RangeMethod::kMinmax, RangeMethod::kPercentile}) {
    Quantized q = make_quantized(*network, random_inputs(rng, *network, 8), method);
    auto engine = make_engine(q.int8, {.kind = "int8-reference"});
    ASSERT_TRUE(engine) << engine.message();
    EXPECT_NE((*engine)->describe().find("int8-reference"), std::string::npos);
    double worst = 1.0;
    for (const FeatureMap& input : random_inputs(rng, *network, 4)) {
      auto a = q.fp32.encode(input);
      auto b = (*engine)->encode(input);
      ASSERT_TRUE(a && b);
      ASSERT_EQ(a->size(), b->size());
      worst = std::min(worst, cosine(*a, *b));
    }
    EXPECT_GT(worst, 0.98) << "method " << (method == RangeMethod::kMinmax ? "minmax" : "percentile");
  }
}

// Deeper than the tiny one: blocks 0-6, three stride-2 stages and three residual adds (block_2,
// block_4 and block_5, the last two in a row). With random weights the NetVLAD descriptor hardly
// depends on the input, so every backbone layer's output is compared too (dequantized int8 against
// the fp32 intermediate of the same name).
TEST(Int8Reference, PlaceDescriptorsAndEveryLayerCloseToFp32OnAMobileNetV2Preset) {
  std::mt19937_64 rng = retrace::testing::seeded_rng(30);
  auto network = network_preset("netvlad:mobilenetv2-w0.35-b7@48");
  ASSERT_TRUE(network) << network.message();
  const BackboneGraph graph = lower(network->backbone);
  for (const RangeMethod method : {RangeMethod::kMinmax, RangeMethod::kPercentile}) {
    SCOPED_TRACE(method == RangeMethod::kMinmax ? "minmax" : "percentile");
    Quantized q = make_quantized(*network, random_inputs(rng, *network, 8), method);
    auto engine = Int8ReferenceEngine::create(q.int8);
    ASSERT_TRUE(engine) << engine.message();
    double worst = 1.0;
    for (const FeatureMap& input : random_inputs(rng, *network, 3)) {
      Intermediates fp32;
      Intermediates int8;
      auto a = q.fp32.encode(input, &fp32);
      auto b = engine->encode(input, &int8);
      ASSERT_TRUE(a && b);
      ASSERT_EQ(a->size(), b->size());
      worst = std::min(worst, cosine(*a, *b));
      for (const BackboneLayer& l : graph.layers)
        EXPECT_GT(cosine(fp32.at(l.name).data, int8.at(l.name).data), 0.98) << l.name;
    }
    EXPECT_GT(worst, 0.98);
  }
}

// A pose regressor through the int8 engine against the fp32 reference on two inputs: both branch
// vectors and the head's outputs within cosine 0.98.
template <typename Int8Engine>
void expect_pose_close(Quantized& q, Int8Engine& int8, const FeatureMap& first, const FeatureMap& second) {
  auto a32 = q.fp32.branch_vector(first);
  auto b32 = q.fp32.branch_vector(second);
  auto a8 = int8.branch_vector(first);
  auto b8 = int8.branch_vector(second);
  ASSERT_TRUE(a32 && b32 && a8 && b8);
  EXPECT_GT(cosine(*a32, *a8), 0.98);
  EXPECT_GT(cosine(*b32, *b8), 0.98);
  auto y32 = q.fp32.regress(*a32, *b32);
  auto y8 = int8.regress(*a8, *b8);
  ASSERT_TRUE(y32 && y8);
  const std::vector<float> v32(y32->begin(), y32->end());
  const std::vector<float> v8(y8->begin(), y8->end());
  EXPECT_GT(cosine(v32, v8), 0.98);
}

TEST(Int8Reference, FcAndPoseHeadsCloseToFp32) {
  std::mt19937_64 rng = retrace::testing::seeded_rng(23);
  for (const char* preset : {"fcnorm:vgg16-w1/16@32", "fc:vgg16-w1/16@32"}) {
    auto network = network_preset(preset);
    ASSERT_TRUE(network) << network.message();
    Quantized q = make_quantized(*network, random_inputs(rng, *network, 8));
    auto engine = Int8ReferenceEngine::create(q.int8);
    ASSERT_TRUE(engine) << engine.message();
    for (const FeatureMap& input : random_inputs(rng, *network, 3)) {
      auto a = q.fp32.encode(input);
      auto b = engine->encode(input);
      ASSERT_TRUE(a && b);
      EXPECT_GT(cosine(*a, *b), 0.98) << preset;
    }
  }
  auto pose = network_preset("pose_regressor:vgg16-w1/16@32");
  ASSERT_TRUE(pose) << pose.message();
  Quantized q = make_quantized(*pose, random_inputs(rng, *pose, 8));
  auto engine = Int8ReferenceEngine::create(q.int8);
  ASSERT_TRUE(engine) << engine.message();
  const auto inputs = random_inputs(rng, *pose, 2);
  expect_pose_close(q, *engine, inputs[0], inputs[1]);
}

// The int8 reference against the fp32 one on the tiny MobileNetV2 networks of
// tiny_networks_of_every_kind() (stride-2 convs with asymmetric padding, depthwise convs, ReLU6, a
// residual add; NetVLAD and the pose regressor), as the tests above do for VGG.
TEST(Int8Reference, TinyMobileNetV2NetworksCloseToFp32) {
  std::mt19937_64 rng = retrace::testing::seeded_rng(26);
  int mobilenets = 0;
  for (const testing::NamedNetwork& n : testing::tiny_networks_of_every_kind()) {
    if (!n.network.backbone.is_mobilenetv2()) continue;
    SCOPED_TRACE(n.label);
    ++mobilenets;
    Quantized q = make_quantized(n.network, random_inputs(rng, n.network, 8));
    auto engine = Int8ReferenceEngine::create(q.int8);
    ASSERT_TRUE(engine) << engine.message();
    const auto inputs = random_inputs(rng, n.network, 3);
    const BackboneGraph graph = lower(n.network.backbone);
    if (n.network.pose_regressor() == nullptr) {
      for (const FeatureMap& input : inputs) {
        Intermediates fp32;
        Intermediates int8;
        auto a = q.fp32.encode(input, &fp32);
        auto b = engine->encode(input, &int8);
        ASSERT_TRUE(a && b);
        ASSERT_EQ(a->size(), b->size());
        EXPECT_GT(cosine(*a, *b), 0.98);
        // Random NetVLAD weights make the descriptor nearly constant: the layers show the backbone.
        for (const BackboneLayer& l : graph.layers)
          EXPECT_GT(cosine(fp32.at(l.name).data, int8.at(l.name).data), 0.98) << l.name;
      }
      continue;
    }
    expect_pose_close(q, *engine, inputs[0], inputs[1]);
  }
  EXPECT_EQ(mobilenets, 2);
}

// --- Bias correction ---------------------------------------------------------------------------

// The tiny MobileNetV2-NetVLAD with random weights and biases, its fp32 reference and a
// calibrator that has seen `frames` random inputs.
struct CalibratedTinyMobileNet {
  NetworkDescription network = testing::tiny_mobilenet_netvlad();
  std::map<std::string, std::vector<float>> weights =
      random_weights(network, {.seed = 3, .random_biases = true});
  reference::ReferenceEngine fp32 = *reference::ReferenceEngine::create(network, weights);
  Calibrator calibrator{network, {}};
  std::vector<FeatureMap> inputs;

  CalibratedTinyMobileNet(std::mt19937_64& rng, int frames) : inputs(random_inputs(rng, network, frames)) {
    for (const FeatureMap& input : inputs) EXPECT_TRUE(calibrator.add_frame(fp32, input));
  }
  // The int8 model, its biases corrected or not.
  QuantizedModel quantize(bool correct) const {
    auto ranges = calibrator.ranges();
    EXPECT_TRUE(ranges) << ranges.message();
    const auto means = correct ? calibrator.channel_means() : std::map<std::string, std::vector<float>>{};
    auto q = quantize_model(default_metadata(network), weights, *ranges, {}, kPortableWeightBits, means);
    EXPECT_TRUE(q) << q.message();
    return std::move(*q);
  }
};

// The mean inputs the calibrator reports are the means of the tensors it saw, channel by channel.
TEST(BiasCorrection, ChannelMeansAreTheMeansOfTheCalibrationTensors) {
  std::mt19937_64 rng = retrace::testing::seeded_rng(41);
  const CalibratedTinyMobileNet net(rng, 3);
  const NetworkDescription& network = net.network;
  const std::vector<FeatureMap>& inputs = net.inputs;
  const auto means = net.calibrator.channel_means();
  ASSERT_EQ(means.count("input"), 1U);
  ASSERT_EQ(means.count("netvlad.input"), 1U);
  const std::vector<float>& m = means.at("input");
  ASSERT_EQ(m.size(), static_cast<std::size_t>(network.backbone.input_channels));
  for (std::size_t c = 0; c < m.size(); ++c) {
    double sum = 0;
    std::size_t count = 0;
    for (const FeatureMap& input : inputs) {
      const std::size_t plane = input.plane();
      for (std::size_t i = 0; i < plane; ++i) sum += input.data[c * plane + i];
      count += plane;
    }
    EXPECT_NEAR(m[c], sum / static_cast<double>(count), 1e-5) << c;
  }
  // Normalised per location, so each location's channels have unit length: the means cannot all be 0.
  const std::vector<float>& n = means.at("netvlad.input");
  double norm = 0;
  for (const float v : n) norm += static_cast<double>(v) * v;
  EXPECT_GT(norm, 0.0);
  EXPECT_LE(norm, 1.0 + 1e-5);
}

// Every corrected layer, fed its mean input, gives with its rounded weights and corrected bias the
// output the fp32 layer gives: sum_i W_q[o,i] m[c(i)] + b'[o] = sum_i W[o,i] m[c(i)] + b[o], for
// 1x1, 3x3 and depthwise convs and the NetVLAD assignment and projection.
TEST(BiasCorrection, EachCorrectedLayerKeepsTheFp32OutputOfItsMeanInput) {
  std::mt19937_64 rng = retrace::testing::seeded_rng(42);
  const CalibratedTinyMobileNet net(rng, 4);
  const NetworkDescription& network = net.network;
  const auto& weights = net.weights;
  const Calibrator& calibrator = net.calibrator;
  const auto means = calibrator.channel_means();
  const auto corrected = corrected_biases(network, weights, means, kPortableWeightBits);

  std::map<std::string, std::pair<std::string, int>> reads;  // weight -> (tensor it reads, groups)
  const BackboneGraph graph = lower(network.backbone);
  for (const BackboneLayer& l : graph.layers) {
    if (l.op == LayerOp::kConv)
      reads[l.name + ".weight"] = {l.input < 0 ? "input" : graph.layers[l.input].name, l.groups};
  }
  reads["netvlad.assign.weight"] = {"netvlad.input", 1};
  reads["projection.weight"] = {"netvlad.vlad", 1};
  int depthwise = 0;
  int changed = 0;
  for (const QuantizedLayer& layer : quantized_layers(network)) {
    SCOPED_TRACE(layer.weight);
    ASSERT_EQ(corrected.count(layer.bias), 1U);
    const auto& [tensor, groups] = reads.at(layer.weight);
    const std::vector<float>& m = means.at(tensor);
    const std::vector<float>& w = weights.at(layer.weight);
    const std::vector<float>& b = weights.at(layer.bias);
    const std::vector<float>& b2 = corrected.at(layer.bias);
    const QuantizedWeights q = quantize_weights(w, layer.out_channels, kPortableWeightBits);
    const std::size_t row = w.size() / static_cast<std::size_t>(layer.out_channels);
    const std::size_t per_group = m.size() / static_cast<std::size_t>(groups);
    const std::size_t taps = row / per_group;
    depthwise += groups > 1 ? 1 : 0;
    for (int o = 0; o < layer.out_channels; ++o) {
      const std::size_t first = static_cast<std::size_t>(o / (layer.out_channels / groups)) * per_group;
      double exact = b[o];
      double rounded = b2[o];
      for (std::size_t i = 0; i < row; ++i) {
        const double x = m[first + i / taps];
        exact += w[o * row + i] * x;
        rounded += static_cast<double>(q.values[o * row + i]) * q.scales[o] * x;
      }
      EXPECT_NEAR(rounded, exact, 1e-5 * (1.0 + std::fabs(exact))) << o;
      changed += b2[o] != b[o] ? 1 : 0;
    }
  }
  EXPECT_GT(depthwise, 0);
  EXPECT_GT(changed, 0);
}

// Without the mean inputs nothing is corrected and the file says so; with them it says so too.
TEST(BiasCorrection, TheFileRecordsWhetherBiasesWereCorrected) {
  std::mt19937_64 rng = retrace::testing::seeded_rng(43);
  const CalibratedTinyMobileNet net(rng, 2);
  for (const bool correct : {false, true}) {
    auto params = quantization_from_json(net.quantize(correct).metadata.quantization, net.network);
    ASSERT_TRUE(params) << params.message();
    EXPECT_EQ(params->calibration.bias_correction, correct);
  }
}

// The systematic error of the backbone's output, the mean over positions of int8 - fp32 per
// channel, is smaller with bias correction than without, on inputs it was not calibrated on.
TEST(BiasCorrection, ShrinksTheMeanErrorOfTheBackboneOutput) {
  std::mt19937_64 rng = retrace::testing::seeded_rng(44);
  const CalibratedTinyMobileNet net(rng, 16);
  const auto held_out = random_inputs(rng, net.network, 8);
  const std::string last = lower(net.network.backbone).layers.back().name;
  const auto bias_error = [&](bool correct) {
    auto file = loaded_int8_file(net.quantize(correct));
    EXPECT_TRUE(file) << file.message();
    auto engine = Int8ReferenceEngine::create(*file);
    EXPECT_TRUE(engine) << engine.message();
    std::vector<double> mean_error;
    for (const FeatureMap& input : held_out) {
      Intermediates a;
      Intermediates b;
      EXPECT_TRUE(net.fp32.encode(input, &a));
      EXPECT_TRUE(engine->encode(input, &b));
      const FeatureMap& x = a.at(last);
      const FeatureMap& y = b.at(last);
      mean_error.resize(static_cast<std::size_t>(x.channels), 0.0);
      for (std::size_t ch = 0; ch < mean_error.size(); ++ch)
        for (std::size_t i = 0; i < x.plane(); ++i)
          mean_error[ch] += y.data[ch * x.plane() + i] - x.data[ch * x.plane() + i];
    }
    double sum = 0;
    for (const double e : mean_error) sum += e * e;
    return std::sqrt(sum);
  };
  const double plain = bias_error(false);
  const double corrected = bias_error(true);
  EXPECT_LT(corrected, plain);
}

// --- MobileNetV2 layer by layer ----------------------------------------------------------------

// An int8 conv of a graph layer as loops, from docs/quantization.md: exact sums of
// w (x - z_x) over the group's channels with zero padding as x = z_x, plus the bias; the gemmlowp
// multiplier of s_x s_w[o] / s_y; ReLU / ReLU6 clamps. `above_six` counts the values ReLU6's upper
// clamp changed.
std::vector<std::int32_t> naive_int8_conv(const QTensor& in, const BackboneLayer& l,
                                          const std::vector<std::int8_t>& w,
                                          const std::vector<std::int32_t>& b, const std::vector<float>& ws,
                                          const ActivationQuant& out, int* above_six = nullptr) {
  const int k = l.kernel;
  const int group_in = l.in.channels / l.groups;
  const int group_out = l.out.channels / l.groups;
  const bool relu = l.activation == Activation::kRelu || l.activation == Activation::kRelu6;
  const int lo = relu ? std::max(out.qmin(), out.zero_point) : out.qmin();
  const long six = out.zero_point + std::lround(6.0 / static_cast<double>(out.scale));
  const int hi =
      l.activation == Activation::kRelu6 ? static_cast<int>(std::min<long>(out.qmax(), six)) : out.qmax();
  std::vector<std::int32_t> values;
  for (int o = 0; o < l.out.channels; ++o) {
    const QuantizedMultiplier m = quantize_multiplier(static_cast<double>(in.q.scale) * ws[o] / out.scale);
    const int g = o / group_out;
    for (int y = 0; y < l.out.height; ++y) {
      for (int x = 0; x < l.out.width; ++x) {
        std::int64_t acc = b[o];
        for (int c = 0; c < group_in; ++c)
          for (int ky = 0; ky < k; ++ky)
            for (int kx = 0; kx < k; ++kx) {
              const int sy = y * l.stride + ky - l.pad.top;
              const int sx = x * l.stride + kx - l.pad.left;
              if (sy < 0 || sy >= in.height || sx < 0 || sx >= in.width) continue;
              acc += static_cast<std::int64_t>(w[((o * group_in + c) * k + ky) * k + kx]) *
                     (in.data[((g * group_in + c) * in.height + sy) * in.width + sx] - in.q.zero_point);
            }
        const int v = out.zero_point + multiply_by_quantized_multiplier(static_cast<std::int32_t>(acc), m);
        if (above_six != nullptr && v > hi) ++*above_six;
        values.push_back(std::clamp(v, lo, hi));
      }
    }
  }
  return values;
}

// Every layer of the int8 reference on the tiny MobileNetV2 (stride-2 convs with odd and even
// padding, depthwise convs, 1x1 convs, ReLU6, the residual add) equals its naive integer definition
// on the traced input of that layer. conv1's weights are scaled up and its range calibrated wider
// than ReLU6's, so ReLU6's upper clamp (q = round(6 / s) = 102 < 255) is hit.
TEST(Int8Reference, MobileNetV2LayersEqualNaiveIntegerLayers) {
  std::mt19937_64 rng = retrace::testing::seeded_rng(27);
  const NetworkDescription network = testing::tiny_mobilenet_netvlad();
  auto weights = random_weights(network, {.seed = 3, .random_biases = true});
  for (float& v : weights.at("backbone.conv1.weight")) v *= 10.0F;
  auto fp32 = reference::ReferenceEngine::create(network, weights);
  ASSERT_TRUE(fp32) << fp32.message();
  Calibrator calibrator(network, {.method = RangeMethod::kMinmax});
  for (const FeatureMap& input : random_inputs(rng, network, 4))
    ASSERT_TRUE(calibrator.add_frame(*fp32, input));
  auto ranges = calibrator.ranges();
  ASSERT_TRUE(ranges) << ranges.message();
  ranges->at("backbone.conv1") = {0.0F, 15.0F};
  auto quantized_model = quantize_model(default_metadata(network), weights, *ranges, {});
  ASSERT_TRUE(quantized_model) << quantized_model.message();
  auto file = loaded_int8_file(*quantized_model, "mobilenet-int8.safetensors");
  ASSERT_TRUE(file) << file.message();
  auto engine = Int8ReferenceEngine::create(*file);
  ASSERT_TRUE(engine) << engine.message();
  auto params = quantization_from_json(file->metadata().quantization, network);
  ASSERT_TRUE(params) << params.message();

  QIntermediates trace;
  Intermediates dequantized;
  ASSERT_TRUE(engine->encode(random_inputs(rng, network, 1)[0], &dequantized, &trace));
  const BackboneGraph graph = lower(network.backbone);
  const auto traced = [&](int index) -> const QTensor& {
    return trace.at(index < 0 ? "input" : graph.layers[index].name);
  };
  int convs = 0;
  int depthwise = 0;
  int adds = 0;
  for (std::size_t i = 0; i < graph.layers.size(); ++i) {
    const BackboneLayer& l = graph.layers[i];
    SCOPED_TRACE(l.name);
    const QTensor& out = traced(static_cast<int>(i));
    ASSERT_EQ(out.channels, l.out.channels);
    ASSERT_EQ(out.height, l.out.height);
    ASSERT_EQ(out.width, l.out.width);
    ASSERT_EQ(out.q, params->activations.at(graph.quantized_source(static_cast<int>(i))));
    if (l.op == LayerOp::kConv) {
      int above_six = 0;
      const std::vector<std::int32_t> expected = naive_int8_conv(
          traced(l.input), l, *file->read_i8(l.name + ".weight"), *file->read_i32(l.name + ".bias"),
          params->weights.at(l.name + ".weight"), out.q, &above_six);
      ASSERT_EQ(out.data, expected);
      ++convs;
      depthwise += l.depthwise() ? 1 : 0;
      if (l.name == "backbone.conv1") {
        ASSERT_EQ(l.activation, Activation::kRelu6);
        EXPECT_GT(above_six, 0);
        EXPECT_EQ(*std::max_element(out.data.begin(), out.data.end()), 102);
        for (const float v : dequantized.at(l.name).data) EXPECT_LE(v, 6.0F + out.q.scale / 2);
      }
    } else if (l.op == LayerOp::kAdd) {
      const QTensor& a = traced(l.input);
      const QTensor& b = traced(l.residual);
      const AddRequantization r =
          add_requantization(a.q.scale, a.q.zero_point, b.q.scale, b.q.zero_point, out.q.scale,
                             out.q.zero_point, out.q.qmin(), out.q.qmax());
      ASSERT_FALSE(out.q.is_unsigned);
      for (std::size_t e = 0; e < out.data.size(); ++e)
        ASSERT_EQ(out.data[e], add_quantized(a.data[e], b.data[e], r)) << "element " << e;
      ++adds;
    }
  }
  EXPECT_EQ(convs, 9);
  EXPECT_EQ(depthwise, 3);
  EXPECT_EQ(adds, 1);
}

// A quantized MobileNetV2 model file: depthwise weights are I8 [C, 1, 3, 3] with one scale per
// channel, ReLU6 outputs U8 with zero point 0, project and add outputs I8; written and read back it
// gives the same file, the same plan (each conv's geometry from the graph, the add's multipliers)
// and the same outputs.
TEST(Int8ModelFile, QuantizedMobileNetV2RoundTrips) {
  std::mt19937_64 rng = retrace::testing::seeded_rng(28);
  const NetworkDescription network = testing::tiny_mobilenet_netvlad();
  Quantized q = make_quantized(network, random_inputs(rng, network, 4));
  auto params = quantization_from_json(q.int8.metadata().quantization, network);
  ASSERT_TRUE(params) << params.message();
  const BackboneGraph graph = lower(network.backbone);
  for (const BackboneLayer& l : graph.layers) {
    SCOPED_TRACE(l.name);
    const ActivationQuant& a = params->activations.at(l.name);
    if (l.activation == Activation::kRelu6) {
      EXPECT_TRUE(a.is_unsigned);
      EXPECT_EQ(a.zero_point, 0);
    } else {
      EXPECT_FALSE(a.is_unsigned);
    }
    if (!l.depthwise()) continue;
    const TensorEntry* w = q.int8.find(l.name + ".weight");
    ASSERT_NE(w, nullptr);
    EXPECT_EQ(w->dtype, DType::kI8);
    EXPECT_EQ(w->shape, (std::vector<std::int64_t>{l.out.channels, 1, 3, 3}));
    EXPECT_EQ(params->weights.at(l.name + ".weight").size(), static_cast<std::size_t>(l.out.channels));
  }

  std::vector<TensorData> tensors;
  for (const TensorEntry& t : q.int8.tensors()) {
    const auto data = q.int8.data(t);
    tensors.push_back({t.name, t.dtype, t.shape, {data.begin(), data.end()}});
  }
  auto bytes = serialise_safetensors(tensors, metadata_to_strings(q.int8.metadata()));
  ASSERT_TRUE(bytes) << bytes.message();
  auto again = ModelFile::from_bytes(std::move(*bytes), "again.safetensors");
  ASSERT_TRUE(again) << again.message();
  EXPECT_EQ(again->metadata().quantization, q.int8.metadata().quantization);
  ASSERT_EQ(again->tensors().size(), q.int8.tensors().size());
  for (const TensorEntry& t : q.int8.tensors()) {
    const TensorEntry* u = again->find(t.name);
    ASSERT_NE(u, nullptr) << t.name;
    const auto x = q.int8.data(t);
    const auto y = again->data(*u);
    EXPECT_TRUE(std::equal(x.begin(), x.end(), y.begin(), y.end())) << t.name;
  }

  auto plan = plan_int8_layers(*again);
  ASSERT_TRUE(plan) << plan.message();
  for (const BackboneLayer& l : graph.layers) {
    SCOPED_TRACE(l.name);
    if (l.op == LayerOp::kConv) {
      const Int8ReferenceEngine::Layer& p = plan->layers.at(l.name);
      EXPECT_EQ(p.kernel, l.kernel);
      EXPECT_EQ(p.stride, l.stride);
      EXPECT_EQ(p.pad, l.pad);
      EXPECT_EQ(p.groups, l.groups);
      EXPECT_EQ(p.in, l.patch());
      EXPECT_EQ(p.activation, l.activation);
      EXPECT_EQ(p.output, params->activations.at(l.name));
    } else if (l.op == LayerOp::kAdd) {
      const ActivationQuant& a = params->activations.at(graph.quantized_source(l.input));
      const ActivationQuant& b = params->activations.at(graph.quantized_source(l.residual));
      const ActivationQuant& out = params->activations.at(l.name);
      const AddRequantization want = add_requantization(a.scale, a.zero_point, b.scale, b.zero_point,
                                                        out.scale, out.zero_point, out.qmin(), out.qmax());
      const AddRequantization& got = plan->adds.at(l.name);
      EXPECT_EQ(got.a.multiplier, want.a.multiplier);
      EXPECT_EQ(got.a.shift, want.a.shift);
      EXPECT_EQ(got.b.multiplier, want.b.multiplier);
      EXPECT_EQ(got.b.shift, want.b.shift);
      EXPECT_EQ(got.out.multiplier, want.out.multiplier);
      EXPECT_EQ(got.out.shift, want.out.shift);
      EXPECT_EQ(got.zero_a, a.zero_point);
      EXPECT_EQ(got.zero_b, b.zero_point);
      EXPECT_EQ(got.zero_out, out.zero_point);
      EXPECT_EQ(got.qmin, -128);
      EXPECT_EQ(got.qmax, 127);
    }
  }
  EXPECT_EQ(plan->adds.size(), 1U);
  EXPECT_TRUE(plan->adds.contains("backbone.block_2_add"));
  const Int8ReferenceEngine::Layer& stem = plan->layers.at("backbone.conv1");
  EXPECT_EQ(stem.stride, 2);
  EXPECT_EQ(stem.pad, (Padding{0, 0, 1, 1}));  // 20x18: even, so TensorFlow pads bottom and right only

  auto e1 = Int8ReferenceEngine::create(q.int8);
  auto e2 = Int8ReferenceEngine::create(*again);
  ASSERT_TRUE(e1 && e2);
  for (const FeatureMap& input : random_inputs(rng, network, 2)) {
    auto a = e1->encode(input);
    auto b = e2->encode(input);
    ASSERT_TRUE(a && b);
    EXPECT_EQ(*a, *b);
  }
}

// The VGG plan keeps its meaning: 3x3 stride-1 "same" convs with one group, patch C * 9, ReLU
// after every conv but a NetVLAD backbone's last, no adds; dense layers 1x1.
TEST(Int8LayerPlanTest, VggConvsAreThreeByThreeSameWithOneGroup) {
  std::mt19937_64 rng = retrace::testing::seeded_rng(29);
  const NetworkDescription network = testing::tiny_netvlad();
  Quantized q = make_quantized(network, random_inputs(rng, network, 2));
  auto plan = plan_int8_layers(q.int8);
  ASSERT_TRUE(plan) << plan.message();
  EXPECT_TRUE(plan->adds.empty());
  const BackboneGraph graph = lower(network.backbone);
  int convs = 0;
  for (const BackboneLayer& l : graph.layers) {
    if (l.op != LayerOp::kConv) continue;
    SCOPED_TRACE(l.name);
    const Int8ReferenceEngine::Layer& p = plan->layers.at(l.name);
    EXPECT_EQ(p.kernel, 3);
    EXPECT_EQ(p.stride, 1);
    EXPECT_EQ(p.pad, (Padding{1, 1, 1, 1}));
    EXPECT_EQ(p.groups, 1);
    EXPECT_EQ(p.in, l.in.channels * 9);
    EXPECT_EQ(p.activation, &l == &graph.layers.back() ? Activation::kNone : Activation::kRelu);
    ++convs;
  }
  EXPECT_EQ(convs, 3);
  const Int8ReferenceEngine::Layer& projection = plan->layers.at("projection");
  EXPECT_EQ(projection.kernel, 1);
  EXPECT_EQ(projection.in, 3 * 6);  // K * D
}

TEST(Int8Engine, FactoryRefusesMismatchedKinds) {
  std::mt19937_64 rng = retrace::testing::seeded_rng(24);
  const NetworkDescription network = testing::tiny_fc(false);
  Quantized q = make_quantized(network, random_inputs(rng, network, 2));
  auto fp32_bytes = serialise_safetensors(to_tensor_data(network, random_weights(network)),
                                          metadata_to_strings(default_metadata(network)));
  ASSERT_TRUE(fp32_bytes);
  auto fp32 = ModelFile::from_bytes(std::move(*fp32_bytes), "fp32.safetensors");
  ASSERT_TRUE(fp32) << fp32.message();
  auto wrong = make_engine(*fp32, {.kind = "int8-reference"});
  ASSERT_FALSE(wrong);
  EXPECT_NE(wrong.message().find("fp32 model"), std::string::npos) << wrong.message();
  auto reference_on_int8 = make_engine(q.int8, {.kind = "reference"});
  ASSERT_FALSE(reference_on_int8);
  EXPECT_NE(reference_on_int8.message().find("expected dtype F32, found I8"), std::string::npos)
      << reference_on_int8.message();
  auto fp32_auto = make_engine(*fp32, {.kind = "auto"});
  ASSERT_TRUE(fp32_auto);
  EXPECT_EQ((*fp32_auto)->describe().find("int8"), std::string::npos);
}

// --- Broken int8 files ----------------------------------------------------------------------

class BrokenInt8File : public ::testing::Test {
 protected:
  void SetUp() override {
    std::mt19937_64 rng = retrace::testing::seeded_rng(25);
    network_ = testing::tiny_netvlad();
    Quantized q = make_quantized(network_, random_inputs(rng, network_, 2));
    metadata_ = q.int8.metadata();
    for (const TensorEntry& t : q.int8.tensors()) {
      const auto bytes = q.int8.data(t);
      tensors_.push_back({t.name, t.dtype, t.shape, {bytes.begin(), bytes.end()}});
    }
    quantization_ = nlohmann::json::parse(metadata_.quantization);
  }
  // The loader's message for the file with `quantization_` (as edited) and `tensors_`.
  std::string load_error() {
    metadata_.quantization = quantization_.dump();
    auto bytes = serialise_safetensors(tensors_, metadata_to_strings(metadata_));
    EXPECT_TRUE(bytes) << bytes.message();
    auto parsed = parse_model(*bytes, "q.safetensors");
    return parsed ? std::string() : parsed.message();
  }
  // The int8 reference engine's message for that file ("" when it loads).
  std::string engine_error() {
    metadata_.quantization = quantization_.dump();
    auto bytes = serialise_safetensors(tensors_, metadata_to_strings(metadata_));
    EXPECT_TRUE(bytes) << bytes.message();
    auto file = ModelFile::from_bytes(std::move(*bytes), "q.safetensors");
    if (!file) return file.message();
    auto engine = Int8ReferenceEngine::create(*file);
    return engine ? std::string() : engine.message();
  }

  NetworkDescription network_;
  ModelMetadata metadata_;
  std::vector<TensorData> tensors_;
  nlohmann::json quantization_;
};

TEST_F(BrokenInt8File, TheUnbrokenFileLoads) { EXPECT_EQ(load_error(), ""); }

TEST_F(BrokenInt8File, MissingActivationScaleNamesTheTensor) {
  quantization_["activations"].erase("backbone.conv2_1");
  const std::string e = load_error();
  EXPECT_NE(e.find("q.safetensors"), std::string::npos) << e;
  EXPECT_NE(e.find("\"backbone.conv2_1\" missing"), std::string::npos) << e;
}

TEST_F(BrokenInt8File, WrongNumberOfChannelScalesNamesTheWeight) {
  quantization_["weights"]["backbone.conv1_1.weight"].erase(0);
  const std::string e = load_error();
  EXPECT_NE(e.find("backbone.conv1_1.weight"), std::string::npos) << e;
  EXPECT_NE(e.find("expected 4 per-channel scales, found 3"), std::string::npos) << e;
}

TEST_F(BrokenInt8File, MissingWeightScalesNameTheWeight) {
  quantization_["weights"].erase("projection.weight");
  const std::string e = load_error();
  EXPECT_NE(e.find("\"projection.weight\" missing"), std::string::npos) << e;
}

TEST_F(BrokenInt8File, PostReluTensorMustBeU8WithZeroPointZero) {
  quantization_["activations"]["backbone.conv1_1"]["dtype"] = "I8";
  const std::string e = load_error();
  EXPECT_NE(e.find("backbone.conv1_1"), std::string::npos) << e;
  EXPECT_NE(e.find("must be U8 with zero point 0"), std::string::npos) << e;
}

TEST_F(BrokenInt8File, BadScaleAndZeroPointAreRefused) {
  quantization_["activations"]["input"]["scale"] = -1.0;
  EXPECT_NE(load_error().find("quantization.activations.\"input\".scale"), std::string::npos);
  quantization_["activations"]["input"]["scale"] = 0.1;
  quantization_["activations"]["input"]["zero_point"] = 200;  // I8 needs -128..127
  EXPECT_NE(load_error().find("zero_point: expected -128..127"), std::string::npos) << load_error();
}

TEST_F(BrokenInt8File, UnknownSchemeAndUnknownActivationAreRefused) {
  quantization_["activations"]["backbone.conv9_9"] = quantization_["activations"]["input"];
  EXPECT_NE(load_error().find("\"backbone.conv9_9\" is not an activation"), std::string::npos)
      << load_error();
  quantization_["activations"].erase("backbone.conv9_9");
  quantization_["scheme"] = "int4";
  EXPECT_NE(load_error().find("quantization.scheme: expected \"int8-per-channel-v1\""), std::string::npos)
      << load_error();
}

TEST_F(BrokenInt8File, WeightBitsAreSevenByDefaultAndOnlySevenOrEight) {
  EXPECT_EQ(quantization_["weight_bits"], 7);
  quantization_["weight_bits"] = 6;
  EXPECT_NE(load_error().find("weight_bits"), std::string::npos) << load_error();
  // Files written before the field existed hold 8-bit weights.
  quantization_.erase("weight_bits");
  EXPECT_EQ(load_error(), "");
  auto params = quantization_from_json(quantization_.dump(), network_);
  ASSERT_TRUE(params) << params.message();
  EXPECT_EQ(params->weight_bits, 8);
}

// Bias correction is provenance: absent in files written before it existed (then false), and a
// boolean when present.
TEST_F(BrokenInt8File, BiasCorrectionIsFalseWhenAbsentAndMustBeABoolean) {
  quantization_["calibration"].erase("bias_correction");
  EXPECT_EQ(load_error(), "");
  auto params = quantization_from_json(quantization_.dump(), network_);
  ASSERT_TRUE(params) << params.message();
  EXPECT_FALSE(params->calibration.bias_correction);
  quantization_["calibration"]["bias_correction"] = "yes";
  const std::string e = load_error();
  EXPECT_NE(e.find("quantization.calibration.bias_correction: expected true or false"), std::string::npos)
      << e;
}

// A weight beyond the declared bits would saturate int16 pair sums on CPUs without VNNI: refused,
// naming the tensor and the element.
TEST_F(BrokenInt8File, WeightsBeyondTheDeclaredBitsNameTheTensor) {
  EXPECT_EQ(engine_error(), "");
  for (TensorData& t : tensors_) {
    if (t.name == "backbone.conv2_1.weight") t.bytes[5] = std::byte{100};
  }
  const std::string e = engine_error();
  EXPECT_NE(e.find("tensor \"backbone.conv2_1.weight\"[5]: 100 is outside [-63, 63]"), std::string::npos)
      << e;
  quantization_["weight_bits"] = 8;  // the same value is fine in an 8-bit file
  EXPECT_EQ(engine_error(), "");
}

// The writer spells the metadata key "quantization"; files written before that have
// "quantisation" and still load (models/model_file.h, docs/model-format.md); both at once is refused.
TEST_F(BrokenInt8File, TheMetadataKeyIsReadInEitherSpelling) {
  std::map<std::string, std::string> strings = metadata_to_strings(metadata_);
  ASSERT_EQ(strings.count("quantization"), 1U);
  EXPECT_EQ(strings.count("quantisation"), 0U);
  const auto load = [&](const std::map<std::string, std::string>& metadata) {
    auto bytes = serialise_safetensors(tensors_, metadata);
    EXPECT_TRUE(bytes) << bytes.message();
    return ModelFile::from_bytes(std::move(*bytes), "q.safetensors");
  };
  auto current = load(strings);
  ASSERT_TRUE(current) << current.message();
  EXPECT_TRUE(current->metadata().is_int8());

  std::map<std::string, std::string> legacy = strings;
  legacy["quantisation"] = legacy.at("quantization");
  legacy.erase("quantization");
  auto old = load(legacy);
  ASSERT_TRUE(old) << old.message();
  EXPECT_TRUE(old->metadata().is_int8());
  EXPECT_EQ(old->metadata().quantization, current->metadata().quantization);
  EXPECT_TRUE(old->metadata().extra.empty());  // the old key is the parameters, not an extra
  auto engine = Int8ReferenceEngine::create(*old);
  EXPECT_TRUE(engine) << engine.message();
  // Broken parameters under the old key are refused naming that key.
  legacy["quantisation"] = R"({"scheme":"int4"})";
  auto broken = load(legacy);
  ASSERT_FALSE(broken);
  EXPECT_NE(broken.message().find("metadata \"quantisation\""), std::string::npos) << broken.message();

  std::map<std::string, std::string> both = strings;
  both["quantisation"] = both.at("quantization");
  auto ambiguous = load(both);
  ASSERT_FALSE(ambiguous);
  EXPECT_NE(ambiguous.message().find("both \"quantization\" and \"quantisation\""), std::string::npos)
      << ambiguous.message();
}

TEST_F(BrokenInt8File, Fp32WeightInAnInt8FileNamesTheTensor) {
  for (TensorData& t : tensors_) {
    if (t.name != "backbone.conv2_2.weight") continue;
    const std::vector<float> zeros(t.bytes.size(), 0.0F);
    t = TensorData::from_f32(t.name, t.shape, zeros);
  }
  const std::string e = load_error();
  EXPECT_NE(e.find("tensor \"backbone.conv2_2.weight\": expected dtype I8 in an int8 model, found F32"),
            std::string::npos)
      << e;
}

}  // namespace
}  // namespace retrace::models::int8
