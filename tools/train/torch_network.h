// The networks of models/network.h as libtorch modules, for training. The parameters carry the
// model file's tensor names ("backbone.conv1_1.weight", "backbone.block_2_depthwise.weight",
// "netvlad.centroids", ...), so saving a trained network is a copy of named tensors, and the
// forward passes follow the fp32 reference engine operation for operation: the backbone walks the
// same graph (models/backbone_graph.h), whatever its family (a parity test holds them together).
//
// libtorch lives only under tools/train: the on-vehicle binary never links it.
#pragma once

#include <map>
#include <string>
#include <vector>

#include <torch/torch.h>

#include "models/backbone_graph.h"
#include "models/feature_map.h"
#include "models/model_file.h"
#include "models/network.h"
#include "platform/result.h"

namespace retrace::tools::train {

class TorchNetworkImpl : public torch::nn::Module {
 public:
  // Parameters are initialised as PyTorch initialises Conv2d/Linear (Kaiming-uniform); NetVLAD's
  // centroids and assignment are usually set by init_netvlad_from_features() afterwards.
  explicit TorchNetworkImpl(models::NetworkDescription network);

  const models::NetworkDescription& network() const { return network_; }

  // x: [B, C, H, W] preprocessed images. Returns the backbone feature map.
  torch::Tensor backbone(const torch::Tensor& x);
  // Place descriptor [B, output_size()] (netvlad / fc / fcnorm).
  torch::Tensor encode(const torch::Tensor& x);
  // Pose regressor: branch vectors [B, branch_vector_size()], then the 7 scaled outputs [B, 7].
  torch::Tensor branch(const torch::Tensor& x);
  torch::Tensor regress(const torch::Tensor& branch_a, const torch::Tensor& branch_b);

  // NetVLAD initialisation (as pytorch-NetVlad): centroids c_k by k-means over backbone features
  // (normalised if the head normalises its input), assignment w_k = 2α c_k, b_k = -α |c_k|².
  void init_netvlad_from_features(const torch::Tensor& local_features, std::uint64_t seed);

  // Parameter by model-file name.
  torch::Tensor& parameter(const std::string& name) { return parameters_.at(name); }
  const std::map<std::string, torch::Tensor>& named_tensors() const { return parameters_; }

  // Copies weights from a model file (names and shapes already checked by its loader), e.g. an
  // imported VGG16 for the backbone; tensors the file lacks keep their values. Returns how many
  // were copied.
  platform::Result<int> load_from(const models::ModelFile& model, bool backbone_only);

  // The tensors in expected_tensors() order, ready for models::write_model_file().
  std::vector<models::TensorData> to_tensor_data() const;

 private:
  torch::Tensor dense(torch::Tensor x, const std::vector<models::DenseLayer>& layers, const std::string& prefix);
  torch::Tensor vectorise(const torch::Tensor& features, models::Vectorisation how);

  models::NetworkDescription network_;
  models::BackboneGraph graph_;  // lower(network_.backbone): what backbone() walks
  std::map<std::string, torch::Tensor> parameters_;
};
TORCH_MODULE(TorchNetwork);

// One image batch [B, C, H, W] from preprocessed FeatureMaps.
torch::Tensor to_batch(const std::vector<const models::FeatureMap*>& images);

// The triplet loss of paper Eq. 4 on Euclidean distances, averaged over the batch, and the share of
// triplets already in order (the anchor nearer its positive than its negative). `descriptors` holds
// a batch's anchors, then their positives, then their negatives: [3B, D].
struct TripletLoss {
  torch::Tensor loss;      // scalar, differentiable
  torch::Tensor accuracy;  // scalar, no gradient
};
TripletLoss triplet_loss(const torch::Tensor& descriptors, double margin);

}  // namespace retrace::tools::train
