#include "tools/train/torch_network.h"

#include <algorithm>
#include <cstring>
#include <numeric>
#include <random>

#include <fmt/format.h>
#include <fmt/ranges.h>

namespace retrace::tools::train {
namespace F = torch::nn::functional;

namespace {
constexpr double kNormEpsilon = 1e-12;  // what the reference engine and F.normalize use
constexpr double kAssignAlpha = 30.0;   // sharpness of the initial soft assignment

torch::Tensor l2(const torch::Tensor& x, int64_t dim) {
  return F::normalize(x, F::NormalizeFuncOptions().p(2).dim(dim).eps(kNormEpsilon));
}

std::string parameter_key(const std::string& name) {
  std::string key = name;
  std::replace(key.begin(), key.end(), '.', '_');  // torch module names may not contain '.'
  return key;
}
}  // namespace

TorchNetworkImpl::TorchNetworkImpl(models::NetworkDescription network)
    : network_(std::move(network)), graph_(models::lower(network_.backbone)) {
  for (const models::TensorSpec& spec : models::expected_tensors(network_)) {
    torch::Tensor t = torch::empty(spec.shape);
    const bool is_bias = spec.name.ends_with(".bias");
    if (spec.name == "netvlad.centroids") {
      torch::nn::init::uniform_(t, 0.0, 1.0);
    } else if (!is_bias) {
      torch::nn::init::kaiming_uniform_(t, std::sqrt(5.0));  // PyTorch's default for Conv2d / Linear
    } else {
      // Bias bound 1/sqrt(fan_in) as PyTorch; fan_in from the matching weight.
      const auto& weight_shape = models::expected_tensors(network_);
      std::int64_t fan_in = 1;
      const std::string weight_name = spec.name.substr(0, spec.name.size() - 4) + "weight";
      for (const auto& w : weight_shape) {
        if (w.name != weight_name) continue;
        for (std::size_t i = 1; i < w.shape.size(); ++i) fan_in *= w.shape[i];
      }
      const double bound = 1.0 / std::sqrt(static_cast<double>(fan_in));
      torch::nn::init::uniform_(t, -bound, bound);
    }
    parameters_[spec.name] = register_parameter(parameter_key(spec.name), t);
  }
}

// The backbone graph layer by layer, as the reference engine walks it. PyTorch pads symmetrically
// only, so TensorFlow's "same" padding of a stride-2 conv (bottom/right only) is an explicit
// F::pad before an unpadded conv; ReLU6 is hardtanh(0, 6), what nn.ReLU6 computes.
torch::Tensor TorchNetworkImpl::backbone(const torch::Tensor& input) {
  std::vector<torch::Tensor> outputs(graph_.layers.size());
  const auto output_of = [&](int index) -> const torch::Tensor& {
    return index < 0 ? input : outputs[static_cast<std::size_t>(index)];
  };
  for (std::size_t i = 0; i < graph_.layers.size(); ++i) {
    const models::BackboneLayer& l = graph_.layers[i];
    torch::Tensor x = output_of(l.input);
    switch (l.op) {
      case models::LayerOp::kConv: {
        auto options =
            F::Conv2dFuncOptions().bias(parameters_.at(l.name + ".bias")).stride(l.stride).groups(l.groups);
        if (l.pad.top == l.pad.bottom && l.pad.left == l.pad.right) {
          options.padding(torch::ExpandingArray<2>(std::vector<int64_t>{l.pad.top, l.pad.left}));
        } else {
          x = F::pad(x, F::PadFuncOptions({l.pad.left, l.pad.right, l.pad.top, l.pad.bottom}));
        }
        x = F::conv2d(x, parameters_.at(l.name + ".weight"), options);
        if (l.activation == models::Activation::kRelu) x = torch::relu(x);
        if (l.activation == models::Activation::kRelu6)
          x = F::hardtanh(x, F::HardtanhFuncOptions().min_val(0.0).max_val(6.0));
        break;
      }
      case models::LayerOp::kMaxPool:
        x = F::max_pool2d(x, F::MaxPool2dFuncOptions(l.kernel).stride(l.stride));
        break;
      case models::LayerOp::kAdd:
        x = x + output_of(l.residual);
        break;
    }
    outputs[i] = std::move(x);
  }
  return outputs.empty() ? input : outputs.back();
}

torch::Tensor TorchNetworkImpl::vectorise(const torch::Tensor& features, models::Vectorisation how) {
  if (how == models::Vectorisation::kFlatten) return features.flatten(1);
  return features.mean({2, 3});
}

torch::Tensor TorchNetworkImpl::dense(torch::Tensor x, const std::vector<models::DenseLayer>& layers,
                                      const std::string& prefix) {
  for (std::size_t i = 0; i < layers.size(); ++i) {
    const std::string name = fmt::format("{}.fc{}", prefix, i + 1);
    x = F::linear(x, parameters_.at(name + ".weight"), parameters_.at(name + ".bias"));
    if (layers[i].activation == models::Activation::kRelu) x = torch::relu(x);
    if (layers[i].activation == models::Activation::kLeakyRelu) {
      x = F::leaky_relu(x, F::LeakyReLUFuncOptions().negative_slope(layers[i].negative_slope));
    }
    if (layers[i].dropout > 0) x = F::dropout(x, F::DropoutFuncOptions().p(layers[i].dropout).training(is_training()));
  }
  return x;
}

torch::Tensor TorchNetworkImpl::encode(const torch::Tensor& input) {
  torch::Tensor features = backbone(input);
  if (const models::NetVladHead* h = network_.netvlad()) {
    const auto batch = features.size(0);
    const auto d = features.size(1);
    torch::Tensor x = features.flatten(2);  // [B, D, N]
    if (h->normalize_input) x = l2(x, 1);
    // Soft assignment [B, K, N]: 1x1 conv then softmax over clusters.
    torch::Tensor logits = torch::matmul(parameters_.at("netvlad.assign.weight"), x) +
                           parameters_.at("netvlad.assign.bias").view({1, -1, 1});
    torch::Tensor a = torch::softmax(logits, 1);
    // V [B, K, D] = A X^T - (sum_i a_ki) c_k   (paper Eq. 2)
    torch::Tensor v = torch::matmul(a, x.transpose(1, 2)) -
                      a.sum(2, /*keepdim=*/true) * parameters_.at("netvlad.centroids").unsqueeze(0);
    v = l2(v, 2);                           // intra-normalisation
    v = l2(v.reshape({batch, h->clusters * d}), 1);
    if (h->output_dim > 0) {
      v = F::linear(v, parameters_.at("projection.weight"), parameters_.at("projection.bias"));
      v = l2(v, 1);
    }
    return v;
  }
  const models::FcHead* f = network_.fc();
  torch::Tensor y = dense(vectorise(features, f->vectorisation), f->layers, "fc");
  if (network_.head_kind == models::HeadKind::kFcnorm) y = l2(y, 1);
  return y;
}

torch::Tensor TorchNetworkImpl::branch(const torch::Tensor& input) {
  return vectorise(backbone(input), network_.pose_regressor()->vectorisation);
}

torch::Tensor TorchNetworkImpl::regress(const torch::Tensor& branch_a, const torch::Tensor& branch_b) {
  return dense(torch::cat({branch_a, branch_b}, 1), network_.pose_regressor()->layers, "regressor");
}

void TorchNetworkImpl::init_netvlad_from_features(const torch::Tensor& local_features, std::uint64_t seed) {
  const models::NetVladHead* h = network_.netvlad();
  if (h == nullptr) return;
  torch::NoGradGuard no_grad;
  torch::Tensor x = local_features.to(torch::kFloat32);  // [N, D]
  if (h->normalize_input) x = l2(x, 1);
  const int64_t n = x.size(0);
  const int64_t k = h->clusters;
  // k-means++-free Lloyd's with a seeded random start: enough for an initialisation.
  std::mt19937_64 rng(seed);
  std::vector<int64_t> order(static_cast<std::size_t>(n));
  std::iota(order.begin(), order.end(), 0);
  std::shuffle(order.begin(), order.end(), rng);
  torch::Tensor centroids = x.index_select(0, torch::tensor(std::vector<int64_t>(order.begin(), order.begin() + std::min(n, k))));
  if (centroids.size(0) < k) centroids = torch::cat({centroids, torch::randn({k - centroids.size(0), x.size(1)}) * 0.01});
  for (int iteration = 0; iteration < 25; ++iteration) {
    const torch::Tensor assign = torch::cdist(x, centroids).argmin(1);
    torch::Tensor sums = torch::zeros_like(centroids).index_add_(0, assign, x);
    torch::Tensor counts = torch::zeros({k}).index_add_(0, assign, torch::ones({n}));
    const torch::Tensor filled = counts > 0;
    centroids = torch::where(filled.unsqueeze(1), sums / counts.clamp_min(1).unsqueeze(1), centroids);
  }
  parameters_.at("netvlad.centroids").copy_(centroids);
  parameters_.at("netvlad.assign.weight").copy_(2.0 * kAssignAlpha * centroids);
  parameters_.at("netvlad.assign.bias").copy_(-kAssignAlpha * centroids.pow(2).sum(1));
}

platform::Result<int> TorchNetworkImpl::load_from(const models::ModelFile& model, bool backbone_only) {
  torch::NoGradGuard no_grad;
  int copied = 0;
  for (auto& [name, tensor] : parameters_) {
    if (backbone_only && !name.starts_with("backbone.")) continue;
    const models::TensorEntry* entry = model.find(name);
    if (entry == nullptr) continue;
    if (entry->shape != tensor.sizes().vec()) {
      return platform::make_error("{}: tensor \"{}\" has shape {}, this network needs {}", model.label(), name,
                                  fmt::join(entry->shape, "x"), fmt::join(tensor.sizes().vec(), "x"));
    }
    auto values = model.read_f32(name);
    if (!values) return values.error();
    tensor.copy_(torch::from_blob(values->data(), tensor.sizes(), torch::kFloat32));
    ++copied;
  }
  return copied;
}

std::vector<models::TensorData> TorchNetworkImpl::to_tensor_data() const {
  std::vector<models::TensorData> out;
  for (const models::TensorSpec& spec : models::expected_tensors(network_)) {
    const torch::Tensor t = parameters_.at(spec.name).detach().contiguous().to(torch::kFloat32);
    out.push_back(models::TensorData::from_f32(
        spec.name, spec.shape, std::span<const float>(t.data_ptr<float>(), static_cast<std::size_t>(t.numel()))));
  }
  return out;
}

torch::Tensor to_batch(const std::vector<const models::FeatureMap*>& images) {
  const auto& first = *images.front();
  torch::Tensor batch = torch::empty({static_cast<int64_t>(images.size()), first.channels, first.height, first.width});
  float* out = batch.data_ptr<float>();
  for (const models::FeatureMap* image : images) {
    std::memcpy(out, image->data.data(), image->data.size() * sizeof(float));
    out += image->data.size();
  }
  return batch;
}

TripletLoss triplet_loss(const torch::Tensor& descriptors, double margin) {
  const int64_t b = descriptors.size(0) / 3;
  const torch::Tensor a = descriptors.slice(0, 0, b);
  const torch::Tensor pos = descriptors.slice(0, b, 2 * b);
  const torch::Tensor neg = descriptors.slice(0, 2 * b, 3 * b);
  const torch::Tensor d_ap = (a - pos).pow(2).sum(1).add(1e-12).sqrt();
  const torch::Tensor d_an = (a - neg).pow(2).sum(1).add(1e-12).sqrt();
  return {torch::relu(margin + d_ap - d_an).mean(), (d_ap < d_an).to(torch::kFloat32).mean().detach()};
}

}  // namespace retrace::tools::train
