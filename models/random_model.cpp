#include "models/random_model.h"

#include <cmath>
#include <numbers>
#include <random>

namespace retrace::models {

namespace {

class Rng {
 public:
  explicit Rng(std::uint64_t seed) : engine_(seed) {}
  // Uniform in [0, 1) from the top 53 bits.
  double uniform() { return static_cast<double>(engine_() >> 11) * 0x1.0p-53; }
  // Box-Muller; one deviate per call keeps the sequence simple to reproduce elsewhere.
  double normal() {
    const double u1 = 1.0 - uniform();  // (0, 1], log() stays finite
    const double u2 = uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * std::numbers::pi * u2);
  }

 private:
  std::mt19937_64 engine_;
};

std::size_t element_count(const TensorSpec& spec) {
  std::size_t n = 1;
  for (const std::int64_t d : spec.shape) n *= static_cast<std::size_t>(d);
  return n;
}

}  // namespace

std::map<std::string, std::vector<float>> random_weights(const NetworkDescription& network,
                                                         const RandomInitOptions& options) {
  Rng rng(options.seed);
  std::map<std::string, std::vector<float>> weights;
  const auto fill_normal = [&](std::vector<float>& v, double stddev) {
    for (float& x : v) x = static_cast<float>(stddev * rng.normal());
  };
  const auto fill_bias = [&](std::vector<float>& v) {
    for (float& x : v)
      x = options.random_biases ? static_cast<float>(0.1 * (2.0 * rng.uniform() - 1.0)) : 0.0F;
  };

  std::vector<float> centroids;
  constexpr double kAlpha = 10.0;
  for (const TensorSpec& spec : expected_tensors(network)) {
    std::vector<float> v(element_count(spec), 0.0F);
    const bool is_bias = spec.shape.size() == 1;
    if (spec.name.starts_with("backbone.") && !is_bias) {
      // He (fan-out) initialisation, as torchvision's VGG and MobileNetV2: fan-out = O * kH * kW.
      fill_normal(v, std::sqrt(2.0 / static_cast<double>(spec.shape[0] * spec.shape[2] * spec.shape[3])));
    } else if (spec.name == "netvlad.assign.weight" || spec.name == "netvlad.assign.bias") {
      // Filled from the centroids below, once they exist.
    } else if (spec.name == "netvlad.centroids") {
      const auto k = static_cast<std::size_t>(spec.shape[0]);
      const auto d = static_cast<std::size_t>(spec.shape[1]);
      for (std::size_t i = 0; i < k; ++i) {
        double norm = 0.0;
        for (std::size_t j = 0; j < d; ++j) {
          v[i * d + j] = static_cast<float>(rng.normal());
          norm += static_cast<double>(v[i * d + j]) * v[i * d + j];
        }
        norm = std::sqrt(norm);
        for (std::size_t j = 0; j < d; ++j) v[i * d + j] = static_cast<float>(v[i * d + j] / norm);
      }
      centroids = v;
    } else if (spec.name == "projection.weight") {
      fill_normal(v, 1.0 / std::sqrt(static_cast<double>(spec.shape[1])));
    } else if (is_bias) {
      fill_bias(v);
    } else {
      fill_normal(v, 0.01);
    }
    weights.emplace(spec.name, std::move(v));
  }
  if (const NetVladHead* h = network.netvlad()) {
    std::vector<float>& w = weights["netvlad.assign.weight"];
    std::vector<float>& b = weights["netvlad.assign.bias"];
    const auto d = static_cast<std::size_t>(h->dim);
    for (std::size_t k = 0; k < static_cast<std::size_t>(h->clusters); ++k) {
      double norm2 = 0.0;
      for (std::size_t j = 0; j < d; ++j) {
        w[k * d + j] = static_cast<float>(2.0 * kAlpha * centroids[k * d + j]);
        norm2 += static_cast<double>(centroids[k * d + j]) * centroids[k * d + j];
      }
      b[k] = static_cast<float>(-kAlpha * norm2);
    }
  }
  return weights;
}

std::vector<TensorData> to_tensor_data(const NetworkDescription& network,
                                       const std::map<std::string, std::vector<float>>& weights) {
  std::vector<TensorData> tensors;
  for (const TensorSpec& spec : expected_tensors(network)) {
    const auto it = weights.find(spec.name);
    if (it == weights.end()) continue;  // write_model_file reports the missing tensor by name
    tensors.push_back(TensorData::from_f32(spec.name, spec.shape, it->second));
  }
  return tensors;
}

ModelMetadata default_metadata(const NetworkDescription& network) {
  ModelMetadata m;
  m.network = network;
  m.preprocessing.input_width = network.backbone.input_width;
  m.preprocessing.input_height = network.backbone.input_height;
  if (network.backbone.input_channels == 1) {
    m.preprocessing.colour_order = ColourOrder::kGray;
    m.preprocessing.mean = {0.449F};  // mean of ImageNet's per-channel values
    m.preprocessing.std = {0.226F};
  }
  if (network.head_kind == HeadKind::kPoseRegressor) {
    PoseScaling s;
    s.min = {-10.0, -10.0, -10.0, -1.0, -1.0, -1.0, -1.0};
    s.max = {10.0, 10.0, 10.0, 1.0, 1.0, 1.0, 1.0};
    m.pose_scaling = s;
  }
  return m;
}

platform::Status write_random_model(const std::string& path, const NetworkDescription& network,
                                    const RandomInitOptions& options, const Provenance& provenance) {
  if (auto s = validate(network); !s) return s;
  ModelMetadata metadata = default_metadata(network);
  metadata.provenance = provenance;
  if (metadata.provenance.training_data.empty()) {
    metadata.provenance.training_data =
        "none (random initialisation, seed " + std::to_string(options.seed) + ")";
  }
  return write_model_file(path, metadata, to_tensor_data(network, random_weights(network, options)));
}

}  // namespace retrace::models
