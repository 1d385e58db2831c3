#include "models/reference/reference_engine.h"

#include <cmath>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <opencv2/core.hpp>

#include "models/preprocess.h"
#include "models/random_model.h"
#include "tests/models/naive.h"
#include "tests/models/tiny_networks.h"
#include "tests/support/test_support.h"

namespace retrace::models::reference {
namespace {

using Weights = std::map<std::string, std::vector<float>>;

Weights weights_for(const NetworkDescription& n, std::uint64_t seed) {
  return random_weights(n, {seed, /*random_biases=*/true});
}

// The backbone as naive loops over its graph.
FeatureMap naive_backbone(const NetworkDescription& n, const Weights& w, const FeatureMap& input) {
  const BackboneGraph g = lower(n.backbone);
  std::vector<FeatureMap> out;
  const auto of = [&](int i) -> const FeatureMap& { return i < 0 ? input : out[i]; };
  for (const BackboneLayer& l : g.layers) {
    if (l.op == LayerOp::kConv) {
      out.push_back(naive::conv2d(of(l.input), w.at(l.name + ".weight"), w.at(l.name + ".bias"), l));
    } else if (l.op == LayerOp::kMaxPool) {
      out.push_back(naive::max_pool(of(l.input)));
    } else {
      FeatureMap sum = of(l.input);
      for (std::size_t i = 0; i < sum.data.size(); ++i) sum.data[i] += of(l.residual).data[i];
      out.push_back(std::move(sum));
    }
  }
  return out.empty() ? input : out.back();
}

double norm(const std::vector<float>& v) {
  double s = 0.0;
  for (const float x : v) s += static_cast<double>(x) * x;
  return std::sqrt(s);
}

FeatureMap random_input(std::mt19937_64& rng, const NetworkDescription& n) {
  return naive::random_map(rng, n.backbone.input_channels, n.backbone.input_height, n.backbone.input_width);
}

TEST(ReferenceEngineTest, NetVladDescriptorMatchesNaiveComposition) {
  auto rng = retrace::testing::seeded_rng(201);
  const NetworkDescription n = testing::tiny_netvlad(5);
  const Weights w = weights_for(n, 7);
  auto engine = ReferenceEngine::create(n, w);
  ASSERT_TRUE(engine) << engine.message();
  const FeatureMap input = random_input(rng, n);

  Intermediates inter;
  auto got = engine->encode(input, &inter);
  ASSERT_TRUE(got) << got.message();
  ASSERT_EQ(got->size(), 5U);
  EXPECT_NEAR(norm(*got), 1.0, 1e-6);

  const FeatureMap features = naive_backbone(n, w, input);
  const auto vlad = naive::netvlad(features, w.at("netvlad.assign.weight"), w.at("netvlad.assign.bias"),
                                   w.at("netvlad.centroids"), 3, true);
  auto want =
      naive::dense(vlad, w.at("projection.weight"), w.at("projection.bias"), 5, Activation::kNone, 0.0F);
  std::vector<double> want_d(want.begin(), want.end());
  naive::l2(want_d, 0, want_d.size());
  EXPECT_LT(naive::max_relative_error(*got, want_d), 1e-5);

  for (const char* name : {"input", "backbone.conv1_1", "backbone.pool1", "backbone.conv2_2",
                           "netvlad.soft_assign", "netvlad.vlad", "projection", "descriptor"}) {
    EXPECT_EQ(inter.count(name), 1U) << name;
  }
  EXPECT_EQ(inter.count("backbone.pool2"), 0U);  // NetVLAD takes conv5_3 before pool5
  ASSERT_EQ(inter.at("backbone.conv2_2").data.size(), features.data.size());
  EXPECT_LT(naive::max_relative_error(inter.at("backbone.conv2_2").data, features.data), 1e-5);
  // conv5_3 without ReLU (pytorch-NetVlad's features[:-2]) keeps negative values.
  EXPECT_LT(*std::min_element(features.data.begin(), features.data.end()), 0.0F);
}

TEST(ReferenceEngineTest, MobileNetV2NetVladMatchesNaiveComposition) {
  auto rng = retrace::testing::seeded_rng(208);
  const NetworkDescription n = testing::tiny_mobilenet_netvlad();
  const Weights w = weights_for(n, 8);
  auto engine = ReferenceEngine::create(n, w);
  ASSERT_TRUE(engine) << engine.message();
  const FeatureMap input = random_input(rng, n);
  Intermediates inter;
  auto got = engine->encode(input, &inter);
  ASSERT_TRUE(got) << got.message();

  const FeatureMap features = naive_backbone(n, w, input);
  EXPECT_EQ(features.channels, 8);
  EXPECT_EQ(features.height, 5);
  EXPECT_EQ(features.width, 5);
  const auto vlad = naive::netvlad(features, w.at("netvlad.assign.weight"), w.at("netvlad.assign.bias"),
                                   w.at("netvlad.centroids"), 3, true);
  auto want =
      naive::dense(vlad, w.at("projection.weight"), w.at("projection.bias"), 5, Activation::kNone, 0.0F);
  std::vector<double> want_d(want.begin(), want.end());
  naive::l2(want_d, 0, want_d.size());
  EXPECT_LT(naive::max_relative_error(*got, want_d), 1e-5);
  // The shortcut is there, and its operands are the block's input and its project conv.
  const FeatureMap& sum = inter.at("backbone.block_2_add");
  const FeatureMap& project = inter.at("backbone.block_2_project");
  const FeatureMap& shortcut = inter.at("backbone.block_1_project");
  for (std::size_t i = 0; i < sum.data.size(); ++i)
    ASSERT_FLOAT_EQ(sum.data[i], project.data[i] + shortcut.data[i]);
  const FeatureMap& dw = inter.at("backbone.block_1_depthwise");  // ReLU6
  EXPECT_LE(*std::max_element(dw.data.begin(), dw.data.end()), 6.0F);
}

TEST(ReferenceEngineTest, NetVladWithoutProjectionReturnsTheVladVector) {
  auto rng = retrace::testing::seeded_rng(202);
  const NetworkDescription n = testing::tiny_netvlad(0);
  auto engine = ReferenceEngine::create(n, weights_for(n, 8));
  ASSERT_TRUE(engine) << engine.message();
  auto got = engine->encode(random_input(rng, n));
  ASSERT_TRUE(got) << got.message();
  EXPECT_EQ(got->size(), 3U * 6U);
  EXPECT_NEAR(norm(*got), 1.0, 1e-6);
}

TEST(ReferenceEngineTest, FcNormIsFcFollowedByL2) {
  auto rng = retrace::testing::seeded_rng(203);
  const NetworkDescription fc = testing::tiny_fc(false);
  const NetworkDescription fcnorm = testing::tiny_fc(true);
  const Weights w = weights_for(fc, 9);
  auto a = ReferenceEngine::create(fc, w);
  auto b = ReferenceEngine::create(fcnorm, w);
  ASSERT_TRUE(a && b);
  const FeatureMap input = random_input(rng, fc);
  auto da = a->encode(input);
  auto db = b->encode(input);
  ASSERT_TRUE(da && db);
  const double n = norm(*da);
  ASSERT_GT(n, 0.0);
  for (std::size_t i = 0; i < da->size(); ++i) EXPECT_NEAR((*db)[i], (*da)[i] / n, 1e-6);

  // Naive: backbone with pool5, flatten, two FC+ReLU.
  const FeatureMap f = naive_backbone(fc, w, input);
  auto h = naive::dense(f.data, w.at("fc.fc1.weight"), w.at("fc.fc1.bias"), 8, Activation::kRelu, 0.0F);
  h = naive::dense(h, w.at("fc.fc2.weight"), w.at("fc.fc2.bias"), 5, Activation::kRelu, 0.0F);
  EXPECT_LT(naive::max_relative_error(*da, h), 1e-5);
}

TEST(ReferenceEngineTest, PoseRegressorIsSiameseWithSharedBackbone) {
  auto rng = retrace::testing::seeded_rng(204);
  for (const Vectorisation v : {Vectorisation::kFlatten, Vectorisation::kGlobalAverage}) {
    const NetworkDescription n = testing::tiny_pose(v);
    const Weights w = weights_for(n, 10);
    auto engine = ReferenceEngine::create(n, w);
    ASSERT_TRUE(engine) << engine.message();
    const FeatureMap a = random_input(rng, n);
    const FeatureMap b = random_input(rng, n);
    auto ab = engine->regress_images(a, b);
    auto ba = engine->regress_images(b, a);
    ASSERT_TRUE(ab && ba);
    EXPECT_NE(*ab, *ba);  // order matters: [branch(a), branch(b)]

    auto va = engine->branch_vector(a);
    auto vb = engine->branch_vector(b);
    ASSERT_TRUE(va && vb);
    EXPECT_EQ(static_cast<std::int64_t>(va->size()), n.branch_vector_size());
    Intermediates inter;
    auto stepped = engine->regress(*va, *vb, &inter);
    ASSERT_TRUE(stepped);
    EXPECT_EQ(*stepped, *ab);  // the keyframe branch can be cached
    EXPECT_EQ(inter.count("regressor.fc3"), 1U);

    // Naive composition.
    const auto branch = [&](const FeatureMap& img) {
      const FeatureMap f = naive_backbone(n, w, img);
      if (v == Vectorisation::kFlatten) return f.data;
      std::vector<float> out(f.channels);
      for (int c = 0; c < f.channels; ++c) {
        double s = 0.0;
        for (std::size_t i = 0; i < f.plane(); ++i) s += f.data[c * f.plane() + i];
        out[c] = static_cast<float>(s / static_cast<double>(f.plane()));
      }
      return out;
    };
    std::vector<float> x = branch(a);
    const std::vector<float> xb = branch(b);
    x.insert(x.end(), xb.begin(), xb.end());
    x = naive::dense(x, w.at("regressor.fc1.weight"), w.at("regressor.fc1.bias"), 9, Activation::kLeakyRelu,
                     0.1F);
    x = naive::dense(x, w.at("regressor.fc2.weight"), w.at("regressor.fc2.bias"), 6, Activation::kLeakyRelu,
                     0.1F);
    x = naive::dense(x, w.at("regressor.fc3.weight"), w.at("regressor.fc3.bias"), 7, Activation::kNone, 0.0F);
    EXPECT_LT(naive::max_relative_error(*ab, x), 1e-5) << to_string(v);
  }
}

TEST(ReferenceEngineTest, EngineFromModelFileEqualsEngineFromWeights) {
  auto rng = retrace::testing::seeded_rng(205);
  retrace::testing::ScratchDir dir("reference_engine_file");
  const NetworkDescription n = testing::tiny_netvlad(4);
  const Weights w = weights_for(n, 11);
  ASSERT_TRUE(write_model_file(dir.file("m.safetensors"), default_metadata(n), to_tensor_data(n, w)));
  auto model = ModelFile::open(dir.file("m.safetensors"));
  ASSERT_TRUE(model) << model.message();
  auto from_file = ReferenceEngine::create(*model);
  auto from_weights = ReferenceEngine::create(n, w);
  ASSERT_TRUE(from_file && from_weights);
  const FeatureMap input = random_input(rng, n);
  EXPECT_EQ(*from_file->encode(input), *from_weights->encode(input));  // same code, same bits
}

TEST(ReferenceEngineTest, QuarterWidthVgg16RunsEndToEnd) {
  // The CPU-trainable preset at its real size: shapes of every stage and a unit descriptor.
  auto rng = retrace::testing::seeded_rng(206);
  auto n = network_preset("netvlad:vgg16-w1/4");
  ASSERT_TRUE(n) << n.message();
  auto engine = ReferenceEngine::create(*n, weights_for(*n, 13));
  ASSERT_TRUE(engine) << engine.message();
  Intermediates inter;
  auto d = engine->encode(random_input(rng, *n), &inter);
  ASSERT_TRUE(d) << d.message();
  EXPECT_EQ(d->size(), 1024U);
  EXPECT_NEAR(norm(*d), 1.0, 1e-5);
  const FeatureMap& conv5_3 = inter.at("backbone.conv5_3");
  EXPECT_EQ(conv5_3.channels, 128);
  EXPECT_EQ(conv5_3.height, 7);
  EXPECT_EQ(inter.at("backbone.pool4").width, 7);
  EXPECT_EQ(inter.at("netvlad.soft_assign").channels, 64);
  EXPECT_EQ(inter.at("netvlad.vlad").size(), 64U * 128U);
}

TEST(ReferenceEngineTest, ErrorsNameTheProblem) {
  const NetworkDescription n = testing::tiny_netvlad();
  Weights w = weights_for(n, 12);
  auto engine = ReferenceEngine::create(n, w);
  ASSERT_TRUE(engine);
  auto wrong = engine->encode(FeatureMap(3, 10, 12));
  ASSERT_FALSE(wrong);
  EXPECT_THAT(wrong.message(), ::testing::HasSubstr("input is 3x10x12"));
  EXPECT_FALSE(engine->branch_vector(FeatureMap(3, 12, 10)));

  w["netvlad.centroids"].pop_back();
  auto bad = ReferenceEngine::create(n, w);
  ASSERT_FALSE(bad);
  EXPECT_THAT(bad.message(), ::testing::HasSubstr("\"netvlad.centroids\": expected 18 values, found 17"));
}

TEST(ReferenceEngineTest, PreprocessConvertsOrderScalesAndNormalises) {
  Preprocessing p;
  p.input_width = 4;
  p.input_height = 2;
  cv::Mat bgr(6, 8, CV_8UC3, cv::Scalar(10, 20, 30));  // B, G, R
  auto rgb = preprocess(bgr, p);
  ASSERT_TRUE(rgb) << rgb.message();
  EXPECT_EQ(rgb->channels, 3);
  EXPECT_EQ(rgb->height, 2);
  EXPECT_EQ(rgb->width, 4);
  EXPECT_NEAR(rgb->at(0, 1, 3), (30.0F / 255.0F - 0.485F) / 0.229F, 1e-6);  // R first
  EXPECT_NEAR(rgb->at(2, 0, 0), (10.0F / 255.0F - 0.406F) / 0.225F, 1e-6);

  p.colour_order = ColourOrder::kBgr;
  auto b = preprocess(bgr, p);
  ASSERT_TRUE(b);
  EXPECT_NEAR(b->at(0, 0, 0), (10.0F / 255.0F - 0.485F) / 0.229F, 1e-6);

  cv::Mat gray(2, 4, CV_8UC1, cv::Scalar(255));
  p.colour_order = ColourOrder::kGray;
  p.mean = {0.5F};
  p.std = {0.5F};
  auto g = preprocess(gray, p);
  ASSERT_TRUE(g);
  EXPECT_EQ(g->channels, 1);
  EXPECT_NEAR(g->at(0, 1, 1), 1.0F, 1e-6);

  EXPECT_FALSE(preprocess(cv::Mat(2, 2, CV_32FC1), p));
}

}  // namespace
}  // namespace retrace::models::reference
