#include "models/reference/reference_engine.h"

#include <fmt/format.h>

#include "models/engine.h"
#include "models/reference/ops.h"

namespace retrace::models::reference {

using platform::make_error;

namespace {
// The name the engine checks (models/engine.h) give this engine in their messages.
constexpr std::string_view kName = "reference engine";
}  // namespace

ReferenceEngine::ReferenceEngine(NetworkDescription network,
                                 std::map<std::string, std::vector<float>> weights)
    : network_(std::move(network)), weights_(std::move(weights)) {}

platform::Result<ReferenceEngine> ReferenceEngine::create(const ModelFile& model) {
  std::map<std::string, std::vector<float>> weights;
  for (const TensorSpec& spec : expected_tensors(model.network())) {
    auto values = model.read_f32(spec.name);
    if (!values) return values.error();
    weights.emplace(spec.name, std::move(*values));
  }
  return create(model.network(), std::move(weights));
}

platform::Result<ReferenceEngine> ReferenceEngine::create(const NetworkDescription& network,
                                                          std::map<std::string, std::vector<float>> weights) {
  if (auto s = validate(network); !s) return s.error();
  const std::vector<TensorSpec> expected = expected_tensors(network);
  for (const TensorSpec& spec : expected) {
    const auto it = weights.find(spec.name);
    if (it == weights.end()) return make_error("reference engine: tensor \"{}\" missing", spec.name);
    std::size_t n = 1;
    for (const std::int64_t d : spec.shape) n *= static_cast<std::size_t>(d);
    if (it->second.size() != n) {
      return make_error("reference engine: tensor \"{}\": expected {} values, found {}", spec.name, n,
                        it->second.size());
    }
  }
  if (weights.size() != expected.size()) {
    for (const auto& [name, values] : weights) {
      bool known = false;
      for (const TensorSpec& spec : expected) known = known || spec.name == name;
      if (!known) return make_error("reference engine: tensor \"{}\" is not part of the network", name);
    }
  }
  return ReferenceEngine(network, std::move(weights));
}

platform::Result<FeatureMap> ReferenceEngine::backbone(const FeatureMap& input,
                                                       Intermediates* intermediates) const {
  if (auto s = check_input(kName, network_, input); !s) return s.error();
  if (intermediates != nullptr) (*intermediates)["input"] = input;
  const BackboneGraph graph = lower(network_.backbone);
  // An output lives until the last layer that reads it (an add reads one from a block earlier).
  const std::vector<int> last_reader = graph.last_readers();
  std::vector<FeatureMap> outputs(graph.layers.size());
  const auto output_of = [&](int index) -> const FeatureMap& { return index < 0 ? input : outputs[index]; };
  for (std::size_t i = 0; i < graph.layers.size(); ++i) {
    const BackboneLayer& layer = graph.layers[i];
    const FeatureMap& x = output_of(layer.input);
    switch (layer.op) {
      case LayerOp::kConv:
        outputs[i] = conv2d(x, w(layer.name + ".weight"), w(layer.name + ".bias"), layer);
        break;
      case LayerOp::kMaxPool:
        outputs[i] = max_pool(x, layer);
        break;
      case LayerOp::kAdd:
        outputs[i] = add(x, output_of(layer.residual));
        break;
    }
    if (intermediates != nullptr) (*intermediates)[layer.name] = outputs[i];
    for (std::size_t j = 0; j < i; ++j) {
      if (last_reader[j] == static_cast<int>(i)) outputs[j] = FeatureMap();
    }
  }
  FeatureMap x = outputs.empty() ? input : std::move(outputs.back());
  return x;
}

std::vector<float> ReferenceEngine::run_dense(std::vector<float> x, const std::vector<DenseLayer>& layers,
                                              std::string_view prefix, Intermediates* intermediates) const {
  for (std::size_t i = 0; i < layers.size(); ++i) {
    const std::string name = fmt::format("{}.fc{}", prefix, i + 1);
    // Dropout is identity at inference (PyTorch scales during training instead), so it is absent here.
    x = dense(x, w(name + ".weight"), w(name + ".bias"), layers[i].out_features, layers[i].activation,
              layers[i].negative_slope);
    if (intermediates != nullptr) (*intermediates)[name] = FeatureMap::vector(x);
  }
  return x;
}

platform::Result<std::vector<float>> ReferenceEngine::encode(const FeatureMap& input,
                                                             Intermediates* intermediates) const {
  if (auto s = check_call(kName, network_, EngineCall::kEncode); !s) return s.error();
  auto features = backbone(input, intermediates);
  if (!features) return features.error();
  std::vector<float> out;
  if (const NetVladHead* h = network_.netvlad()) {
    FeatureMap assign;
    out = netvlad(*features, w("netvlad.assign.weight"), w("netvlad.assign.bias"), w("netvlad.centroids"),
                  h->clusters, h->normalize_input, intermediates != nullptr ? &assign : nullptr);
    if (intermediates != nullptr) {
      (*intermediates)["netvlad.soft_assign"] = std::move(assign);
      (*intermediates)["netvlad.vlad"] = FeatureMap::vector(out);
    }
    if (h->output_dim > 0) {
      // The paper's "principal components through a convolution block": a 1x1 conv over the
      // 1x1 VLAD map, i.e. a linear layer, then L2 (as pytorch-NetVlad's WPCA).
      out = dense(out, w("projection.weight"), w("projection.bias"), h->output_dim, Activation::kNone, 0.0F);
      if (intermediates != nullptr) (*intermediates)["projection"] = FeatureMap::vector(out);
      l2_normalize(out);
    }
  } else if (const FcHead* f = network_.fc()) {
    out = run_dense(vectorise(*features, f->vectorisation), f->layers, "fc", intermediates);
    if (network_.head_kind == HeadKind::kFcnorm) l2_normalize(out);
  }
  if (intermediates != nullptr) (*intermediates)["descriptor"] = FeatureMap::vector(out);
  return out;
}

platform::Result<std::vector<float>> ReferenceEngine::branch_vector(const FeatureMap& input,
                                                                    Intermediates* intermediates) const {
  if (auto s = check_call(kName, network_, EngineCall::kBranchVector); !s) return s.error();
  const PoseRegressorHead* p = network_.pose_regressor();
  auto features = backbone(input, intermediates);
  if (!features) return features.error();
  return vectorise(*features, p->vectorisation);
}

platform::Result<std::array<float, 7>> ReferenceEngine::regress(const std::vector<float>& branch_a,
                                                                const std::vector<float>& branch_b,
                                                                Intermediates* intermediates) const {
  if (auto s = check_branches(kName, network_, branch_a, branch_b); !s) return s.error();
  const PoseRegressorHead* p = network_.pose_regressor();
  std::vector<float> x = branch_a;
  x.insert(x.end(), branch_b.begin(), branch_b.end());
  if (intermediates != nullptr) (*intermediates)["regressor.input"] = FeatureMap::vector(x);
  const std::vector<float> y = run_dense(std::move(x), p->layers, "regressor", intermediates);
  std::array<float, 7> out{};
  std::copy(y.begin(), y.end(), out.begin());
  return out;
}

platform::Result<std::array<float, 7>> ReferenceEngine::regress_images(const FeatureMap& image_a,
                                                                       const FeatureMap& image_b) const {
  auto a = branch_vector(image_a);
  if (!a) return a.error();
  auto b = branch_vector(image_b);
  if (!b) return b.error();
  return regress(*a, *b);
}

}  // namespace retrace::models::reference
