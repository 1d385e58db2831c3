// The int8 path: gemmlowp fixed-point primitives on hand-computed cases, quantise/dequantise round
// trips, the int8 reference against a naive integer convolution (exact) and against the fp32
// reference (close), and the loader's refusal of broken int8 model files.
#include <gtest/gtest.h>

#include <cmath>
#include <map>
#include <nlohmann/json.hpp>
#include <random>
#include <string>
#include <vector>

#include "models/engine.h"
#include "models/int8/fixed_point.h"
#include "models/int8/int8_engine.h"
#include "models/int8/quantize.h"
#include "models/model_file.h"
#include "models/quantisation.h"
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
  EXPECT_EQ(saturating_rounding_doubling_high_mul(1, k2p30), 1);     // 0.5 -> 1
  EXPECT_EQ(saturating_rounding_doubling_high_mul(3, k2p30), 2);     // 1.5 -> 2
  EXPECT_EQ(saturating_rounding_doubling_high_mul(-1, k2p30), 0);    // -0.5 -> 0 (ties towards +inf)
  EXPECT_EQ(saturating_rounding_doubling_high_mul(-3, k2p30), -1);   // -1.5 -> -1
  EXPECT_EQ(saturating_rounding_doubling_high_mul(-5, k2p30), -2);   // -2.5 -> -2
  EXPECT_EQ(saturating_rounding_doubling_high_mul(7, -k2p30), -3);   // -3.5 -> -3
  EXPECT_EQ(saturating_rounding_doubling_high_mul(kInt32Max, kInt32Max), kInt32Max - 1);
  // The one overflow: (-2^31)^2 / 2^31 = 2^31 does not fit.
  EXPECT_EQ(saturating_rounding_doubling_high_mul(kInt32Min, kInt32Min), kInt32Max);
  EXPECT_EQ(saturating_rounding_doubling_high_mul(kInt32Min, kInt32Max), kInt32Min + 1);
}

TEST(FixedPoint, RoundingDivideByPotRoundsHalfAwayFromZero) {
  EXPECT_EQ(rounding_divide_by_pot(5, 1), 3);     // 2.5
  EXPECT_EQ(rounding_divide_by_pot(-5, 1), -3);   // -2.5
  EXPECT_EQ(rounding_divide_by_pot(-3, 1), -2);   // -1.5
  EXPECT_EQ(rounding_divide_by_pot(6, 2), 2);     // 1.5
  EXPECT_EQ(rounding_divide_by_pot(-6, 2), -2);   // -1.5
  EXPECT_EQ(rounding_divide_by_pot(-7, 2), -2);   // -1.75
  EXPECT_EQ(rounding_divide_by_pot(5, 2), 1);     // 1.25
  EXPECT_EQ(rounding_divide_by_pot(-5, 2), -1);   // -1.25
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
  check(1e-12, 0, 0);                      // below 2^-32: every product rounds to 0
  check(1.0 - std::ldexp(1.0, -40), k2p30, 1);  // the mantissa rounds up to 1.0: renormalised
  // m = M0 * 2^(shift - 31) holds to within half a unit of M0.
  for (const double m : {0.0123, 0.9, 1.7e-5, 42.0}) {
    const QuantizedMultiplier q = quantize_multiplier(m);
    EXPECT_NEAR(std::ldexp(static_cast<double>(q.multiplier), q.shift - 31), m, std::ldexp(0.5, q.shift - 31));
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
  EXPECT_EQ(quantize_value(0.25F, 0.5F, 3, -128, 127), 4);    // 0.5 -> 1, + 3
  EXPECT_EQ(quantize_value(-0.25F, 0.5F, 3, -128, 127), 2);   // -0.5 -> -1
  EXPECT_EQ(quantize_value(1000.0F, 0.5F, 0, -128, 127), 127);
  EXPECT_EQ(quantize_value(-1.0F, 0.5F, 0, 0, 255), 0);
  EXPECT_EQ(quantize_value(std::nanf(""), 1.0F, 0, 0, 255), 255);  // NaN saturates, never UB
}

TEST(QuantiseRoundTrip, ActivationsMapZeroExactlyAndStayWithinHalfAStep) {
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
    for (std::size_t i = 0; i < m.data.size(); ++i) EXPECT_LE(std::fabs(back.data[i] - m.data[i]), q.scale * 0.5001F);
    // Dequantised values are fixed points of the round trip.
    EXPECT_EQ(quantize(back, q).data, t.data);
  }
  // A range that does not contain 0 is widened to it.
  const ActivationQuant positive = activation_params({2.0F, 3.0F}, false);
  EXPECT_EQ(quantize_value(0.0F, positive.scale, positive.zero_point, -128, 127), positive.zero_point);
  EXPECT_EQ(positive.zero_point, -128);
}

