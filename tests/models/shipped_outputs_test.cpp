// The shipped VGG16 models' outputs (the paper's trained place network, place-vgg16, and the pose
// regressor), bit for bit, as they were before the engines walked the backbone graph
// (models/backbone_graph.h): the fp32 reference and the int8 reference (quantized here, deterministically) on
// a fixed input. The expected hashes were printed by this test built against commit 9115218, the last one
// with a VGG-only walk in each engine; a change to how any engine walks or computes a VGG backbone that
// alters one bit of an output fails here.
//
// The hashes hold for x86-64 builds without -march (Eigen's SSE2 kernels, this project's flags);
// other targets sum the fp32 parts (the whole fp32 engine, NetVLAD's tail of the int8 one) in
// another order, so the test skips there.
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <map>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>

#include "models/int8/int8_engine.h"
#include "models/int8/quantize.h"
#include "models/model_file.h"
#include "models/preprocess.h"
#include "models/reference/reference_engine.h"
#include "tests/models/int8_fixture.h"

namespace retrace::models {
namespace {

std::uint64_t fnv1a(std::span<const float> values) {
  std::uint64_t h = 1469598103934665603ULL;
  for (const float v : values) {
    std::uint32_t bits = 0;
    std::memcpy(&bits, &v, sizeof bits);
    for (int i = 0; i < 4; ++i) {
      h ^= (bits >> (8 * i)) & 0xFFU;
      h *= 1099511628211ULL;
    }
  }
  return h;
}

// A smooth, deterministic image of the network's input shape (no RNG: the same on every libstdc++).
FeatureMap pattern(const NetworkDescription& network, int phase) {
  const BackboneSpec& bb = network.backbone;
  FeatureMap m(bb.input_channels, bb.input_height, bb.input_width);
  for (int c = 0; c < m.channels; ++c)
    for (int y = 0; y < m.height; ++y)
      for (int x = 0; x < m.width; ++x)
        m.at(c, y, x) = static_cast<float>(std::sin(0.11 * x + 0.07 * y * (c + 1) + phase) +
                                           0.5 * std::cos(0.031 * x * y + c + 2 * phase));
  return m;
}

std::string shipped(const char* name) { return std::string(RETRACE_SOURCE_DIR) + "/models/shipped/" + name; }

constexpr bool kHashesHold =
#if defined(__x86_64__) && !defined(__AVX__) && !defined(__FMA__)
    true;
#else
    false;
#endif

struct Outputs {
  std::uint64_t fp32 = 0;
  std::uint64_t int8 = 0;
};

// fp32 reference and int8 reference outputs of one shipped model on pattern(0) and pattern(1).
Outputs run(const std::string& path) {
  Outputs out;
  auto file = ModelFile::open(path);
  EXPECT_TRUE(file) << file.message();
  if (!file) return out;
  auto fp32 = reference::ReferenceEngine::create(*file);
  EXPECT_TRUE(fp32) << fp32.message();
  if (!fp32) return out;
  const NetworkDescription& network = file->network();
  const FeatureMap a = pattern(network, 0);
  const FeatureMap b = pattern(network, 1);

  int8::CalibrationOptions options;
  options.method = int8::RangeMethod::kMinmax;
  int8::Calibrator calibrator(network, options);
  EXPECT_TRUE(calibrator.add_frame(*fp32, a));
  EXPECT_TRUE(calibrator.add_frame(*fp32, b));
  const bool regressor = network.pose_regressor() != nullptr;
  if (regressor) {
    EXPECT_TRUE(calibrator.add_pairs(*fp32));
  }
  auto ranges = calibrator.ranges();
  EXPECT_TRUE(ranges) << ranges.message();
  if (!ranges) return out;
  auto quantized = int8::quantize_model(*file, *ranges, {});
  EXPECT_TRUE(quantized) << quantized.message();
  if (!quantized) return out;
  auto int8_file = testing::loaded_int8_file(*quantized, "int8");
  EXPECT_TRUE(int8_file) << int8_file.message();
  if (!int8_file) return out;
  auto int8 = int8::Int8ReferenceEngine::create(*int8_file);
  EXPECT_TRUE(int8) << int8.message();
  if (!int8) return out;

  if (regressor) {
    auto ya = fp32->regress_images(a, b);
    auto qa = int8->branch_vector(a);
    auto qb = int8->branch_vector(b);
    EXPECT_TRUE(ya && qa && qb);
    if (!ya || !qa || !qb) return out;
    auto yq = int8->regress(*qa, *qb);
    EXPECT_TRUE(yq);
    if (!yq) return out;
    out.fp32 = fnv1a(*ya);
    out.int8 = fnv1a(*yq);
  } else {
    auto da = fp32->encode(a);
    auto qa = int8->encode(a);
    EXPECT_TRUE(da && qa);
    if (!da || !qa) return out;
    out.fp32 = fnv1a(*da);
    out.int8 = fnv1a(*qa);
  }
  std::printf("%s: fp32 %#llx int8 %#llx\n", path.c_str(), static_cast<unsigned long long>(out.fp32),
              static_cast<unsigned long long>(out.int8));
  return out;
}

// The shipped VGG16 files predate the "quantization" spelling of the metadata key: they hold
// "quantisation" = {} and load as fp32 models through the loader's old-key path (models/model_file.h).
// (place.safetensors was written again since, with the new key.)
TEST(ShippedOutputs, ShippedFilesWithTheOldQuantizationKeyLoadAsFp32) {
  for (const char* name : {"place-vgg16.safetensors", "pose.safetensors"}) {
    auto file = ModelFile::open(shipped(name));
    ASSERT_TRUE(file) << file.message();
    EXPECT_EQ(file->raw_metadata().count("quantisation"), 1U) << name;
    EXPECT_EQ(file->raw_metadata().count("quantization"), 0U) << name;
    EXPECT_FALSE(file->metadata().is_int8()) << name;
    EXPECT_EQ(file->metadata().quantization, "{}") << name;
  }
}

TEST(ShippedOutputs, TheShippedPlaceModelHasTheNewQuantizationKeyAndLoadsAsFp32) {
  auto file = ModelFile::open(shipped("place.safetensors"));
  ASSERT_TRUE(file) << file.message();
  EXPECT_EQ(file->raw_metadata().count("quantisation"), 0U);
  EXPECT_EQ(file->raw_metadata().count("quantization"), 1U);
  EXPECT_FALSE(file->metadata().is_int8());
}

TEST(ShippedOutputs, PlaceModelIsBitIdenticalToTheVggWalk) {
  if (!kHashesHold) GTEST_SKIP() << "the expected hashes are of x86-64 SSE2 builds";
  const Outputs got = run(shipped("place-vgg16.safetensors"));
  EXPECT_EQ(got.fp32, 0x3c5fe34c4f83b7efULL);
  EXPECT_EQ(got.int8, 0x1c54ac4bc78f8b4aULL);
}

TEST(ShippedOutputs, PoseModelIsBitIdenticalToTheVggWalk) {
  if (!kHashesHold) GTEST_SKIP() << "the expected hashes are of x86-64 SSE2 builds";
  const Outputs got = run(shipped("pose.safetensors"));
  EXPECT_EQ(got.fp32, 0x759d3e4b649bef72ULL);
  EXPECT_EQ(got.int8, 0x2afb5d0f050d4fcULL);
}

// The shipped place model (MobileNetV2, whose linear project convs amplify the mean error of
// rounded weights) quantized as `retrace quantize` does, calibrated on eight real RTAB-Map images
// and measured on eight others: with bias correction (docs/quantization.md) its int8 descriptors
// are closer to fp32 than without, and close in absolute terms (docs/results.md, "Int8 with bias
// correction": mean cosine 0.92 -> 0.98 here; 0.82 -> 0.98 for the model shipped before it).
TEST(ShippedOutputs, TheShippedPlaceModelsInt8DescriptorsTrackFp32WithBiasCorrection) {
  auto file = ModelFile::open(shipped("place.safetensors"));
  ASSERT_TRUE(file) << file.message();
  auto fp32 = reference::ReferenceEngine::create(*file);
  ASSERT_TRUE(fp32) << fp32.message();
  const auto image = [&](int index) {
    const std::string path = std::string(RETRACE_SOURCE_DIR) + "/tests/data/rtabmap_loop_samples/images/" +
                             std::to_string(index) + ".jpg";
    const cv::Mat bgr = cv::imread(path, cv::IMREAD_COLOR);
    EXPECT_FALSE(bgr.empty()) << path;
    auto input = preprocess(bgr, file->metadata().preprocessing);
    EXPECT_TRUE(input) << input.message();
    return std::move(*input);
  };
  int8::Calibrator calibrator(file->network(), {});
  for (int i = 1; i <= 15; i += 2) ASSERT_TRUE(calibrator.add_frame(*fp32, image(i)));
  auto ranges = calibrator.ranges();
  ASSERT_TRUE(ranges) << ranges.message();
  std::vector<FeatureMap> held_out;
  for (int i = 42; i <= 80; i += 5) held_out.push_back(image(i));
  const auto mean_cosine = [&](bool correct) {
    const auto means = correct ? calibrator.channel_means() : std::map<std::string, std::vector<float>>{};
    auto q = int8::quantize_model(*file, *ranges, {}, kPortableWeightBits, means);
    EXPECT_TRUE(q) << q.message();
    auto int8_file = testing::loaded_int8_file(*q, "int8");
    EXPECT_TRUE(int8_file) << int8_file.message();
    auto int8 = int8::Int8ReferenceEngine::create(*int8_file);
    EXPECT_TRUE(int8) << int8.message();
    double sum = 0;
    for (const FeatureMap& input : held_out) {
      auto a = fp32->encode(input);
      auto b = int8->encode(input);
      EXPECT_TRUE(a && b);
      sum += testing::cosine(*a, *b);
    }
    return sum / static_cast<double>(held_out.size());
  };
  const double plain = mean_cosine(false);
  const double corrected = mean_cosine(true);
  std::printf("shipped place model, int8 vs fp32 mean cosine: plain %.4f, bias-corrected %.4f\n", plain,
              corrected);
  EXPECT_GT(corrected, plain + 0.02);
  EXPECT_GT(corrected, 0.95);
}

}  // namespace
}  // namespace retrace::models
