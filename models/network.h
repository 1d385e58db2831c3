// Network descriptions: the small data structure that says which network a model file holds (a
// backbone and one head), from which the names and shapes of every weight tensor follow. Engines
// do not walk the backbone description itself: lower() (models/backbone_graph.h) turns it into
// the typed graph they all consume.
// It is stored as JSON in the model file's metadata, so the same description drives training
// (tools/train), the reference and int8 engines, and the loader's shape checks.
//
// Backbone families: "vgg" (blocks of 3x3 convs and 2x2 max-pools, the paper's VGG16) and
// "mobilenetv2" (Keras' MobileNetV2: inverted residual blocks of 1x1 expand, 3x3 depthwise and
// 1x1 linear project convs with ReLU6 and shortcut adds, batch norm folded into the convs).
//
// Head families (paper sec. III-A / III-B):
//   netvlad        backbone -> NetVLAD(K, D) -> projection to D_out -> L2     (the proposed encoder)
//   fc             backbone -> pool5 -> vectorise -> FC+ReLU+dropout x2       (VGG-FC baseline)
//   fcnorm         same as fc, then L2                                        (VGG-FCnorm baseline)
//   pose_regressor siamese: shared backbone per image, vectorise each, concat,
//                  FC-LeakyReLU-dropout x2, FC to 7 = t(3) + q(4), min-max scaled outputs
//
// Tensor layouts follow PyTorch so weights import without transposes: conv weights OIHW, linear
// weights [out, in] (y = W x + b). docs/model-format.md lists every name and its torchvision /
// pytorch-NetVlad counterpart.
#pragma once

#include <cstdint>
#include <string>
#include <string_view>
#include <variant>
#include <vector>

#include "platform/result.h"

namespace retrace::models {

// One block of the VGG layout: `convs` 3x3 convolutions (stride 1, pad 1) each followed by ReLU,
// all with `channels` output channels, then a 2x2 max-pool (stride 2, floor) except after the last
// block when BackboneSpec::pool_after_last_block is false.
struct VggBlock {
  int convs = 0;
  int channels = 0;
};

// How a stride-2 convolution pads: TensorFlow's "same" (Keras; on an even size one row and column
// at the bottom and right only) or symmetric (torchvision; one on every side).
enum class StridedPadding { kTfSame, kSymmetric };

// Keras' MobileNetV2 has 17 inverted residual blocks (block_0, its "expanded_conv", to block_16).
inline constexpr int kMobileNetV2Blocks = 17;

struct BackboneSpec {
  std::string family = "vgg";  // "vgg" or "mobilenetv2"
  int input_channels = 3;
  int input_height = 224;
  int input_width = 224;

  // vgg only.
  std::vector<VggBlock> blocks;  // VGG16: {2,64} {2,128} {3,256} {3,512} {3,512}
  // pytorch-NetVlad cuts torchvision's features[:-2], i.e. NetVLAD sees conv5_3 *before* its ReLU
  // and before pool5; the FC baselines and the regressor use the full features (ReLU + pool5).
  bool relu_after_last_conv = true;
  bool pool_after_last_block = true;

  // mobilenetv2 only. Channels follow Keras (_make_divisible(c * width, 8)).
  double width_multiplier = 1.0;
  int depth = 11;           // blocks kept: block_0 .. block_{depth-1}, 1..17 (11: 96 channels, stride 16)
  bool final_conv = false;  // Keras' Conv_1 (1x1 to 1280, ReLU6) after block_16; needs depth 17
  StridedPadding padding = StridedPadding::kTfSame;

  bool is_vgg() const { return family == "vgg"; }
  bool is_mobilenetv2() const { return family == "mobilenetv2"; }

  // Shape of the feature map the backbone produces (from its graph, models/backbone_graph.h:
  // each call lowers the spec once, so callers that need several dimensions take them together).
  struct OutputShape {
    int channels = 0;
    int height = 0;
    int width = 0;
  };
  OutputShape output_shape() const;
  int output_channels() const { return output_shape().channels; }
  int output_height() const { return output_shape().height; }
  int output_width() const { return output_shape().width; }
};

enum class Activation { kNone, kRelu, kLeakyRelu, kRelu6 };

// One fully connected layer of a head: y = act(W x + b), W is [out_features, in_features].
// Dropout is recorded for training; inference treats it as identity.
struct DenseLayer {
  int out_features = 0;
  Activation activation = Activation::kNone;
  float negative_slope = 0.01F;  // leaky_relu only (PyTorch's default)
  float dropout = 0.0F;
};

// How a backbone feature map becomes a vector for an FC head.
//   flatten:        C*H*W in CHW order, exactly torch.flatten(x, 1) of an NCHW tensor.
//   global_average: mean over H and W, one value per channel.
enum class Vectorisation { kFlatten, kGlobalAverage };

struct NetVladHead {
  int clusters = 64;  // K
  int dim = 512;      // D, must equal the backbone's output channels
  // Paper III-A: "the outputs of the base model are normalized" before the soft assignment
  // (pytorch-NetVlad's normalize_input=True, L2 over the channel dimension per location).
  bool normalize_input = true;
  int output_dim = 4096;  // D_out of the projection; 0 = no projection (the raw K*D vector)
};

// VGG-FC and VGG-FCnorm share this; the head kind (fc / fcnorm) says whether the output is
// L2-normalised. The descriptor is the last layer's activation (torchvision's classifier[:5],
// i.e. fc7 after ReLU, for the paper's two layers).
struct FcHead {
  Vectorisation vectorisation = Vectorisation::kFlatten;
  std::vector<DenseLayer> layers;
};

// Siamese pose regressor. Both images run through the same backbone weights; the two vectors are
// concatenated as [vector(image_a), vector(image_b)] and fed to `layers`, whose last layer has 7
// outputs in the order tx ty tz qx qy qz qw (scaled, see PoseScaling in model_file.h).
struct PoseRegressorHead {
  Vectorisation vectorisation = Vectorisation::kFlatten;
  std::vector<DenseLayer> layers;
};

enum class HeadKind { kNetvlad, kFc, kFcnorm, kPoseRegressor };

struct NetworkDescription {
  std::string name;  // free text, e.g. "netvlad-vgg16"
  HeadKind head_kind = HeadKind::kNetvlad;
  BackboneSpec backbone;
  std::variant<NetVladHead, FcHead, PoseRegressorHead> head;

