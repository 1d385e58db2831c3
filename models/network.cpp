#include "models/network.h"

#include <cmath>
#include <limits>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "models/backbone_graph.h"
#include "models/json_util.h"
#include "platform/text.h"

namespace retrace::models {

namespace {

using nlohmann::json;
using platform::make_error;

// Generous bounds: large enough for any network we would run, small enough that every derived
// size (elements, bytes) fits in int64 without overflow checks downstream.
constexpr int kMaxChannels = 16384;
constexpr int kMaxInputSize = 8192;
constexpr int kMaxBlocks = 8;
constexpr int kMaxConvsPerBlock = 8;
constexpr int kMaxClusters = 4096;
constexpr int kMaxFeatures = 1 << 20;
constexpr int kMaxDenseLayers = 16;
constexpr std::int64_t kMaxTensorElements = std::int64_t{1} << 34;

std::int64_t dense_input(const NetworkDescription& network) {
  if (network.pose_regressor() != nullptr) return 2 * network.branch_vector_size();
  return network.branch_vector_size();
}

platform::Status validate_dense(const std::vector<DenseLayer>& layers, std::int64_t input,
                                const std::string& path) {
  if (layers.empty() || layers.size() > kMaxDenseLayers) {
    return make_error("{}.layers: expected 1..{} layers, found {}", path, kMaxDenseLayers, layers.size());
  }
  std::int64_t in = input;
  for (std::size_t i = 0; i < layers.size(); ++i) {
    const DenseLayer& layer = layers[i];
    const std::string where = fmt::format("{}.layers[{}]", path, i);
    if (layer.out_features < 1 || layer.out_features > kMaxFeatures) {
      return make_error("{}.out_features: expected 1..{}, found {}", where, kMaxFeatures, layer.out_features);
    }
    if (!(layer.dropout >= 0.0F && layer.dropout < 1.0F)) {
      return make_error("{}.dropout: expected a probability in [0, 1), found {}", where, layer.dropout);
    }
    if (!std::isfinite(layer.negative_slope)) {
      return make_error("{}.negative_slope: expected a finite number, found {}", where, layer.negative_slope);
    }
    if (in * layer.out_features > kMaxTensorElements) {
      return make_error("{}: weight [{}, {}] is too large", where, layer.out_features, in);
    }
    in = layer.out_features;
  }
  return {};
}

std::string dense_name(std::string_view prefix, std::size_t index, std::string_view what) {
  return fmt::format("{}.fc{}.{}", prefix, index + 1, what);
}

std::string_view dense_prefix(const NetworkDescription& network) {
  return network.pose_regressor() != nullptr ? "regressor" : "fc";
}

// --- JSON helpers ---

json dense_to_json(const std::vector<DenseLayer>& layers) {
  json array = json::array();
  for (const DenseLayer& layer : layers) {
    json item = {{"out_features", layer.out_features},
                 {"activation", std::string(to_string(layer.activation))},
                 {"dropout", detail::float_for_json(layer.dropout)}};
    if (layer.activation == Activation::kLeakyRelu) {
      item["negative_slope"] = detail::float_for_json(layer.negative_slope);
    }
    array.push_back(std::move(item));
  }
  return array;
}

std::vector<DenseLayer> dense_from_json(detail::FieldReader& parent, std::string_view key) {
  std::vector<DenseLayer> layers;
  const json* array = parent.array(key);
  if (array == nullptr) return layers;
  for (std::size_t i = 0; i < array->size() && parent.ok(); ++i) {
    detail::FieldReader r((*array)[i], fmt::format("{}[{}]", parent.field_path(key), i));
    r.allow_only({"out_features", "activation", "dropout", "negative_slope"});
    DenseLayer layer;
    layer.out_features = static_cast<int>(r.integer("out_features", 1, kMaxFeatures));
    const std::string activation = r.string_or("activation", "none");
    if (activation == "relu6") {
      layer.activation = Activation::kRelu6;
    } else if (activation == "none") {
      layer.activation = Activation::kNone;
    } else if (activation == "relu") {
      layer.activation = Activation::kRelu;
    } else if (activation == "leaky_relu") {
      layer.activation = Activation::kLeakyRelu;
    } else if (r.ok()) {
      r.fail_field("activation",
                   fmt::format("expected none, relu, relu6 or leaky_relu, found \"{}\"", activation));
    }
    layer.dropout = static_cast<float>(r.number_or("dropout", 0.0));
    layer.negative_slope = static_cast<float>(r.number_or("negative_slope", 0.01));
    parent.absorb(r.status());
    layers.push_back(layer);
  }
  return layers;
}

Vectorisation vectorisation_from(detail::FieldReader& r) {
  const std::string text = r.string_or("vectorisation", "flatten");
  if (text == "flatten") return Vectorisation::kFlatten;
  if (text == "global_average") return Vectorisation::kGlobalAverage;
  if (r.ok())
    r.fail_field("vectorisation", fmt::format("expected flatten or global_average, found \"{}\"", text));
  return Vectorisation::kFlatten;
}

}  // namespace

// --- BackboneSpec ---------------------------------------------------------------------------

BackboneSpec::OutputShape BackboneSpec::output_shape() const {
  const TensorShape out = lower(*this).output();
  return {out.channels, out.height, out.width};
}

std::int64_t NetworkDescription::branch_vector_size() const {
  Vectorisation v = Vectorisation::kFlatten;
  if (const FcHead* f = fc()) v = f->vectorisation;
  if (const PoseRegressorHead* p = pose_regressor()) v = p->vectorisation;
  const BackboneSpec::OutputShape out = backbone.output_shape();
  const std::int64_t c = out.channels;
  if (v == Vectorisation::kGlobalAverage) return c;
  return c * out.height * out.width;
}

std::int64_t NetworkDescription::output_size() const {
  if (const NetVladHead* n = netvlad()) {
    return n->output_dim > 0 ? n->output_dim : std::int64_t{n->clusters} * n->dim;
  }
  if (const FcHead* f = fc()) return f->layers.empty() ? branch_vector_size() : f->layers.back().out_features;
  return kPoseOutputs;
}

// --- Names ----------------------------------------------------------------------------------

std::string_view to_string(HeadKind kind) {
  switch (kind) {
    case HeadKind::kNetvlad:
      return "netvlad";
    case HeadKind::kFc:
      return "fc";
    case HeadKind::kFcnorm:
      return "fcnorm";
    case HeadKind::kPoseRegressor:
      return "pose_regressor";
  }
  return "?";
}

std::string_view to_string(Activation activation) {
  switch (activation) {
    case Activation::kNone:
      return "none";
    case Activation::kRelu:
      return "relu";
    case Activation::kLeakyRelu:
      return "leaky_relu";
    case Activation::kRelu6:
      return "relu6";
  }
  return "?";
}

std::string_view to_string(Vectorisation vectorisation) {
  return vectorisation == Vectorisation::kFlatten ? "flatten" : "global_average";
}

std::string_view to_string(StridedPadding padding) {
  return padding == StridedPadding::kTfSame ? "tf_same" : "symmetric";
}

// --- Validation -----------------------------------------------------------------------------

namespace {

platform::Status validate_vgg(const BackboneSpec& bb) {
  if (bb.blocks.empty() || bb.blocks.size() > kMaxBlocks) {
    return make_error("network.backbone.blocks: expected 1..{} blocks, found {}", kMaxBlocks,
                      bb.blocks.size());
  }
  for (std::size_t b = 0; b < bb.blocks.size(); ++b) {
    if (bb.blocks[b].convs < 1 || bb.blocks[b].convs > kMaxConvsPerBlock) {
      return make_error("network.backbone.blocks[{}].convs: expected 1..{}, found {}", b, kMaxConvsPerBlock,
                        bb.blocks[b].convs);
    }
    if (bb.blocks[b].channels < 1 || bb.blocks[b].channels > kMaxChannels) {
      return make_error("network.backbone.blocks[{}].channels: expected 1..{}, found {}", b, kMaxChannels,
                        bb.blocks[b].channels);
    }
  }
  return {};
}

platform::Status validate_mobilenetv2(const BackboneSpec& bb) {
  if (!bb.blocks.empty())
    return make_error("network.backbone.blocks: not expected for family \"mobilenetv2\"");
  if (!(bb.width_multiplier >= 0.1 && bb.width_multiplier <= 4.0)) {
    return make_error("network.backbone.width_multiplier: expected 0.1..4, found {}", bb.width_multiplier);
  }
  if (bb.depth < 1 || bb.depth > kMobileNetV2Blocks) {
    return make_error("network.backbone.depth: expected 1..{}, found {}", kMobileNetV2Blocks, bb.depth);
  }
  if (bb.final_conv && bb.depth != kMobileNetV2Blocks) {
    return make_error("network.backbone.final_conv: needs depth {} (all blocks), found depth {}",
                      kMobileNetV2Blocks, bb.depth);
  }
  return {};
}

platform::Status validate_head(const NetworkDescription& network) {
  const BackboneSpec& bb = network.backbone;
  const auto kind_mismatch = [&](std::string_view expected) {
    return make_error("network.head: head kind \"{}\" needs the \"{}\" parameters",
                      to_string(network.head_kind), expected);
  };
  switch (network.head_kind) {
    case HeadKind::kNetvlad: {
      const NetVladHead* n = network.netvlad();
      if (n == nullptr) return kind_mismatch("netvlad");
      if (n->clusters < 1 || n->clusters > kMaxClusters) {
        return make_error("network.netvlad.clusters: expected 1..{}, found {}", kMaxClusters, n->clusters);
      }
      if (n->dim != bb.output_channels()) {
        return make_error("network.netvlad.dim: expected {} (the backbone's output channels), found {}",
                          bb.output_channels(), n->dim);
      }
      if (n->output_dim < 0 || n->output_dim > kMaxFeatures) {
        return make_error("network.netvlad.output_dim: expected 0..{}, found {}", kMaxFeatures,
                          n->output_dim);
      }
      if (std::int64_t{n->output_dim} * n->clusters * n->dim > kMaxTensorElements) {
        return make_error("network.netvlad: projection [{}, {}] is too large", n->output_dim,
                          std::int64_t{n->clusters} * n->dim);
      }
      return {};
    }
    case HeadKind::kFc:
    case HeadKind::kFcnorm: {
      const FcHead* f = network.fc();
      if (f == nullptr) return kind_mismatch("fc");
      return validate_dense(f->layers, dense_input(network), "network.fc");
    }
    case HeadKind::kPoseRegressor: {
      const PoseRegressorHead* p = network.pose_regressor();
      if (p == nullptr) return kind_mismatch("pose_regressor");
      if (auto s = validate_dense(p->layers, dense_input(network), "network.pose_regressor"); !s) return s;
      if (p->layers.back().out_features != kPoseOutputs) {
        return make_error(
            "network.pose_regressor.layers[{}].out_features: expected {} (t(3) + q(4)), found {}",
            p->layers.size() - 1, kPoseOutputs, p->layers.back().out_features);
      }
      return {};
    }
  }
  return make_error("network.head: unknown head kind");
}

}  // namespace

platform::Status validate(const NetworkDescription& network) {
  const BackboneSpec& bb = network.backbone;
  if (!bb.is_vgg() && !bb.is_mobilenetv2()) {
    return make_error("network.backbone.family: expected \"vgg\" or \"mobilenetv2\", found \"{}\"",
                      bb.family);
  }
  if (bb.input_channels < 1 || bb.input_channels > kMaxChannels) {
    return make_error("network.backbone.input_channels: expected 1..{}, found {}", kMaxChannels,
                      bb.input_channels);
  }
  if (bb.input_height < 1 || bb.input_height > kMaxInputSize || bb.input_width < 1 ||
      bb.input_width > kMaxInputSize) {
    return make_error("network.backbone.input_height/input_width: expected 1..{}, found {}x{}", kMaxInputSize,
                      bb.input_width, bb.input_height);
  }
  if (auto s = bb.is_vgg() ? validate_vgg(bb) : validate_mobilenetv2(bb); !s) return s;
  for (const BackboneLayer& layer : lower(bb).layers) {
    if (layer.out.height < 1 || layer.out.width < 1) {
      return make_error("network.backbone: input {}x{} is too small: {} would be {}x{}", bb.input_width,
                        bb.input_height, layer.name, layer.out.width, layer.out.height);
    }
    if (layer.op == LayerOp::kConv && std::int64_t{layer.out.channels} * layer.patch() > kMaxTensorElements) {
      return make_error("network.backbone: {} is too large", layer.name);
    }
  }
  return validate_head(network);
}

// --- Tensors --------------------------------------------------------------------------------

std::vector<TensorSpec> expected_tensors(const NetworkDescription& network) {
  std::vector<TensorSpec> tensors;
  for (const BackboneLayer& l : lower(network.backbone).layers) {
    if (l.op != LayerOp::kConv) continue;
    tensors.push_back({l.name + ".weight", {l.out.channels, l.in.channels / l.groups, l.kernel, l.kernel}});
    tensors.push_back({l.name + ".bias", {l.out.channels}});
  }
  if (const NetVladHead* n = network.netvlad()) {
    tensors.push_back({"netvlad.assign.weight", {n->clusters, n->dim}});
    tensors.push_back({"netvlad.assign.bias", {n->clusters}});
    tensors.push_back({"netvlad.centroids", {n->clusters, n->dim}});
    if (n->output_dim > 0) {
      tensors.push_back({"projection.weight", {n->output_dim, std::int64_t{n->clusters} * n->dim}});
      tensors.push_back({"projection.bias", {n->output_dim}});
    }
    return tensors;
  }
  const std::vector<DenseLayer>* layers = nullptr;
  if (const FcHead* f = network.fc()) layers = &f->layers;
  if (const PoseRegressorHead* p = network.pose_regressor()) layers = &p->layers;
  if (layers == nullptr) return tensors;
  std::int64_t in = dense_input(network);
  const std::string_view prefix = dense_prefix(network);
  for (std::size_t i = 0; i < layers->size(); ++i) {
    const std::int64_t out = (*layers)[i].out_features;
    tensors.push_back({dense_name(prefix, i, "weight"), {out, in}});
    tensors.push_back({dense_name(prefix, i, "bias"), {out}});
    in = out;
  }
  return tensors;
}

std::vector<TorchName> torch_names(const NetworkDescription& network, TorchLayout layout) {
  std::vector<TorchName> result;
  const std::vector<TensorSpec> tensors = expected_tensors(network);
  // torchvision's make_layers emits, per conv, Conv2d then ReLU, and a MaxPool2d after each block;
  // so the index of conv (b, i) counts those modules. pytorch-NetVlad's encoder is the same list
  // cut before the last ReLU and pool, so indices agree.
  const std::string_view backbone_prefix = layout == TorchLayout::kTorchvision ? "features" : "encoder";
  std::vector<int> conv_index;
  int index = 0;
  const bool vgg = network.backbone.is_vgg();
  for (const VggBlock& block : network.backbone.blocks) {
    for (int i = 0; i < block.convs; ++i) {
      conv_index.push_back(index);
      index += 2;
    }
    index += 1;
  }
  std::size_t conv = 0;
  int dense = 0;
  for (const TensorSpec& t : tensors) {
    TorchName n{t.name, {}, t.shape};
    const bool is_weight = t.name.ends_with(".weight");
    const std::string_view suffix = is_weight ? "weight" : "bias";
    if (t.name.starts_with("backbone.") && !vgg) {
      n.torch_name = t.name;  // no public PyTorch checkpoint with folded batch norm: ours (tools/train)
      if (!is_weight) ++conv;
    } else if (t.name.starts_with("backbone.")) {
      n.torch_name = fmt::format("{}.{}.{}", backbone_prefix, conv_index[conv], suffix);
      if (!is_weight) ++conv;
    } else if (t.name == "netvlad.assign.weight") {
      n.torch_name = "pool.conv.weight";
      n.torch_shape = {t.shape[0], t.shape[1], 1, 1};
    } else if (t.name == "netvlad.assign.bias") {
      n.torch_name = "pool.conv.bias";  // absent in vladv1 checkpoints: import zeros
    } else if (t.name == "netvlad.centroids") {
      n.torch_name = "pool.centroids";
    } else if (t.name == "projection.weight") {
      n.torch_name = "WPCA.0.weight";
      n.torch_shape = {t.shape[0], t.shape[1], 1, 1};
    } else if (t.name == "projection.bias") {
      n.torch_name = "WPCA.0.bias";
    } else if (t.name.starts_with("fc.fc")) {
      // torchvision's classifier is Linear, ReLU, Dropout repeated: layer i sits at index 3 i.
      n.torch_name = fmt::format("classifier.{}.{}", 3 * dense, suffix);
      if (!is_weight) ++dense;
    } else {
      n.torch_name = t.name;
    }
    result.push_back(std::move(n));
  }
  return result;
}

// --- Presets --------------------------------------------------------------------------------

namespace {

// "mobilenetv2[-w<width>][-b<blocks>]" (the part before any "@<size>").
platform::Result<BackboneSpec> mobilenetv2_preset(std::string_view name, std::string_view base, int size) {
  BackboneSpec spec;
  spec.family = "mobilenetv2";
  spec.input_height = spec.input_width = size > 0 ? size : 224;
  const auto bad = [&] {
    return make_error(
        "backbone preset \"{}\": expected mobilenetv2, optionally with -w<width multiplier> (0.1..4) and "
        "-b<blocks kept> (1..{}), then @<input size>, e.g. mobilenetv2-w0.5-b14@160",
        name, kMobileNetV2Blocks);
  };
  std::string_view rest = base.substr(std::string_view("mobilenetv2").size());
  while (!rest.empty()) {
    if (rest.size() < 3 || rest[0] != '-') return bad();
    const char key = rest[1];
    const auto end = rest.find('-', 1);
    const std::string_view value = rest.substr(2, end == std::string_view::npos ? end : end - 2);
    rest = end == std::string_view::npos ? std::string_view{} : rest.substr(end);
    if (key == 'w') {
      const auto w = platform::parse_double(value);
      if (!w || !(*w >= 0.1 && *w <= 4.0)) return bad();
      spec.width_multiplier = *w;
    } else if (key == 'b') {
      const auto b = platform::parse_int64(value);
      if (!b || *b < 1 || *b > kMobileNetV2Blocks) return bad();
      spec.depth = static_cast<int>(*b);
    } else {
      return bad();
    }
  }
  return spec;
}

}  // namespace

platform::Result<BackboneSpec> backbone_preset(std::string_view name) {
  std::string_view base = name;
  int size = 0;
  if (const auto at = name.find('@'); at != std::string_view::npos) {
    base = name.substr(0, at);
    const auto parsed = platform::parse_int64(name.substr(at + 1));
    if (!parsed || *parsed < 1 || *parsed > kMaxInputSize) {
      return make_error("backbone preset \"{}\": expected an input size after '@'", name);
    }
    size = static_cast<int>(*parsed);
  }
  if (base.starts_with("mobilenetv2")) return mobilenetv2_preset(name, base, size);
  int divisor = 1;
  if (base != "vgg16") {
    constexpr std::string_view kNarrow = "vgg16-w1/";
    const auto parsed =
        base.starts_with(kNarrow) ? platform::parse_int64(base.substr(kNarrow.size())) : std::nullopt;
    if (!parsed || *parsed < 1 || 64 % *parsed != 0) {
      return make_error(
          "backbone preset \"{}\": expected vgg16 or vgg16-w1/<n> with n dividing 64, optionally "
          "followed by @<input size>",
          name);
    }
    divisor = static_cast<int>(*parsed);
  }
  BackboneSpec spec;
  const int d = divisor;
  spec.blocks = {{2, 64 / d}, {2, 128 / d}, {3, 256 / d}, {3, 512 / d}, {3, 512 / d}};
  // Narrow variants are for training on a CPU: half the resolution quarters the cost again, and
  // 112 still leaves conv5 a 7x7 map (NetVLAD has 49 local descriptors to aggregate).
  const int default_size = divisor == 1 ? 224 : 112;
  spec.input_height = spec.input_width = size > 0 ? size : default_size;
  return spec;
}

platform::Result<NetworkDescription> network_preset(std::string_view spec) {
  const auto colon = spec.find(':');
  if (colon == std::string_view::npos) {
    return make_error("network preset \"{}\": expected <head>:<backbone>, e.g. netvlad:vgg16", spec);
  }
  std::string_view head = spec.substr(0, colon);
  // "netvlad-p<N>": the projection to N dimensions instead of the default, 0 for none (the raw,
  // L2-normalised K*D vector): a pretrained backbone's VLAD needs no random projection, and the
  // projection is most of a MobileNetV2-NetVLAD file (docs/pretrained.md).
  std::optional<int> projection;
  if (constexpr std::string_view kProjected = "netvlad-p"; head.starts_with(kProjected)) {
    const auto parsed = platform::parse_int64(head.substr(kProjected.size()));
    if (!parsed || *parsed < 0 || *parsed > 65536) {
      return make_error(
          "network preset \"{}\": expected netvlad-p<projection size 0..65536>, e.g. netvlad-p0", spec);
    }
    projection = static_cast<int>(*parsed);
    head = "netvlad";
  }
  auto backbone = backbone_preset(spec.substr(colon + 1));
  if (!backbone) return backbone.error();
  NetworkDescription n;
  n.name = std::string(spec);
  n.backbone = std::move(*backbone);
  // Scale head widths with the backbone's width divisor so a narrow net is not dominated by FCs;
  // MobileNetV2's heads are sized as VGG16-w1/4's, its cost being of that order.
  const int divisor = n.backbone.is_vgg() ? 512 / n.backbone.output_channels() : 4;
  if (head == "netvlad") {
    n.head_kind = HeadKind::kNetvlad;
    n.backbone.relu_after_last_conv = false;  // pytorch-NetVlad: features[:-2]
    n.backbone.pool_after_last_block = false;  // (MobileNetV2's project convs are linear already)
    NetVladHead h;
    h.dim = n.backbone.output_channels();
    // MobileNetV2: the paper's 4096-d descriptor (or K*D if smaller), its projection being small.
    h.output_dim = n.backbone.is_vgg() ? 4096 / divisor : std::min(4096, h.clusters * h.dim);
    if (projection) h.output_dim = *projection;
    n.head = h;
  } else if (head == "fc" || head == "fcnorm") {
    n.head_kind = head == "fc" ? HeadKind::kFc : HeadKind::kFcnorm;
    FcHead h;
    h.layers = {{4096 / divisor, Activation::kRelu, 0.01F, 0.5F},
                {4096 / divisor, Activation::kRelu, 0.01F, 0.5F}};
    n.head = h;
  } else if (head == "pose_regressor") {
    n.head_kind = HeadKind::kPoseRegressor;
    PoseRegressorHead h;
    h.layers = {{std::max(1024 / divisor, 32), Activation::kLeakyRelu, 0.01F, 0.5F},
                {std::max(256 / divisor, 16), Activation::kLeakyRelu, 0.01F, 0.5F},
                {kPoseOutputs, Activation::kNone, 0.01F, 0.0F}};
    n.head = h;
  } else {
    return make_error("network preset \"{}\": unknown head \"{}\" (netvlad, fc, fcnorm, pose_regressor)",
                      spec, head);
  }
  if (auto s = validate(n); !s) return s.error();
  return n;
}

// --- JSON -----------------------------------------------------------------------------------

std::string to_json(const NetworkDescription& network) {
  const BackboneSpec& bb = network.backbone;
  json backbone = {{"family", bb.family},
                   {"input_channels", bb.input_channels},
                   {"input_height", bb.input_height},
                   {"input_width", bb.input_width}};
  if (bb.is_vgg()) {
    json blocks = json::array();
    for (const VggBlock& b : bb.blocks) blocks.push_back({{"convs", b.convs}, {"channels", b.channels}});
    backbone["blocks"] = std::move(blocks);
    backbone["relu_after_last_conv"] = bb.relu_after_last_conv;
    backbone["pool_after_last_block"] = bb.pool_after_last_block;
  } else {
    backbone["width_multiplier"] = bb.width_multiplier;
    backbone["depth"] = bb.depth;
    backbone["final_conv"] = bb.final_conv;
    backbone["padding"] = std::string(to_string(bb.padding));
  }
  json j = {
      {"name", network.name}, {"head", std::string(to_string(network.head_kind))}, {"backbone", backbone}};
  if (const NetVladHead* n = network.netvlad()) {
    j["netvlad"] = {{"clusters", n->clusters},
                    {"dim", n->dim},
                    {"normalize_input", n->normalize_input},
                    {"output_dim", n->output_dim}};
  }
  if (const FcHead* f = network.fc()) {
    j["fc"] = {{"vectorisation", std::string(to_string(f->vectorisation))},
               {"layers", dense_to_json(f->layers)}};
  }
  if (const PoseRegressorHead* p = network.pose_regressor()) {
    j["pose_regressor"] = {{"vectorisation", std::string(to_string(p->vectorisation))},
                           {"layers", dense_to_json(p->layers)}};
  }
  return detail::dump_json(j);
}

platform::Result<NetworkDescription> network_from_json(std::string_view text) {
  auto parsed = detail::parse_json(text, 8, "network");
  if (!parsed) return parsed.error();
  detail::FieldReader r(*parsed, "network");
  r.allow_only({"name", "head", "backbone", "netvlad", "fc", "pose_regressor"});
  NetworkDescription n;
  n.name = r.string_or("name", "");
  const std::string head = r.string("head");
  if (head == "netvlad") {
    n.head_kind = HeadKind::kNetvlad;
  } else if (head == "fc") {
    n.head_kind = HeadKind::kFc;
  } else if (head == "fcnorm") {
    n.head_kind = HeadKind::kFcnorm;
  } else if (head == "pose_regressor") {
    n.head_kind = HeadKind::kPoseRegressor;
  } else if (r.ok()) {
    r.fail_field("head", fmt::format("expected netvlad, fc, fcnorm or pose_regressor, found \"{}\"", head));
  }

  if (const json* bj = r.object("backbone")) {
    detail::FieldReader b(*bj, r.field_path("backbone"));
    BackboneSpec& bb = n.backbone;
    bb.family = b.string_or("family", "vgg");
    if (bb.family == "mobilenetv2") {
      b.allow_only({"family", "input_channels", "input_height", "input_width", "width_multiplier", "depth",
                    "final_conv", "padding"});
      bb.width_multiplier = b.number_or("width_multiplier", 1.0);
      bb.depth = static_cast<int>(b.integer("depth", 1, kMobileNetV2Blocks));
      bb.final_conv = b.boolean_or("final_conv", false);
      const std::string padding = b.string_or("padding", "tf_same");
      if (padding == "symmetric") {
        bb.padding = StridedPadding::kSymmetric;
      } else if (padding != "tf_same" && b.ok()) {
        b.fail_field("padding", fmt::format("expected tf_same or symmetric, found \"{}\"", padding));
      }
    } else if (bb.family == "vgg") {
      b.allow_only({"family", "input_channels", "input_height", "input_width", "blocks",
                    "relu_after_last_conv", "pool_after_last_block"});
    } else if (b.ok()) {
      b.fail_field("family", fmt::format("expected vgg or mobilenetv2, found \"{}\"", bb.family));
    }
    bb.input_channels = static_cast<int>(b.integer_or("input_channels", 3, 1, kMaxChannels));
    bb.input_height = static_cast<int>(b.integer("input_height", 1, kMaxInputSize));
    bb.input_width = static_cast<int>(b.integer("input_width", 1, kMaxInputSize));
    bb.relu_after_last_conv = b.boolean_or("relu_after_last_conv", true);
    bb.pool_after_last_block = b.boolean_or("pool_after_last_block", true);
    if (const json* blocks = bb.is_vgg() ? b.array("blocks") : nullptr) {
      for (std::size_t i = 0; i < blocks->size() && b.ok(); ++i) {
        detail::FieldReader k((*blocks)[i], fmt::format("{}[{}]", b.field_path("blocks"), i));
        k.allow_only({"convs", "channels"});
        VggBlock block;
        block.convs = static_cast<int>(k.integer("convs", 1, kMaxConvsPerBlock));
        block.channels = static_cast<int>(k.integer("channels", 1, kMaxChannels));
        b.absorb(k.status());
        bb.blocks.push_back(block);
      }
    }
    r.absorb(b.status());
  }

  // Exactly the parameter object matching the head kind: a stray one means the writer and reader
  // disagree about the network, which must not be resolved silently.
  const std::string_view wanted = n.head_kind == HeadKind::kNetvlad         ? "netvlad"
                                  : n.head_kind == HeadKind::kPoseRegressor ? "pose_regressor"
                                                                            : "fc";
  for (const std::string_view key : {"netvlad", "fc", "pose_regressor"}) {
    if (r.ok() && key != wanted && r.has(key)) {
      r.fail_field(key, fmt::format("not expected for head \"{}\"", head));
    }
  }
  if (r.ok()) {
    const json* hj = r.object(wanted);
    if (hj != nullptr) {
      detail::FieldReader h(*hj, r.field_path(wanted));
      if (n.head_kind == HeadKind::kNetvlad) {
        h.allow_only({"clusters", "dim", "normalize_input", "output_dim"});
        NetVladHead v;
        v.clusters = static_cast<int>(h.integer("clusters", 1, kMaxClusters));
        v.dim = static_cast<int>(h.integer("dim", 1, kMaxChannels));
        v.normalize_input = h.boolean_or("normalize_input", true);
        v.output_dim = static_cast<int>(h.integer("output_dim", 0, kMaxFeatures));
        n.head = v;
      } else if (n.head_kind == HeadKind::kPoseRegressor) {
        h.allow_only({"vectorisation", "layers"});
        PoseRegressorHead p;
        p.vectorisation = vectorisation_from(h);
        p.layers = dense_from_json(h, "layers");
        n.head = p;
      } else {
        h.allow_only({"vectorisation", "layers"});
        FcHead f;
        f.vectorisation = vectorisation_from(h);
        f.layers = dense_from_json(h, "layers");
        n.head = f;
      }
      r.absorb(h.status());
    }
  }
  if (auto s = r.status(); !s) return s.error();
  if (auto s = validate(n); !s) return s.error();
  return n;
}

}  // namespace retrace::models
