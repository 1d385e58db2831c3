#include "models/backbone_graph.h"

#include <fmt/format.h>

namespace retrace::models {

namespace {

// Appends layers, each reading the previous one unless told otherwise, with shapes resolved.
class GraphBuilder {
 public:
  explicit GraphBuilder(TensorShape input) { graph_.input = input; }

  int last() const { return static_cast<int>(graph_.layers.size()) - 1; }
  const TensorShape& current() const { return graph_.shape_of(last()); }

  int conv(std::string name, int out_channels, int kernel, int stride, Padding pad, int groups,
           Activation activation) {
    BackboneLayer l;
    l.op = LayerOp::kConv;
    l.name = std::move(name);
    l.input = last();
    l.in = current();
    l.kernel = kernel;
    l.stride = stride;
    l.pad = pad;
    l.groups = groups;
    l.activation = activation;
    l.out = {out_channels, (l.in.height + pad.top + pad.bottom - kernel) / stride + 1,
             (l.in.width + pad.left + pad.right - kernel) / stride + 1};
    return push(std::move(l));
  }

  int max_pool(std::string name) {
    BackboneLayer l;
    l.op = LayerOp::kMaxPool;
    l.name = std::move(name);
    l.input = last();
    l.in = current();
    l.kernel = 2;
    l.stride = 2;
    l.out = {l.in.channels, l.in.height / 2, l.in.width / 2};
    return push(std::move(l));
  }

  int add(std::string name, int residual) {
    BackboneLayer l;
    l.op = LayerOp::kAdd;
    l.name = std::move(name);
    l.input = last();
    l.residual = residual;
    l.in = current();
    l.out = current();
    l.kernel = 1;
    return push(std::move(l));
  }

  BackboneGraph take() { return std::move(graph_); }

 private:
  int push(BackboneLayer l) {
    graph_.layers.push_back(std::move(l));
    return last();
  }
  BackboneGraph graph_;
};

constexpr Padding kSame3x3{1, 1, 1, 1};

BackboneGraph lower_vgg(const BackboneSpec& bb) {
  GraphBuilder g({bb.input_channels, bb.input_height, bb.input_width});
  for (std::size_t b = 0; b < bb.blocks.size(); ++b) {
    const bool last_block = b + 1 == bb.blocks.size();
    for (int i = 0; i < bb.blocks[b].convs; ++i) {
      const bool last_conv = last_block && i + 1 == bb.blocks[b].convs;
      const Activation act = !last_conv || bb.relu_after_last_conv ? Activation::kRelu : Activation::kNone;
      g.conv(fmt::format("backbone.conv{}_{}", b + 1, i + 1), bb.blocks[b].channels, 3, 1, kSame3x3, 1, act);
    }
    if (!last_block || bb.pool_after_last_block) g.max_pool(fmt::format("backbone.pool{}", b + 1));
  }
  return g.take();
}

// Keras' _make_divisible: round to the nearest multiple of 8, never more than 10 % down.
int make_divisible(double v) {
  int rounded = std::max(8, static_cast<int>(v + 4.0) / 8 * 8);
  if (rounded < 0.9 * v) rounded += 8;
  return rounded;
}

// Keras MobileNetV2's (expansion, channels, stride) of block_0 .. block_16.
struct InvertedResidual {
  int expansion;
  int channels;
  int stride;
};
constexpr InvertedResidual kMobileNetV2[kMobileNetV2Blocks] = {
    {1, 16, 1}, {6, 24, 2},  {6, 24, 1},  {6, 32, 2},  {6, 32, 1}, {6, 32, 1},
    {6, 64, 2}, {6, 64, 1},  {6, 64, 1},  {6, 64, 1},  {6, 96, 1}, {6, 96, 1},
    {6, 96, 1}, {6, 160, 2}, {6, 160, 1}, {6, 160, 1}, {6, 320, 1}};

// A 3x3 stride-2 conv's padding for an input of `height` x `width`.
Padding strided_padding(const BackboneSpec& bb, int height, int width) {
  if (bb.padding == StridedPadding::kSymmetric) return kSame3x3;
  // TensorFlow "same": total padding 1 on an even size, 2 on an odd one; the extra goes last.
  const int top = height % 2 == 0 ? 0 : 1;
  const int left = width % 2 == 0 ? 0 : 1;
  return {top, left, 1, 1};
}

BackboneGraph lower_mobilenetv2(const BackboneSpec& bb) {
  GraphBuilder g({bb.input_channels, bb.input_height, bb.input_width});
  const double alpha = bb.width_multiplier;
  g.conv("backbone.conv1", make_divisible(32 * alpha), 3, 2,
         strided_padding(bb, bb.input_height, bb.input_width), 1, Activation::kRelu6);
  for (int b = 0; b < bb.depth; ++b) {
    const InvertedResidual& s = kMobileNetV2[b];
    const int block_input = g.last();
    const int in = g.current().channels;
    // Keras truncates c * alpha to an integer before rounding.
    const int out = make_divisible(static_cast<int>(s.channels * alpha));
    const std::string prefix = fmt::format("backbone.block_{}_", b);
    if (s.expansion != 1) g.conv(prefix + "expand", in * s.expansion, 1, 1, {}, 1, Activation::kRelu6);
    const TensorShape& x = g.current();
    const Padding pad = s.stride == 1 ? kSame3x3 : strided_padding(bb, x.height, x.width);
    g.conv(prefix + "depthwise", x.channels, 3, s.stride, pad, x.channels, Activation::kRelu6);
    g.conv(prefix + "project", out, 1, 1, {}, 1, Activation::kNone);
    if (s.stride == 1 && in == out) g.add(prefix + "add", block_input);
  }
  if (bb.final_conv) {
    const int channels = alpha > 1.0 ? make_divisible(1280 * alpha) : 1280;
    g.conv("backbone.conv_1", channels, 1, 1, {}, 1, Activation::kRelu6);
  }
  return g.take();
}

}  // namespace

std::vector<int> BackboneGraph::last_readers() const {
  std::vector<int> last(layers.size(), -1);
  for (std::size_t i = 0; i < layers.size(); ++i) {
    for (const int source : {layers[i].input, layers[i].residual}) {
      if (source >= 0) last[static_cast<std::size_t>(source)] = static_cast<int>(i);
    }
  }
  return last;
}

std::string BackboneGraph::quantized_source(int index) const {
  while (index >= 0 && layers[static_cast<std::size_t>(index)].op == LayerOp::kMaxPool)
    index = layers[static_cast<std::size_t>(index)].input;
  return index < 0 ? "input" : layers[static_cast<std::size_t>(index)].name;
}

BackboneGraph lower(const BackboneSpec& spec) {
  if (spec.is_vgg()) return lower_vgg(spec);
  if (spec.is_mobilenetv2() && spec.depth >= 1 && spec.depth <= kMobileNetV2Blocks &&
      spec.width_multiplier > 0.0)
    return lower_mobilenetv2(spec);
  BackboneGraph empty;
  empty.input = {spec.input_channels, spec.input_height, spec.input_width};
  return empty;
}

std::string_view to_string(LayerOp op) {
  switch (op) {
    case LayerOp::kConv:
      return "conv";
    case LayerOp::kMaxPool:
      return "max_pool";
    case LayerOp::kAdd:
      return "add";
  }
  return "?";
}

}  // namespace retrace::models
