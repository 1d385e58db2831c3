// The oneDNN int8 engine against the int8 reference, tensor by tensor: on seeded random inputs and
// on real frames of the forest-small recording, for tiny networks of every head kind (odd sizes,
// both vectorisations, NetVLAD with and without input normalisation or projection, VGG and
// MobileNetV2 backbones) and for narrow VGG16 and MobileNetV2 presets, with 1 and 2 threads,
// every int8 intermediate must be within 1 LSB of the reference's, and the final descriptors
// within cosine 0.9998. The seed is printed (replay with RETRACE_TEST_SEED=N).
#include "models/onednn/onednn_int8_engine.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <fmt/format.h>
#include <opencv2/imgcodecs.hpp>

#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <random>

#include "models/engine.h"
#include "models/int8/int8_engine.h"
#include "models/preprocess.h"
#include "tests/models/int8_fixture.h"
#include "tests/models/parity.h"
#include "tests/models/tiny_networks.h"
#include "tests/support/test_support.h"

namespace retrace::models::onednn {
namespace {

using ::testing::HasSubstr;
using int8::QIntermediates;
using testing::preset;

// End to end, each layer's 1-LSB tie differences feed the next; with 7-bit weights the narrow
// pose branch at 64x64 ends at cosine 0.99988 (8-bit weights: above 0.9999). The per-layer bound
// is the contract; this one catches a layer that drifts systematically.
constexpr double kCosine = 0.9998;
// int8 against fp32 on random weights: the quantization error itself (0.99998 measured, printed);
// a misplaced stride, padding or add drops it far lower.
constexpr double kFp32Cosine = 0.999;

#define SKIP_WITHOUT_VNNI()                                                                 \
  do {                                                                                      \
    if (const std::string why = int8_unsupported_reason(kPortableWeightBits); !why.empty()) \
      GTEST_SKIP() << why;                                                                  \
  } while (false)

using Case = testing::NamedNetwork;

std::vector<Case> cases() {
  std::vector<Case> all = testing::tiny_networks_of_every_kind();
  for (const char* spec : {"netvlad:vgg16-w1/8@112", "fcnorm:vgg16-w1/16@64", "pose_regressor:vgg16-w1/8@64",
                           "netvlad:mobilenetv2-w0.5@96", "pose_regressor:mobilenetv2-w0.35-b14@64"})
    all.push_back({spec, preset(spec)});
  return all;
}

// Every tensor the reference traced is traced by the fast engine too, with the same shape and
// quantization, and no element is more than 1 LSB away. Returns how many elements differ.
std::size_t expect_within_one_lsb(const QIntermediates& fast, const QIntermediates& reference) {
  std::size_t differing = 0;
  EXPECT_EQ(fast.size(), reference.size());
  for (const auto& [name, want] : reference) {
    SCOPED_TRACE(name);
    const auto it = fast.find(name);
    if (it == fast.end()) {
      ADD_FAILURE() << "the fast engine did not trace " << name;
      continue;
    }
    const int8::QTensor& got = it->second;
    EXPECT_EQ(got.q, want.q);
    EXPECT_EQ(got.channels, want.channels);
    EXPECT_EQ(got.height, want.height);
    EXPECT_EQ(got.width, want.width);
    if (got.data.size() != want.data.size()) {
      ADD_FAILURE() << "sizes " << got.data.size() << " and " << want.data.size();
      continue;
    }
    int worst = 0;
    std::size_t worst_at = 0;
    for (std::size_t i = 0; i < want.data.size(); ++i) {
      const int diff = std::abs(got.data[i] - want.data[i]);
      differing += diff != 0 ? 1 : 0;
      if (diff > worst) {
        worst = diff;
        worst_at = i;
      }
    }
    EXPECT_LE(worst, 1) << "element " << worst_at << ": " << got.data[worst_at] << " vs reference "
                        << want.data[worst_at];
  }
  return differing;
}

int8::Int8Traced& traced(InferenceEngine& engine) {
  auto* t = dynamic_cast<int8::Int8Traced*>(&engine);
  EXPECT_NE(t, nullptr) << engine.describe();
  return *t;
}

// The largest element difference between two traces, over the tensors of both (end to end,
// where one layer's 1-LSB differences feed the next and can grow: printed, not bounded).
int max_difference(const QIntermediates& a, const QIntermediates& b) {
  int worst = 0;
  for (const auto& [name, t] : a) {
    const auto it = b.find(name);
    if (it == b.end() || it->second.data.size() != t.data.size()) continue;
    for (std::size_t i = 0; i < t.data.size(); ++i) worst = std::max(worst, std::abs(t.data[i] - it->second.data[i]));
  }
  return worst;
}

// Runs both engines on each input. Per layer: the reference, fed the fast engine's intermediates
// (Int8ReferenceEngine's `feed`), computes each layer from the fast engine's input of that layer,
// and the fast engine's output must be within 1 LSB of it everywhere. End to end: independent runs
// give descriptors (and branch vectors) within cosine kCosine.
void compare(const Case& c, const ModelFile& model, const std::vector<FeatureMap>& inputs) {
  auto reference = int8::Int8ReferenceEngine::create(model);
  ASSERT_TRUE(reference) << reference.message();
  for (const int threads : {1, 2}) {
    SCOPED_TRACE(fmt::format("{}, {} threads", c.label, threads));
    auto engine = make_int8_engine(model, threads);
    ASSERT_TRUE(engine) << engine.message();
    EXPECT_THAT((*engine)->describe(), HasSubstr("int8-onednn"));
    int8::Int8Traced& fast = traced(**engine);
    std::size_t differing = 0;
    int end_to_end = 0;
    const bool pose = c.network.head_kind == HeadKind::kPoseRegressor;
    std::vector<std::vector<float>> branches;
    for (const FeatureMap& input : inputs) {
      QIntermediates got;
      QIntermediates local;
      QIntermediates independent;
      if (!pose) {
        auto b = fast.encode_traced(input, got);
        ASSERT_TRUE(b) << b.message();
        ASSERT_TRUE(reference->encode(input, nullptr, &local, &got));
        auto a = reference->encode(input, nullptr, &independent);
        ASSERT_TRUE(a) << a.message();
        differing += expect_within_one_lsb(got, local);
        end_to_end = std::max(end_to_end, max_difference(got, independent));
        EXPECT_GT(testing::cosine(*a, *b), kCosine);
        // The untraced path gives the same descriptor as the traced one.
        auto plain = (*engine)->encode(input);
        ASSERT_TRUE(plain) << plain.message();
        EXPECT_EQ(*plain, *b);
        continue;
      }
      auto b = fast.branch_vector_traced(input, got);
      ASSERT_TRUE(b) << b.message();
      ASSERT_TRUE(reference->branch_vector(input, nullptr, &local, &got));
      auto a = reference->branch_vector(input, nullptr, &independent);
      ASSERT_TRUE(a) << a.message();
      differing += expect_within_one_lsb(got, local);
      end_to_end = std::max(end_to_end, max_difference(got, independent));
      EXPECT_GT(testing::cosine(*a, *b), kCosine);
      branches.push_back(*b);
    }
    // The regressor head on the fast engine's branch vectors, per layer and end to end.
    for (std::size_t i = 0; i + 1 < branches.size(); ++i) {
      QIntermediates got;
      QIntermediates local;
      auto b = fast.regress_traced(branches[i], branches[i + 1], got);
      ASSERT_TRUE(b) << b.message();
      ASSERT_TRUE(reference->regress(branches[i], branches[i + 1], nullptr, &local, &got));
      auto a = reference->regress(branches[i], branches[i + 1], nullptr);
      ASSERT_TRUE(a) << a.message();
      differing += expect_within_one_lsb(got, local);
      const std::vector<float> va(a->begin(), a->end());
      const std::vector<float> vb(b->begin(), b->end());
      EXPECT_GT(testing::cosine(va, vb), kCosine) << "7 outputs";
    }
    // Diagnostics: how often oneDNN's single float rounding and gemmlowp's two differ (near
    // rounding ties), and how far that grows end to end.
    std::printf("%s, %d threads: %zu int8 elements 1 LSB off the reference layer; end to end at most %d LSB\n",
                c.label.c_str(), threads, differing, end_to_end);
  }
}

// Each case draws from a generator of its own, seeded from the test's seed and the case's label, so
// adding a network to the list leaves the others' weights and inputs as they were.
std::mt19937_64 case_rng(std::uint64_t seed, const std::string& label) {
  std::uint64_t h = 1469598103934665603ULL;  // FNV-1a
  for (const char ch : label) h = (h ^ static_cast<unsigned char>(ch)) * 1099511628211ULL;
  std::seed_seq seq{seed, h};
  return std::mt19937_64(seq);
}

TEST(OnednnInt8EngineTest, WithinOneLsbOfTheReferenceOnRandomInputs) {
  SKIP_WITHOUT_VNNI();
  const std::uint64_t seed = retrace::testing::seeded_rng(411)();
  for (const Case& c : cases()) {
    auto rng = case_rng(seed, c.label);
    testing::Quantized q = testing::make_quantized(c.network, testing::random_inputs(rng, c.network, 4));
    compare(c, q.int8, testing::random_inputs(rng, c.network, 3));
  }
}

// Frames of the forest-small recording, preprocessed as the pipeline does: calibrated on some,
// compared on others (real images have large flat areas and saturated skies, unlike noise).
TEST(OnednnInt8EngineTest, WithinOneLsbOfTheReferenceOnRecordedFrames) {
  SKIP_WITHOUT_VNNI();
  const std::filesystem::path dir = retrace::testing::forest_small_dir();
  if (!std::filesystem::exists(dir / "frames.csv")) GTEST_SKIP() << "no forest-small recording at " << dir;
  for (const char* spec : {"netvlad:vgg16-w1/8@112", "pose_regressor:vgg16-w1/16@64"}) {
    const Case c{spec, preset(spec)};
    const Preprocessing pre = default_metadata(c.network).preprocessing;
    const auto frames = [&](std::initializer_list<int> indices) {
      std::vector<FeatureMap> out;
      for (const int i : indices) {
        const std::string file = (dir / fmt::format("left/{:06d}.png", i)).string();
        const cv::Mat image = cv::imread(file, cv::IMREAD_COLOR);
        EXPECT_FALSE(image.empty()) << file;
        auto m = preprocess(image, pre);
        EXPECT_TRUE(m) << m.message();
        if (m) out.push_back(std::move(*m));
      }
      return out;
    };
    testing::Quantized q = testing::make_quantized(c.network, frames({0, 20, 40, 60}));
    compare(c, q.int8, frames({10, 50, 90}));
  }
}

// MobileNetV2 against the fp32 reference, end to end (the per-layer contract is the parity above):
// strides, TensorFlow's asymmetric padding on the stem and the stride-2 depthwise conv, ReLU6 and
// the shortcut add must all be in place for the descriptor to stay this close to fp32's.
TEST(OnednnInt8EngineTest, MobileNetV2StaysCloseToTheFp32Reference) {
  SKIP_WITHOUT_VNNI();
  auto rng = retrace::testing::seeded_rng(415);
  for (const char* spec : {"netvlad:mobilenetv2-w0.5@96"}) {
    SCOPED_TRACE(spec);
    const NetworkDescription network = preset(spec);
    testing::Quantized q = testing::make_quantized(network, testing::random_inputs(rng, network, 4));
    auto engine = make_int8_engine(q.int8, 1);
    ASSERT_TRUE(engine) << engine.message();
    EXPECT_THAT((*engine)->describe(), HasSubstr("dw conv: "));
    EXPECT_THAT((*engine)->describe(), HasSubstr("add: "));
    for (const FeatureMap& input : testing::random_inputs(rng, network, 2)) {
      auto want = q.fp32.encode(input);
      auto got = (*engine)->encode(input);
      ASSERT_TRUE(want && got) << want.message() << got.message();
      const double cosine = testing::cosine(*want, *got);
      std::printf("%s: int8-onednn vs fp32 reference, cosine %.5f\n", spec, cosine);
      EXPECT_GT(cosine, kFp32Cosine);
    }
  }
}

TEST(OnednnInt8EngineTest, AutoPicksItForInt8FilesAndTheReferenceStaysSelectable) {
  SKIP_WITHOUT_VNNI();
  auto rng = retrace::testing::seeded_rng(412);
  const NetworkDescription network = testing::tiny_netvlad();
  testing::Quantized q = testing::make_quantized(network, testing::random_inputs(rng, network, 2));
  auto fast = make_engine(q.int8, {.kind = "auto", .threads = 1});
  ASSERT_TRUE(fast) << fast.message();
  EXPECT_THAT((*fast)->describe(), HasSubstr("int8-onednn"));
  EXPECT_THAT((*fast)->describe(), HasSubstr("isa: "));
  EXPECT_THAT((*fast)->describe(), HasSubstr("conv: "));
  auto reference = make_engine(q.int8, {.kind = "int8-reference"});
  ASSERT_TRUE(reference) << reference.message();
  EXPECT_THAT((*reference)->describe(), HasSubstr("int8-reference"));
  // The wrong calls are refused, as by the other engines.
  EXPECT_FALSE((*fast)->branch_vector(testing::random_input(rng, network)));
  FeatureMap wrong(3, 5, 5);
  auto bad = (*fast)->encode(wrong);
  ASSERT_FALSE(bad);
  EXPECT_THAT(bad.message(), HasSubstr("the network expects 3x12x10"));
}

TEST(OnednnInt8EngineTest, RefusesAnFp32File) {
  const NetworkDescription network = testing::tiny_fc(false);
  auto bytes = serialise_safetensors(to_tensor_data(network, random_weights(network)),
                                     metadata_to_strings(default_metadata(network)));
  ASSERT_TRUE(bytes);
  auto fp32 = ModelFile::from_bytes(std::move(*bytes), "fp32.safetensors");
  ASSERT_TRUE(fp32) << fp32.message();
  auto engine = make_engine(*fp32, {.kind = std::string(kInt8Kind)});
  ASSERT_FALSE(engine);
  EXPECT_THAT(engine.message(), HasSubstr("this is an fp32 model"));
}

// 8-bit weights reach 127, where a u8 x s8 pair sum (2 * 255 * 127) overflows the int16 that
// kernels without VNNI sum into: the engine runs them only where VNNI makes that exact, and then
// within 1 LSB of the reference; elsewhere it refuses, naming the remedy, and auto takes the
// reference.
TEST(OnednnInt8EngineTest, EightBitWeightsRunOnlyWhereTheyAreExact) {
  auto rng = retrace::testing::seeded_rng(413);
  const Case c{"netvlad:vgg16-w1/16@64", preset("netvlad:vgg16-w1/16@64")};
  testing::Quantized q = testing::make_quantized(c.network, testing::random_inputs(rng, c.network, 3),
                                                 int8::RangeMethod::kMinmax, 8);
  const std::string why = int8_unsupported_reason(8);
  EXPECT_EQ(why, int8_unsupported_reason(q.int8));
  if (why.empty()) {
    compare(c, q.int8, testing::random_inputs(rng, c.network, 2));
    return;
  }
  auto engine = make_int8_engine(q.int8, 1);
  ASSERT_FALSE(engine);
  EXPECT_THAT(engine.message(), HasSubstr("--weight-bits 7"));
  auto fallback = make_engine(q.int8, {.kind = "auto", .threads = 1});
  ASSERT_TRUE(fallback) << fallback.message();
  EXPECT_THAT((*fallback)->describe(), HasSubstr("int8-reference"));
}

// The CTest entries that rerun this file under ONEDNN_MAX_CPU_ISA caps without VNNI set
// RETRACE_ONEDNN_CAPPED: there the cap must have taken effect (8-bit files refused) and the
// 7-bit parity tests above must have run, not skipped.
TEST(OnednnInt8EngineTest, AnIsaCapWithoutVnniTakesEffect) {
  const char* capped = std::getenv("RETRACE_ONEDNN_CAPPED");
  if (capped == nullptr)
    GTEST_SKIP() << "not under an ONEDNN_MAX_CPU_ISA cap (set by the isa_* CTest entries)";
  EXPECT_THAT(int8_unsupported_reason(8), HasSubstr("without VNNI")) << "ONEDNN_MAX_CPU_ISA=" << capped;
  EXPECT_EQ(int8_unsupported_reason(kPortableWeightBits), "");
  auto rng = retrace::testing::seeded_rng(414);
  const NetworkDescription network = testing::tiny_netvlad();
  testing::Quantized q = testing::make_quantized(network, testing::random_inputs(rng, network, 2));
  auto engine = make_engine(q.int8, {.kind = "auto", .threads = 1});
  ASSERT_TRUE(engine) << engine.message();
  EXPECT_THAT((*engine)->describe(), HasSubstr("int8-onednn"));
  EXPECT_THAT((*engine)->describe(), ::testing::Not(HasSubstr("vnni")));
}

}  // namespace
}  // namespace retrace::models::onednn