TEST(QuantiseRoundTrip, WeightsPerOutputChannelSymmetric) {
  std::mt19937_64 rng = retrace::testing::seeded_rng(6);
  std::vector<float> w = naive::random_values(rng, 4 * 10);
  for (int i = 10; i < 20; ++i) w[i] *= 100.0F;  // channel 1 much larger: its own scale
  for (int i = 20; i < 30; ++i) w[i] = 0.0F;     // an all-zero channel
  const QuantisedWeights q = quantize_weights(w, 4, 8);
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
  const QuantisedWeights q7 = quantize_weights(w, 4, 7);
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
using testing::make_quantised;
using testing::Quantised;
using testing::random_inputs;

TEST(Int8Reference, FirstConvolutionEqualsANaiveIntegerConvolution) {
  std::mt19937_64 rng = retrace::testing::seeded_rng(21);
  const NetworkDescription network = testing::tiny_netvlad();
  Quantised q = make_quantised(network, random_inputs(rng, network, 4));
  auto engine = Int8ReferenceEngine::create(q.int8);
  ASSERT_TRUE(engine) << engine.message();
  QIntermediates quantised;
  ASSERT_TRUE(engine->encode(random_inputs(rng, network, 1)[0], nullptr, &quantised));
  const QTensor& in = quantised.at("input");
  const QTensor& out = quantised.at("backbone.conv1_1");
  auto params = quantisation_from_json(q.int8.metadata().quantisation, network);
  ASSERT_TRUE(params);
  const auto w = *q.int8.read_i8("backbone.conv1_1.weight");
  const auto b = *q.int8.read_i32("backbone.conv1_1.bias");
  const std::vector<float>& ws = params->weights.at("backbone.conv1_1.weight");
  ASSERT_TRUE(out.q.is_unsigned);
  int checked = 0;
  for (int o = 0; o < out.channels; ++o) {
    const QuantizedMultiplier m =
        quantize_multiplier(static_cast<double>(in.q.scale) * ws[o] / out.q.scale);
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
        const int expected = std::clamp(multiply_by_quantized_multiplier(static_cast<std::int32_t>(acc), m), 0, 255);
        ASSERT_EQ(out.data[(o * out.height + y) * out.width + x], expected) << "o " << o << " y " << y << " x " << x;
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
  for (const RangeMethod method : {RangeMethod::minmax, RangeMethod::percentile}) {
    Quantised q = make_quantised(*network, random_inputs(rng, *network, 8), method);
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
    EXPECT_GT(worst, 0.98) << "method " << (method == RangeMethod::minmax ? "minmax" : "percentile");
  }
}

TEST(Int8Reference, FcAndPoseHeadsCloseToFp32) {
  std::mt19937_64 rng = retrace::testing::seeded_rng(23);
  for (const char* preset : {"fcnorm:vgg16-w1/16@32", "fc:vgg16-w1/16@32"}) {
    auto network = network_preset(preset);
    ASSERT_TRUE(network) << network.message();
    Quantised q = make_quantised(*network, random_inputs(rng, *network, 8));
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
  Quantised q = make_quantised(*pose, random_inputs(rng, *pose, 8));
  auto engine = Int8ReferenceEngine::create(q.int8);
  ASSERT_TRUE(engine) << engine.message();
  const auto inputs = random_inputs(rng, *pose, 2);
  auto a32 = q.fp32.branch_vector(inputs[0]);
  auto b32 = q.fp32.branch_vector(inputs[1]);
  auto a8 = engine->branch_vector(inputs[0]);
  auto b8 = engine->branch_vector(inputs[1]);
  ASSERT_TRUE(a32 && b32 && a8 && b8);
  EXPECT_GT(cosine(*a32, *a8), 0.98);
  auto y32 = q.fp32.regress(*a32, *b32);
  auto y8 = engine->regress(*a8, *b8);
  ASSERT_TRUE(y32 && y8);
  const std::vector<float> v32(y32->begin(), y32->end());
  const std::vector<float> v8(y8->begin(), y8->end());
  EXPECT_GT(cosine(v32, v8), 0.98);
}

TEST(Int8Engine, FactoryRefusesMismatchedKinds) {
  std::mt19937_64 rng = retrace::testing::seeded_rng(24);
  const NetworkDescription network = testing::tiny_fc(false);
  Quantised q = make_quantised(network, random_inputs(rng, network, 2));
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
    Quantised q = make_quantised(network_, random_inputs(rng, network_, 2));
    metadata_ = q.int8.metadata();
    for (const TensorEntry& t : q.int8.tensors()) {
      const auto bytes = q.int8.data(t);
      tensors_.push_back({t.name, t.dtype, t.shape, {bytes.begin(), bytes.end()}});
    }
    quantisation_ = nlohmann::json::parse(metadata_.quantisation);
  }
  // The loader's message for the file with `quantisation_` (as edited) and `tensors_`.
  std::string load_error() {
    metadata_.quantisation = quantisation_.dump();
    auto bytes = serialise_safetensors(tensors_, metadata_to_strings(metadata_));
    EXPECT_TRUE(bytes) << bytes.message();
    auto parsed = parse_model(*bytes, "q.safetensors");
    return parsed ? std::string() : parsed.message();
  }
  // The int8 reference engine's message for that file ("" when it loads).
  std::string engine_error() {
    metadata_.quantisation = quantisation_.dump();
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
  nlohmann::json quantisation_;
};

TEST_F(BrokenInt8File, TheUnbrokenFileLoads) { EXPECT_EQ(load_error(), ""); }

TEST_F(BrokenInt8File, MissingActivationScaleNamesTheTensor) {
  quantisation_["activations"].erase("backbone.conv2_1");
  const std::string e = load_error();
  EXPECT_NE(e.find("q.safetensors"), std::string::npos) << e;
  EXPECT_NE(e.find("\"backbone.conv2_1\" missing"), std::string::npos) << e;
}

TEST_F(BrokenInt8File, WrongNumberOfChannelScalesNamesTheWeight) {
  quantisation_["weights"]["backbone.conv1_1.weight"].erase(0);
  const std::string e = load_error();
  EXPECT_NE(e.find("backbone.conv1_1.weight"), std::string::npos) << e;
  EXPECT_NE(e.find("expected 4 per-channel scales, found 3"), std::string::npos) << e;
}

TEST_F(BrokenInt8File, MissingWeightScalesNameTheWeight) {
  quantisation_["weights"].erase("projection.weight");
  const std::string e = load_error();
  EXPECT_NE(e.find("\"projection.weight\" missing"), std::string::npos) << e;
}

TEST_F(BrokenInt8File, PostReluTensorMustBeU8WithZeroPointZero) {
  quantisation_["activations"]["backbone.conv1_1"]["dtype"] = "I8";
  const std::string e = load_error();
  EXPECT_NE(e.find("backbone.conv1_1"), std::string::npos) << e;
  EXPECT_NE(e.find("must be U8 with zero point 0"), std::string::npos) << e;
}

TEST_F(BrokenInt8File, BadScaleAndZeroPointAreRefused) {
  quantisation_["activations"]["input"]["scale"] = -1.0;
  EXPECT_NE(load_error().find("quantisation.activations.\"input\".scale"), std::string::npos);
  quantisation_["activations"]["input"]["scale"] = 0.1;
  quantisation_["activations"]["input"]["zero_point"] = 200;  // I8 needs -128..127
  EXPECT_NE(load_error().find("zero_point: expected -128..127"), std::string::npos) << load_error();
}

TEST_F(BrokenInt8File, UnknownSchemeAndUnknownActivationAreRefused) {
  quantisation_["activations"]["backbone.conv9_9"] = quantisation_["activations"]["input"];
  EXPECT_NE(load_error().find("\"backbone.conv9_9\" is not an activation"), std::string::npos) << load_error();
  quantisation_["activations"].erase("backbone.conv9_9");
  quantisation_["scheme"] = "int4";
  EXPECT_NE(load_error().find("quantisation.scheme: expected \"int8-per-channel-v1\""), std::string::npos)
      << load_error();
}

TEST_F(BrokenInt8File, WeightBitsAreSevenByDefaultAndOnlySevenOrEight) {
  EXPECT_EQ(quantisation_["weight_bits"], 7);
  quantisation_["weight_bits"] = 6;
  EXPECT_NE(load_error().find("weight_bits"), std::string::npos) << load_error();
  // Files written before the field existed hold 8-bit weights.
  quantisation_.erase("weight_bits");
  EXPECT_EQ(load_error(), "");
  auto params = quantisation_from_json(quantisation_.dump(), network_);
  ASSERT_TRUE(params) << params.message();
  EXPECT_EQ(params->weight_bits, 8);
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
  quantisation_["weight_bits"] = 8;  // the same value is fine in an 8-bit file
  EXPECT_EQ(engine_error(), "");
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
