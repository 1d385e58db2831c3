// lower(): the graphs of VGG and MobileNetV2 backbones, shapes and names as the models they follow.
#include "models/backbone_graph.h"

#include <algorithm>

#include <gtest/gtest.h>

namespace retrace::models {
namespace {

BackboneGraph graph_of(std::string_view preset) {
  auto spec = backbone_preset(preset);
  EXPECT_TRUE(spec) << spec.message();
  return spec ? lower(*spec) : BackboneGraph{};
}

const BackboneLayer* find(const BackboneGraph& g, std::string_view name) {
  const auto it =
      std::find_if(g.layers.begin(), g.layers.end(), [&](const BackboneLayer& l) { return l.name == name; });
  return it == g.layers.end() ? nullptr : &*it;
}

TEST(BackboneGraph, Vgg16IsThirteenConvsAndFivePools) {
  const BackboneGraph g = graph_of("vgg16");
  ASSERT_EQ(g.layers.size(), 18U);
  EXPECT_EQ(g.layers[0].name, "backbone.conv1_1");
  EXPECT_EQ(g.layers[2].name, "backbone.pool1");
  EXPECT_EQ(g.layers[2].op, LayerOp::kMaxPool);
  EXPECT_EQ(g.output(), (TensorShape{512, 7, 7}));
  for (const BackboneLayer& l : g.layers) {
    EXPECT_EQ(l.input + 1, &l - g.layers.data()) << l.name;  // a chain
    if (l.op == LayerOp::kConv) {
      EXPECT_EQ(l.kernel, 3);
      EXPECT_EQ(l.pad, (Padding{1, 1, 1, 1}));
      EXPECT_EQ(l.activation, Activation::kRelu);
    }
  }
}

TEST(BackboneGraph, NetVladCutsVggBeforeTheLastReluAndPool) {
  auto n = network_preset("netvlad:vgg16-w1/4");
  ASSERT_TRUE(n) << n.message();
  const BackboneGraph g = lower(n->backbone);
  EXPECT_EQ(g.layers.back().name, "backbone.conv5_3");
  EXPECT_EQ(g.layers.back().activation, Activation::kNone);
  EXPECT_EQ(g.output(), (TensorShape{128, 7, 7}));
}

TEST(BackboneGraph, MobileNetV2FollowsKeras) {
  auto spec = backbone_preset("mobilenetv2-b17");
  ASSERT_TRUE(spec) << spec.message();
  spec->final_conv = true;
  const BackboneGraph g = lower(*spec);
  const BackboneLayer* stem = find(g, "backbone.conv1");
  ASSERT_NE(stem, nullptr);
  EXPECT_EQ(stem->out, (TensorShape{32, 112, 112}));
  EXPECT_EQ(stem->pad, (Padding{0, 0, 1, 1}));  // TF "same" on an even size: bottom/right only
  EXPECT_EQ(stem->activation, Activation::kRelu6);
  EXPECT_EQ(find(g, "backbone.block_0_expand"), nullptr);  // Keras' expanded_conv has none
  const BackboneLayer* dw = find(g, "backbone.block_1_depthwise");
  ASSERT_NE(dw, nullptr);
  EXPECT_TRUE(dw->depthwise());
  EXPECT_EQ(dw->in, (TensorShape{96, 112, 112}));
  EXPECT_EQ(dw->out, (TensorShape{96, 56, 56}));
  EXPECT_EQ(find(g, "backbone.block_10_project")->out, (TensorShape{96, 14, 14}));
  EXPECT_EQ(find(g, "backbone.block_16_project")->out, (TensorShape{320, 7, 7}));
  EXPECT_EQ(g.output(), (TensorShape{1280, 7, 7}));
  // Shortcuts where the stride is 1 and the channels stay: blocks 2 4 5 7 8 9 11 12 14 15.
  std::vector<std::string> adds;
  for (const BackboneLayer& l : g.layers) {
    if (l.op != LayerOp::kAdd) continue;
    adds.push_back(l.name);
    EXPECT_EQ(g.shape_of(l.residual), l.out) << l.name;
    EXPECT_EQ(g.layers[l.residual].name.find("_project") != std::string::npos ||
                  g.layers[l.residual].name.find("_add") != std::string::npos,
              true)
        << l.name << " reads " << g.layers[l.residual].name;
  }
  EXPECT_EQ(adds.size(), 10U);
  EXPECT_EQ(adds.front(), "backbone.block_2_add");
  // Keras' MobileNetV2(alpha=1.0, include_top=False): 2,257,984 parameters, of which 4 per batch
  // norm channel (17,056 channels) are batch norm: 2,189,760 conv weights.
  long long weights = 0;
  for (const BackboneLayer& l : g.layers)
    if (l.op == LayerOp::kConv) weights += static_cast<long long>(l.out.channels) * l.patch();
  EXPECT_EQ(weights, 2189760);
}

TEST(BackboneGraph, LastReadersKeepTheShortcutSourceAlive) {
  const BackboneGraph g = graph_of("mobilenetv2");
  const std::vector<int> last = g.last_readers();
  const BackboneLayer* add = find(g, "backbone.block_2_add");
  ASSERT_NE(add, nullptr);
  const int index = static_cast<int>(add - g.layers.data());
  EXPECT_EQ(last[add->residual], index);  // block_1_project lives until block_2_add
  EXPECT_EQ(last.back(), -1);
  EXPECT_EQ(g.output(), (TensorShape{96, 14, 14}));  // the default: blocks 0-10
}

TEST(BackboneGraph, WidthAndSymmetricPaddingAndPoolSources) {
  auto spec = backbone_preset("mobilenetv2-w0.5@160");
  ASSERT_TRUE(spec) << spec.message();
  spec->padding = StridedPadding::kSymmetric;
  const BackboneGraph g = lower(*spec);
  EXPECT_EQ(g.layers[0].out, (TensorShape{16, 80, 80}));
  EXPECT_EQ(g.layers[0].pad, (Padding{1, 1, 1, 1}));
  EXPECT_EQ(g.output(), (TensorShape{48, 10, 10}));
  const BackboneGraph vgg = graph_of("vgg16-w1/4");
  EXPECT_EQ(vgg.quantized_source(2), "backbone.conv1_2");  // pool1 keeps conv1_2's scale
  EXPECT_EQ(vgg.quantized_source(-1), "input");
}

TEST(BackboneGraph, BadPresetsNameWhatIsExpected) {
  for (const char* bad :
       {"mobilenetv2-w9", "mobilenetv2-b0", "mobilenetv2-b18", "mobilenetv2-x1", "mobilenetv2-"}) {
    auto spec = backbone_preset(bad);
    ASSERT_FALSE(spec) << bad;
    EXPECT_NE(spec.message().find("-w<width multiplier>"), std::string::npos) << spec.message();
  }
}

}  // namespace
}  // namespace retrace::models