  const NetVladHead* netvlad() const { return std::get_if<NetVladHead>(&head); }
  const FcHead* fc() const { return std::get_if<FcHead>(&head); }
  const PoseRegressorHead* pose_regressor() const { return std::get_if<PoseRegressorHead>(&head); }

  // Length of the head's input vector for fc / pose heads (per branch for the regressor).
  std::int64_t branch_vector_size() const;
  // Length of the network's output: descriptor size, or 7 for the regressor.
  std::int64_t output_size() const;
};

inline constexpr int kPoseOutputs = 7;

// A weight tensor the description requires. Every tensor is F32 in an fp32 model file.
struct TensorSpec {
  std::string name;
  std::vector<std::int64_t> shape;
};

// Checks the description is consistent (positive sizes, input divisible by the pools, head
// matches backbone, regressor ends in 7 outputs, ...); the error names the field.
platform::Status validate(const NetworkDescription& network);

// The tensors a valid description requires, in forward order.
std::vector<TensorSpec> expected_tensors(const NetworkDescription& network);

// --- Presets -------------------------------------------------------------------------------
// Backbones: "vgg16" (64-128-256-512-512 at 224x224, the paper's) and narrow variants
// "vgg16-w1/<n>" (channels divided by n, at 112x112; "vgg16-w1/4" = 16-32-64-128-128 is the
// one meant to train on a 2-core CPU, see docs/model-format.md); "mobilenetv2" (width 1.0,
// blocks 0-10 at 224x224: 96 channels at stride 16, the general-purpose part of the pretrained
// weights, see docs/model-format.md) with optional "-w<width>" (e.g. "mobilenetv2-w0.5") and
// "-b<blocks kept>" ("mobilenetv2-b17"). An optional "@<size>" suffix sets a square input size,
// e.g. "vgg16-w1/4@160".
platform::Result<BackboneSpec> backbone_preset(std::string_view name);

// A whole network from a head kind and backbone preset, with the head sized to the backbone
// (FC widths and projection size scale with the width divisor). `spec` is "<head>:<backbone>",
// e.g. "netvlad:vgg16", "fcnorm:vgg16-w1/4", "pose_regressor:vgg16-w1/4". "netvlad-p<N>" sets the
// projection size (0: none, the descriptor is the normalised K*D vector), e.g. "netvlad-p0:mobilenetv2".
platform::Result<NetworkDescription> network_preset(std::string_view spec);

// --- Names ---------------------------------------------------------------------------------
std::string_view to_string(HeadKind kind);
std::string_view to_string(Activation activation);
std::string_view to_string(Vectorisation vectorisation);
std::string_view to_string(StridedPadding padding);

// --- JSON (the "network" metadata value) ---------------------------------------------------
std::string to_json(const NetworkDescription& network);
// Strict: unknown fields, wrong types and inconsistent values are errors naming the field path
// ("network.backbone.blocks[2].channels: ..."). The result is validated.
platform::Result<NetworkDescription> network_from_json(std::string_view json);

// --- Import mapping ------------------------------------------------------------------------
// Where a Retrace tensor comes from in a PyTorch state dict. `torch_shape` differs from ours
// only where PyTorch keeps 1x1 conv dims (NetVLAD assignment, WPCA projection): a reshape, never
// a transpose. Tensors without a public counterpart (the regressor's FC layers) map to the names
// tools/train uses, which are ours.
struct TorchName {
  std::string retrace_name;
  std::string torch_name;
  std::vector<std::int64_t> torch_shape;
};
// Backbone names as torchvision's vgg16().features ("features.N") or pytorch-NetVlad's
// ("encoder.N"); heads as pytorch-NetVlad ("pool.*", "WPCA.0.*") and torchvision ("classifier.N").
enum class TorchLayout { kTorchvision, kPytorchNetvlad };
std::vector<TorchName> torch_names(const NetworkDescription& network, TorchLayout layout);

}  // namespace retrace::models
