#include "models/network.h"

#include <algorithm>

#include <gtest/gtest.h>

namespace retrace::models {
namespace {

const TensorSpec* find(const std::vector<TensorSpec>& tensors, const std::string& name) {
  const auto it =
      std::find_if(tensors.begin(), tensors.end(), [&](const TensorSpec& t) { return t.name == name; });
  return it == tensors.end() ? nullptr : &*it;
}

std::vector<std::int64_t> shape_of(const std::vector<TensorSpec>& tensors, const std::string& name) {
  const TensorSpec* t = find(tensors, name);
  return t != nullptr ? t->shape : std::vector<std::int64_t>{-1};
}

using Shape = std::vector<std::int64_t>;

TEST(NetworkTest, Vgg16NetVladShapesFollowThePaper) {
  auto n = network_preset("netvlad:vgg16");
  ASSERT_TRUE(n) << n.message();
  EXPECT_EQ(n->backbone.output_channels(), 512);
  // NetVLAD sees conv5_3 before pool5: 224 / 2^4 = 14.
  EXPECT_EQ(n->backbone.output_height(), 14);
  EXPECT_FALSE(n->backbone.relu_after_last_conv);
  EXPECT_EQ(n->output_size(), 4096);
  const auto t = expected_tensors(*n);
  EXPECT_EQ(t.size(), 13U * 2 + 5);
  EXPECT_EQ(shape_of(t, "backbone.conv1_1.weight"), (Shape{64, 3, 3, 3}));
  EXPECT_EQ(shape_of(t, "backbone.conv1_2.weight"), (Shape{64, 64, 3, 3}));
  EXPECT_EQ(shape_of(t, "backbone.conv3_3.bias"), (Shape{256}));
  EXPECT_EQ(shape_of(t, "backbone.conv5_3.weight"), (Shape{512, 512, 3, 3}));
  EXPECT_EQ(shape_of(t, "netvlad.centroids"), (Shape{64, 512}));
  EXPECT_EQ(shape_of(t, "netvlad.assign.weight"), (Shape{64, 512}));
  EXPECT_EQ(shape_of(t, "netvlad.assign.bias"), (Shape{64}));
  EXPECT_EQ(shape_of(t, "projection.weight"), (Shape{4096, 64 * 512}));
  EXPECT_EQ(shape_of(t, "projection.bias"), (Shape{4096}));
  EXPECT_EQ(find(t, "backbone.conv5_4.weight"), nullptr);
}

TEST(NetworkTest, NarrowVariantDividesChannelsAndHalvesInput) {
  auto n = network_preset("netvlad:vgg16-w1/4");
  ASSERT_TRUE(n) << n.message();
  std::vector<int> channels;
  for (const VggBlock& b : n->backbone.blocks) channels.push_back(b.channels);
  EXPECT_EQ(channels, (std::vector<int>{16, 32, 64, 128, 128}));
  EXPECT_EQ(n->backbone.input_width, 112);
  EXPECT_EQ(n->backbone.output_width(), 7);
  const auto t = expected_tensors(*n);
  EXPECT_EQ(shape_of(t, "netvlad.centroids"), (Shape{64, 128}));
  EXPECT_EQ(shape_of(t, "projection.weight"), (Shape{1024, 64 * 128}));

  auto sized = backbone_preset("vgg16-w1/8@96");
  ASSERT_TRUE(sized) << sized.message();
  EXPECT_EQ(sized->input_height, 96);
  EXPECT_EQ(sized->blocks[0].channels, 8);
}

TEST(NetworkTest, FcBaselinesUsePool5AndTwoLayers) {
  for (const char* spec : {"fc:vgg16", "fcnorm:vgg16"}) {
    auto n = network_preset(spec);
    ASSERT_TRUE(n) << n.message();
    EXPECT_TRUE(n->backbone.pool_after_last_block);
    const auto t = expected_tensors(*n);
    EXPECT_EQ(shape_of(t, "fc.fc1.weight"), (Shape{4096, 512 * 7 * 7})) << spec;
    EXPECT_EQ(shape_of(t, "fc.fc2.weight"), (Shape{4096, 4096})) << spec;
    EXPECT_EQ(shape_of(t, "fc.fc2.bias"), (Shape{4096})) << spec;
    EXPECT_EQ(find(t, "fc.fc3.weight"), nullptr);
  }
  EXPECT_EQ(network_preset("fcnorm:vgg16")->head_kind, HeadKind::kFcnorm);
}

TEST(NetworkTest, PoseRegressorConcatenatesTwoBranches) {
  auto n = network_preset("pose_regressor:vgg16-w1/4");
  ASSERT_TRUE(n) << n.message();
  // 112 -> conv5 7x7 -> pool5 3x3 (floor), 128 channels, flattened per branch.
  EXPECT_EQ(n->branch_vector_size(), 128 * 3 * 3);
  const auto t = expected_tensors(*n);
  EXPECT_EQ(shape_of(t, "regressor.fc1.weight"), (Shape{256, 2 * 128 * 3 * 3}));
  EXPECT_EQ(shape_of(t, "regressor.fc2.weight"), (Shape{64, 256}));
  EXPECT_EQ(shape_of(t, "regressor.fc3.weight"), (Shape{7, 64}));
  EXPECT_EQ(n->output_size(), 7);

  NetworkDescription gap = *n;
  std::get<PoseRegressorHead>(gap.head).vectorisation = Vectorisation::kGlobalAverage;
  EXPECT_EQ(gap.branch_vector_size(), 128);
  EXPECT_EQ(shape_of(expected_tensors(gap), "regressor.fc1.weight"), (Shape{256, 256}));
}

TEST(NetworkTest, JsonRoundTripOfEveryPreset) {
  for (const char* spec : {"netvlad:vgg16", "fc:vgg16", "fcnorm:vgg16-w1/4", "pose_regressor:vgg16-w1/4@128",
                           "netvlad:vgg16-w1/8@64"}) {
    auto n = network_preset(spec);
    ASSERT_TRUE(n) << spec << ": " << n.message();
    const std::string json = to_json(*n);
    auto back = network_from_json(json);
    ASSERT_TRUE(back) << spec << ": " << back.message();
    EXPECT_EQ(to_json(*back), json);
    EXPECT_EQ(back->head_kind, n->head_kind);
    EXPECT_EQ(back->output_size(), n->output_size());
  }
}

TEST(NetworkTest, NetVladProjectionSizeFromThePresetAndNoneAtZero) {
  auto raw = network_preset("netvlad-p0:mobilenetv2");
  ASSERT_TRUE(raw) << raw.message();
  const auto& h = std::get<NetVladHead>(raw->head);
  EXPECT_EQ(h.output_dim, 0);
  EXPECT_EQ(raw->output_size(), std::int64_t{h.clusters} * h.dim);  // the K*D vector
  for (const auto& t : expected_tensors(*raw))
    EXPECT_EQ(t.name.find("projection"), std::string::npos) << t.name;
  auto small = network_preset("netvlad-p256:vgg16-w1/8");
  ASSERT_TRUE(small) << small.message();
  EXPECT_EQ(small->output_size(), 256);
  auto bad = network_preset("netvlad-px:mobilenetv2");
  ASSERT_FALSE(bad);
  EXPECT_NE(bad.message().find("netvlad-p"), std::string::npos) << bad.message();
}

TEST(NetworkTest, JsonErrorsNameTheField) {
  const std::string good = to_json(*network_preset("netvlad:vgg16-w1/4"));
  const auto error_of = [](const std::string& json) {
    auto r = network_from_json(json);
    return r ? std::string("(accepted)") : r.message();
  };
  auto replace = [&](const std::string& from, const std::string& to) {
    std::string s = good;
    const auto at = s.find(from);
    EXPECT_NE(at, std::string::npos) << from;
    return at == std::string::npos ? s : s.replace(at, from.size(), to);
  };
  EXPECT_NE(error_of(replace("\"dim\":128", "\"dim\":64")).find("network.netvlad.dim"), std::string::npos);
  EXPECT_NE(
      error_of(replace("\"clusters\":64", "\"clusterz\":64")).find("network.netvlad.clusterz: unknown field"),
      std::string::npos);
  EXPECT_NE(
      error_of(replace("\"channels\":32", "\"channels\":\"32\"")).find("network.backbone.blocks[1].channels"),
      std::string::npos);
  EXPECT_NE(error_of(replace("\"head\":\"netvlad\"", "\"head\":\"vlad\"")).find("network.head"),
            std::string::npos);
  EXPECT_NE(error_of(replace("\"convs\":3", "\"convs\":3.0")).find("expected an integer"), std::string::npos);
  EXPECT_NE(error_of("{\"head\": ").find("invalid JSON"), std::string::npos);
  EXPECT_NE(error_of("[[[[[[[[[[[[1]]]]]]]]]]]]").find("nested"), std::string::npos);
}

TEST(NetworkTest, MobileNetV2DescriptionsRoundTripAndRefuseBadFields) {
  for (const char* spec : {"netvlad:mobilenetv2", "pose_regressor:mobilenetv2-w0.5-b14@160", "fcnorm:mobilenetv2-b17"}) {
    auto n = network_preset(spec);
    ASSERT_TRUE(n) << spec << ": " << n.message();
    auto back = network_from_json(to_json(*n));
    ASSERT_TRUE(back) << spec << ": " << back.message();
    EXPECT_EQ(to_json(*back), to_json(*n));
    EXPECT_EQ(back->backbone.width_multiplier, n->backbone.width_multiplier);
    EXPECT_EQ(back->backbone.depth, n->backbone.depth);
  }
  auto n = network_preset("netvlad:mobilenetv2");
  ASSERT_TRUE(n);
  EXPECT_EQ(n->backbone.output_channels(), 96);
  EXPECT_EQ(n->netvlad()->output_dim, 4096);
  const std::string good = to_json(*n);
  const auto error_of = [&](const std::string& from, const std::string& to) {
    std::string s = good;
    const auto at = s.find(from);
    EXPECT_NE(at, std::string::npos) << from;
    if (at != std::string::npos) s.replace(at, from.size(), to);
    auto r = network_from_json(s);
    return r ? std::string("(accepted)") : r.message();
  };
  EXPECT_NE(error_of("\"depth\":11", "\"depth\":0").find("network.backbone.depth"), std::string::npos);
  EXPECT_NE(error_of("\"final_conv\":false", "\"final_conv\":true").find("network.backbone.final_conv"),
            std::string::npos);
  EXPECT_NE(error_of("\"padding\":\"tf_same\"", "\"padding\":\"same\"").find("network.backbone.padding"),
            std::string::npos);
  EXPECT_NE(error_of("\"width_multiplier\":1.0", "\"width_multiplier\":9.0").find("width_multiplier"),
            std::string::npos);
  EXPECT_NE(error_of("\"depth\":11", "\"depth\":11,\"blocks\":[]").find("unknown field"), std::string::npos);
  EXPECT_NE(error_of("\"family\":\"mobilenetv2\"", "\"family\":\"resnet\"").find("network.backbone.family"),
            std::string::npos);
}

TEST(NetworkTest, ValidationRefusesInconsistentDescriptions) {
  NetworkDescription n = *network_preset("pose_regressor:vgg16-w1/4");
  std::get<PoseRegressorHead>(n.head).layers.back().out_features = 6;
  auto s = validate(n);
  ASSERT_FALSE(s);
  EXPECT_NE(s.message().find("network.pose_regressor.layers[2].out_features"), std::string::npos)
      << s.message();

  NetworkDescription small = *network_preset("fc:vgg16");
  small.backbone.input_height = 16;  // five pools of a 16-pixel input leave nothing
  EXPECT_FALSE(validate(small));

  NetworkDescription mismatch = *network_preset("fc:vgg16");
  mismatch.head_kind = HeadKind::kNetvlad;
  EXPECT_FALSE(validate(mismatch));

  EXPECT_FALSE(network_preset("netvlad:resnet50"));
  EXPECT_FALSE(network_preset("vlad:vgg16"));
  EXPECT_FALSE(network_preset("netvlad:vgg16-w1/3"));
  EXPECT_FALSE(network_preset("netvlad"));
}

TEST(NetworkTest, TorchNamesMatchTorchvisionAndPytorchNetVlad) {
  const NetworkDescription n = *network_preset("netvlad:vgg16");
  const auto tv = torch_names(n, TorchLayout::kTorchvision);
  const auto nv = torch_names(n, TorchLayout::kPytorchNetvlad);
  ASSERT_EQ(tv.size(), expected_tensors(n).size());
  const auto lookup = [](const std::vector<TorchName>& names, const std::string& ours) {
    for (const TorchName& t : names) {
      if (t.retrace_name == ours) return t;
    }
    return TorchName{};
  };
  // torchvision vgg16().features: convs at 0 2 | 5 7 | 10 12 14 | 17 19 21 | 24 26 28.
  EXPECT_EQ(lookup(tv, "backbone.conv1_1.weight").torch_name, "features.0.weight");
  EXPECT_EQ(lookup(tv, "backbone.conv2_1.bias").torch_name, "features.5.bias");
  EXPECT_EQ(lookup(tv, "backbone.conv3_3.weight").torch_name, "features.14.weight");
  EXPECT_EQ(lookup(tv, "backbone.conv5_3.weight").torch_name, "features.28.weight");
  EXPECT_EQ(lookup(nv, "backbone.conv5_3.weight").torch_name, "encoder.28.weight");
  EXPECT_EQ(lookup(nv, "netvlad.assign.weight").torch_name, "pool.conv.weight");
  EXPECT_EQ(lookup(nv, "netvlad.assign.weight").torch_shape, (Shape{64, 512, 1, 1}));
  EXPECT_EQ(lookup(nv, "netvlad.centroids").torch_name, "pool.centroids");
  EXPECT_EQ(lookup(nv, "projection.weight").torch_name, "WPCA.0.weight");
  EXPECT_EQ(lookup(nv, "projection.weight").torch_shape, (Shape{4096, 32768, 1, 1}));

  const auto fc = torch_names(*network_preset("fc:vgg16"), TorchLayout::kTorchvision);
  EXPECT_EQ(lookup(fc, "fc.fc1.weight").torch_name, "classifier.0.weight");
  EXPECT_EQ(lookup(fc, "fc.fc2.bias").torch_name, "classifier.3.bias");
}

}  // namespace
}  // namespace retrace::models
