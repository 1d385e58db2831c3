// The oneDNN fp32 engine against the fp32 reference on the same seeded random weights and inputs,
// for every head kind, on tiny networks (odd sizes, every vectorisation, both backbone families) and
// on narrow VGG16 and MobileNetV2 presets (real layer structure, blocked layouts, depthwise convs,
// strides, asymmetric padding, shortcut adds), with 1 and 2 threads.
#include "models/onednn/onednn_fp32_engine.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "models/engine.h"
#include "models/random_model.h"
#include "models/reference/reference_engine.h"
#include "tests/models/naive.h"
#include "tests/models/parity.h"
#include "tests/models/tiny_networks.h"
#include "tests/support/test_support.h"

namespace retrace::models::onednn {
namespace {

using ::testing::HasSubstr;
using Weights = std::map<std::string, std::vector<float>>;

constexpr double kTolerance = 1e-4;

using testing::preset;
using testing::random_input;

using Case = testing::NamedNetwork;

std::vector<Case> cases() {
  std::vector<Case> all = testing::tiny_networks_of_every_kind();
  for (const char* spec : {"netvlad:vgg16-w1/4@112", "fcnorm:vgg16-w1/8@64", "pose_regressor:vgg16-w1/4@112",
                           "netvlad:mobilenetv2-w0.5@96", "pose_regressor:mobilenetv2-w0.35-b14@64"})
    all.push_back({spec, preset(spec)});
  return all;
}


TEST(OnednnFp32EngineTest, MatchesReferenceForEveryHeadKind) {
  auto rng = retrace::testing::seeded_rng(401);
  for (const Case& c : cases()) {
    const Weights w = random_weights(c.network, {rng(), /*random_biases=*/true});
    auto reference = reference::ReferenceEngine::create(c.network, w);
    ASSERT_TRUE(reference) << c.label << ": " << reference.message();
    for (const int threads : {1, 2}) {
      SCOPED_TRACE(c.label + ", threads " + std::to_string(threads));
      auto engine = make_fp32_engine(c.network, w, threads);
      ASSERT_TRUE(engine) << engine.message();
      // Twice with different inputs: a second call must not see state of the first.
      for (int round = 0; round < 2; ++round) {
        const FeatureMap a = random_input(rng, c.network);
        if (c.network.head_kind != HeadKind::kPoseRegressor) {
          auto want = reference->encode(a);
          auto got = (*engine)->encode(a);
          ASSERT_TRUE(want && got) << want.message() << got.message();
          EXPECT_LE(testing::relative_max_error(*got, *want), kTolerance);
          continue;
        }
        const FeatureMap b = random_input(rng, c.network);
        auto want_a = reference->branch_vector(a);
        auto want_b = reference->branch_vector(b);
        auto got_a = (*engine)->branch_vector(a);
        auto got_b = (*engine)->branch_vector(b);
        ASSERT_TRUE(want_a && want_b && got_a && got_b);
        EXPECT_LE(testing::relative_max_error(*got_a, *want_a), kTolerance);
        EXPECT_LE(testing::relative_max_error(*got_b, *want_b), kTolerance);
        // The head on the reference's own branch vectors, so only the dense layers are compared.
        auto want = reference->regress(*want_a, *want_b);
        auto got = (*engine)->regress(*want_a, *want_b);
        ASSERT_TRUE(want && got);
        EXPECT_LE(testing::relative_max_error(*got, *want), kTolerance);
      }
    }
  }
}

TEST(OnednnFp32EngineTest, DescribesTheConvolutionKernels) {
  const NetworkDescription n = testing::tiny_fc(false);
  auto engine = make_fp32_engine(n, random_weights(n), 1);
  ASSERT_TRUE(engine) << engine.message();
  const std::string text = (*engine)->describe();
  EXPECT_THAT(text, HasSubstr("onednn-fp32"));
  EXPECT_THAT(text, HasSubstr("conv: "));
  EXPECT_THAT(text, HasSubstr("pool: "));
  EXPECT_THAT(text, HasSubstr("ip: "));
}

// MobileNetV2's layers as their own primitives: depthwise convs, the shortcut adds (no pools).
TEST(OnednnFp32EngineTest, DescribesTheMobileNetV2Kernels) {
  const NetworkDescription n = testing::tiny_mobilenet_netvlad();
  auto engine = make_fp32_engine(n, random_weights(n), 1);
  ASSERT_TRUE(engine) << engine.message();
  const std::string text = (*engine)->describe();
  EXPECT_THAT(text, HasSubstr("conv: "));
  EXPECT_THAT(text, HasSubstr("dw conv: "));
  EXPECT_THAT(text, HasSubstr("add: "));
  EXPECT_THAT(text, ::testing::Not(HasSubstr("pool: ")));
}

TEST(OnednnFp32EngineTest, RefusesWrongInputsAndCallsForTheOtherFamily) {
  const NetworkDescription n = testing::tiny_netvlad(5);
  auto engine = make_fp32_engine(n, random_weights(n), 1);
  ASSERT_TRUE(engine) << engine.message();
  FeatureMap wrong(3, n.backbone.input_height + 1, n.backbone.input_width);
  EXPECT_THAT((*engine)->encode(wrong).message(), HasSubstr("the network expects 3x12x10"));
  EXPECT_THAT((*engine)->branch_vector(FeatureMap(3, 12, 10)).message(), HasSubstr("needs a pose regressor"));
  EXPECT_THAT((*engine)->regress({}, {}).message(), HasSubstr("needs a pose regressor"));

  const NetworkDescription p = testing::tiny_pose();
  auto pose = make_fp32_engine(p, random_weights(p), 1);
  ASSERT_TRUE(pose) << pose.message();
  EXPECT_THAT((*pose)->encode(FeatureMap(3, 12, 10)).message(), HasSubstr("pose regressor"));
  EXPECT_THAT((*pose)->regress({1.0F}, {2.0F}).message(), HasSubstr("branch vectors have 1 and 1 values"));
}

TEST(OnednnFp32EngineTest, RefusesMissingAndMisSizedTensorsByName) {
  const NetworkDescription n = testing::tiny_fc(true);
  Weights w = random_weights(n);
  w.at("fc.fc2.weight").pop_back();
  EXPECT_THAT(make_fp32_engine(n, w, 1).message(), HasSubstr("\"fc.fc2.weight\": expected 40 values, found 39"));
  w.erase("backbone.conv2_1.bias");
  EXPECT_THAT(make_fp32_engine(n, w, 1).message(), HasSubstr("\"backbone.conv2_1.bias\" missing"));
}

TEST(OnednnFp32EngineTest, MadeByTheFactoryFromAModelFile) {
  const NetworkDescription n = testing::tiny_netvlad(5);
  const Weights w = random_weights(n, {3, true});
  retrace::testing::ScratchDir dir("onednn_fp32");
  ASSERT_TRUE(write_model_file(dir.file("m.safetensors"), default_metadata(n), to_tensor_data(n, w)));
  auto model = ModelFile::open(dir.file("m.safetensors"));
  ASSERT_TRUE(model) << model.message();
  EXPECT_THAT(engine_kinds(), ::testing::Contains(std::string(kFp32Kind)));
  auto engine = make_engine(*model, {std::string(kFp32Kind), 2});
  ASSERT_TRUE(engine) << engine.message();
  EXPECT_THAT((*engine)->describe(), HasSubstr("2 threads"));
  auto reference = reference::ReferenceEngine::create(*model);
  ASSERT_TRUE(reference);
  auto rng = retrace::testing::seeded_rng(402);
  const FeatureMap input = random_input(rng, n);
  auto want = reference->encode(input);
  auto got = (*engine)->encode(input);
  ASSERT_TRUE(want && got);
  EXPECT_LE(testing::relative_max_error(*got, *want), kTolerance);
}

}  // namespace
}  // namespace retrace::models::onednn
