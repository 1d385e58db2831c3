// The backbone as a small typed graph: the one form of a backbone that every consumer walks (the
// fp32 and int8 reference engines, the oneDNN engines, the quantizer, ONNX export and import, the
// libtorch network, the benchmarks). A BackboneSpec (network.h) is the compact description stored
// in a model file; lower() turns it into layers with every shape resolved, so no consumer knows
// which family a backbone belongs to. docs/model-format.md lists the families and their names.
//
// Layers are in execution order. Each reads the output of `input` (an earlier layer, or the
// network input for -1); an add also reads `residual`. Conv weights are `<name>.weight`
// [out, in / groups, kernel, kernel] and `<name>.bias` [out], PyTorch's layout.
#pragma once

#include <string>
#include <vector>

#include "models/network.h"

namespace retrace::models {

struct TensorShape {
  int channels = 0;
  int height = 0;
  int width = 0;
  long long elements() const { return static_cast<long long>(channels) * height * width; }
  bool operator==(const TensorShape&) const = default;
};

// Zero padding per side; asymmetric for TensorFlow's "same" on stride 2 (bottom/right only on
// even sizes), which Keras models need to reproduce their outputs.
struct Padding {
  int top = 0;
  int left = 0;
  int bottom = 0;
  int right = 0;
  bool operator==(const Padding&) const = default;
};

enum class LayerOp {
  kConv,     // kernel x kernel convolution, any stride, padding and groups, bias, activation fused
  kMaxPool,  // kernel x kernel max-pool with stride, no padding (floor): VGG's 2x2 / 2
  kAdd,      // elementwise sum of `input` and `residual`, same shape (MobileNetV2's shortcut)
};

struct BackboneLayer {
  LayerOp op = LayerOp::kConv;
  std::string name;   // "backbone.conv1_1", "backbone.pool1", "backbone.block_2_add", ...
  int input = -1;     // index of the layer whose output this reads; -1 is the network input
  int residual = -1;  // add only: the other operand
  TensorShape in;
  TensorShape out;
  int kernel = 3;
  int stride = 1;
  Padding pad;
  int groups = 1;  // conv only; groups == in.channels == out.channels is a depthwise conv
  Activation activation = Activation::kNone;  // conv: none, relu or relu6

  bool depthwise() const { return op == LayerOp::kConv && groups > 1 && groups == in.channels; }
  // Inputs per output value: in.channels / groups * kernel * kernel (conv only).
  int patch() const { return in.channels / groups * kernel * kernel; }
};

struct BackboneGraph {
  TensorShape input;
  std::vector<BackboneLayer> layers;

  const TensorShape& output() const { return layers.empty() ? input : layers.back().out; }
  // Shape of what layer `index` reads (-1: the network input).
  const TensorShape& shape_of(int index) const { return index < 0 ? input : layers[index].out; }
  // For each layer, the index of the last layer that reads its output (as input or residual);
  // -1 for the output layer and for outputs nobody reads. Engines free or reuse buffers after it.
  std::vector<int> last_readers() const;
  // The name of the tensor whose quantization parameters layer `index`'s output carries: a
  // max-pool keeps its input's scale, so it names the conv or add that produced the values
  // ("input" for the network input).
  std::string quantized_source(int index) const;
};

// The graph of a backbone. `spec` must be valid (validate() in network.h); the result is empty
// otherwise. Cheap: a few dozen small structs.
BackboneGraph lower(const BackboneSpec& spec);

std::string_view to_string(LayerOp op);

}  // namespace retrace::models
