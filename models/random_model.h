// Randomly initialised weights and model files for a network description: the starting point of
// training (tools/train) and the input of tests. Deterministic for a seed on every platform (the
// generator is std::mt19937_64 and the normal deviates are computed here, not by the standard
// library's distributions, whose output is implementation-defined).
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "models/model_file.h"
#include "models/network.h"
#include "platform/result.h"

namespace retrace::models {

struct RandomInitOptions {
  std::uint64_t seed = 1;
  // torchvision initialises biases to zero; tests want non-zero ones so a bias bug shows.
  bool random_biases = false;
};

// Weights in the layout of expected_tensors(network):
//   convs:     Kaiming normal, fan-out, ReLU gain (torchvision's VGG init)
//   linear:    normal(0, 0.01) (torchvision's VGG init)
//   NetVLAD:   centroids random unit vectors; assignment w_k = 2 alpha c_k, b_k = -alpha |c_k|^2
//              (pytorch-NetVlad's "vladv2" init, alpha = 10), so the soft assignment starts as
//              a soft nearest-centroid rule; projection normal(0, 1/sqrt(K D)).
std::map<std::string, std::vector<float>> random_weights(const NetworkDescription& network,
                                                         const RandomInitOptions& options = {});

// Weights as F32 tensors in expected_tensors() order (what write_model_file takes).
std::vector<TensorData> to_tensor_data(const NetworkDescription& network,
                                       const std::map<std::string, std::vector<float>>& weights);

// Metadata for a fresh model: preprocessing sized to the network with ImageNet mean/std (RGB, or
// a single gray channel), and for a pose regressor placeholder pose ranges (t in [-10, 10] m,
// q in [-1, 1]) that training replaces with the ranges of its data.
ModelMetadata default_metadata(const NetworkDescription& network);

platform::Status write_random_model(const std::string& path, const NetworkDescription& network,
                                    const RandomInitOptions& options = {}, const Provenance& provenance = {});

}  // namespace retrace::models
