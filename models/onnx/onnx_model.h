// ONNX export and import of Retrace fp32 models (Debian's libonnx protobuf classes, opset 13).
//
// Export writes the whole network as one ONNX graph with fixed batch-1 shapes, using only
// operators every runtime has (Conv, Relu, Clip, MaxPool, Add, Softmax, MatMul, ReduceL2, Div,
// Gemm, ...), so the file opens in Netron and runs in OpenCV DNN (4.6 needs MobileNetV2's Clip
// nodes in their old attribute form: ExportOptions::opencv_4_6_clip). The backbone is written node for node
// from its graph (models/backbone_graph.h). Initializers carry PyTorch's names (the
// pytorch-NetVlad layout for netvlad networks, torchvision's for fc / fcnorm, see
// torch_names() in models/network.h), and the Retrace metadata (network description,
// preprocessing, pose scaling) is kept in the model's metadata_props, so an exported file imports
// back to the identical model. A pose regressor is exported as one graph with two image inputs
// ("image_a", "image_b", the backbone's nodes repeated over shared initializers) and the 7 scaled
// outputs ("pose"); PosePart::kBranch / head export the two halves alone (benchmarks, runtimes that
// want to cache a keyframe's branch).
//
// Import reads a VGG's initializers by name; its graph is not interpreted. Without Retrace
// metadata the network is inferred from the pytorch-NetVlad names and shapes (encoder.N.weight
// convs, pool.conv.weight [K,D,1,1], pool.centroids [K,D], optional WPCA.0.weight), or, for
// torchvision's features.N names, the backbone initialises a network given in ImportOptions
// (its head then starts from seeded random weights). A graph with grouped Conv nodes is a
// MobileNetV2 (torchvision's mobilenet_v2 exported in eval mode, or our export without metadata):
// its Conv / BatchNormalization (folded) / Relu / Clip(0, 6) / Add nodes are walked from the input
// and mapped to a BackboneSpec (width, depth, final_conv, padding) and its weights; the head is
// the NetVLAD the file holds under pytorch-NetVlad's names or the network given. Errors name the
// file, the initializer or node and what was expected.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "models/model_file.h"
#include "models/network.h"
#include "platform/result.h"

namespace retrace::models::onnx {

inline constexpr int kOpset = 13;

enum class PosePart { kBoth, kBranch, kHead };

struct ExportOptions {
  PosePart pose_part = PosePart::kBoth;  // pose regressors only
  // ReLU6 as Clip with min / max attributes (opset 6's form) instead of opset 13's bound inputs:
  // OpenCV DNN 4.6 reads only that form. Not valid opset 13; for OpenCV 4.6 alone.
  bool opencv_4_6_clip = false;
};

// The serialised ModelProto.
platform::Result<std::string> export_onnx(const ModelMetadata& metadata,
                                          const std::map<std::string, std::vector<float>>& weights,
                                          const ExportOptions& options = {});
platform::Status export_onnx_file(const ModelFile& model, const std::string& path,
                                  const ExportOptions& options = {});

struct ImportOptions {
  // Used when the file has no Retrace metadata. pytorch_netvlad infers the network unless
  // `network` is given; torchvision needs `network` (the features.N convs initialise its backbone).
  TorchLayout layout = TorchLayout::kPytorchNetvlad;
  std::optional<NetworkDescription> network;
  int input_size = 0;        // square input when the graph's input shape is not fixed; 0 = 224
  std::uint64_t seed = 1;    // random weights for tensors the file does not hold (torchvision)
};

struct ImportedModel {
  ModelMetadata metadata;
  std::map<std::string, std::vector<float>> weights;  // expected_tensors(metadata.network) names
  std::vector<std::string> initialised_randomly;      // tensors not found in the file
};

platform::Result<ImportedModel> import_onnx(const std::string& bytes, const ImportOptions& options = {},
                                            const std::string& label = "<memory>");
platform::Result<ImportedModel> import_onnx_file(const std::string& path, const ImportOptions& options = {});

}  // namespace retrace::models::onnx
