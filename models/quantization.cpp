#include "models/quantization.h"

#include <cmath>
#include <cstdlib>
#include <set>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "models/backbone_graph.h"
#include "models/json_util.h"
#include "models/model_file.h"

namespace retrace::models {

namespace {

using nlohmann::json;
using platform::make_error;

// The activation a head reads: the backbone's output (a trailing max-pool keeps its input's scale).
std::string backbone_output(const BackboneSpec& backbone) {
  const BackboneGraph graph = lower(backbone);
  return graph.quantized_source(static_cast<int>(graph.layers.size()) - 1);
}

// The dense layers of an fc / fcnorm / pose head, reading the backbone's (vectorised) output.
void add_dense_layers(const NetworkDescription& network, std::string_view prefix,
                      const std::vector<DenseLayer>& layers, std::vector<QuantizedLayer>& out) {
  std::string input = backbone_output(network.backbone);
  for (std::size_t i = 0; i < layers.size(); ++i) {
    const std::string name = fmt::format("{}.fc{}", prefix, i + 1);
    const bool last = i + 1 == layers.size();
    out.push_back({name + ".weight", name + ".bias", input, last ? "" : name, layers[i].out_features});
    input = name;
  }
}

}  // namespace

std::vector<QuantizedLayer> quantized_layers(const NetworkDescription& network) {
  std::vector<QuantizedLayer> layers;
  const BackboneGraph graph = lower(network.backbone);
  for (const BackboneLayer& l : graph.layers) {
    // A max-pool keeps the scale, so a conv after one reads the parameters of the pool's input.
    if (l.op == LayerOp::kConv)
      layers.push_back(
          {l.name + ".weight", l.name + ".bias", graph.quantized_source(l.input), l.name, l.out.channels});
  }
  const std::string input = graph.quantized_source(static_cast<int>(graph.layers.size()) - 1);
  if (const NetVladHead* n = network.netvlad()) {
    // The soft-assignment logits are dequantized from int32 for the fp32 softmax: no output tensor.
    layers.push_back({"netvlad.assign.weight", "netvlad.assign.bias",
                      n->normalize_input ? "netvlad.input" : input, "", n->clusters});
    if (n->output_dim > 0)
      layers.push_back({"projection.weight", "projection.bias", "netvlad.vlad", "", n->output_dim});
  } else if (const FcHead* f = network.fc()) {
    add_dense_layers(network, "fc", f->layers, layers);
  } else if (const PoseRegressorHead* p = network.pose_regressor()) {
    add_dense_layers(network, "regressor", p->layers, layers);
  }
  return layers;
}

std::vector<ActivationSpec> required_activations(const NetworkDescription& network) {
  std::vector<ActivationSpec> specs{{"input", false}};
  for (const BackboneLayer& l : lower(network.backbone).layers) {
    if (l.op == LayerOp::kMaxPool) continue;  // keeps its input's scale
    specs.push_back({l.name, l.activation == Activation::kRelu || l.activation == Activation::kRelu6});
  }
  const auto dense_outputs = [&](std::string_view prefix, const std::vector<DenseLayer>& layers) {
    for (std::size_t i = 0; i + 1 < layers.size(); ++i)
      specs.push_back({fmt::format("{}.fc{}", prefix, i + 1), layers[i].activation == Activation::kRelu});
  };
  if (const NetVladHead* n = network.netvlad()) {
    if (n->normalize_input) specs.push_back({"netvlad.input", false});
    if (n->output_dim > 0) specs.push_back({"netvlad.vlad", false});
  } else if (const FcHead* f = network.fc()) {
    dense_outputs("fc", f->layers);
  } else if (const PoseRegressorHead* p = network.pose_regressor()) {
    dense_outputs("regressor", p->layers);
  }
  return specs;
}

DType int8_dtype(std::string_view tensor_name) {
  if (tensor_name == "netvlad.centroids") return DType::kF32;
  if (tensor_name.ends_with(".bias")) return DType::kI32;
  return DType::kI8;
}

platform::Status validate(const QuantizationParams& params, const NetworkDescription& network) {
  if (params.weight_bits != 7 && params.weight_bits != 8)
    return make_error("quantization.weight_bits: expected 7 or 8, found {}", params.weight_bits);
  std::set<std::string> expected_activations;
  for (const ActivationSpec& spec : required_activations(network)) {
    expected_activations.insert(spec.name);
    const auto it = params.activations.find(spec.name);
    if (it == params.activations.end()) {
      return make_error(
          "quantization.activations: \"{}\" missing: the int8 {} network needs its scale and "
          "zero point",
          spec.name, to_string(network.head_kind));
    }
    const ActivationQuant& q = it->second;
    if (!(std::isfinite(q.scale) && q.scale > 0.0F)) {
      return make_error("quantization.activations.\"{}\".scale: expected a finite number > 0, found {}",
                        spec.name, q.scale);
    }
    if (spec.post_relu && !(q.is_unsigned && q.zero_point == 0)) {
      return make_error(
          "quantization.activations.\"{}\": a post-ReLU tensor must be U8 with zero point 0, "
          "found {} with zero point {}",
          spec.name, q.is_unsigned ? "U8" : "I8", q.zero_point);
    }
    if (q.zero_point < q.qmin() || q.zero_point > q.qmax()) {
      return make_error("quantization.activations.\"{}\".zero_point: expected {}..{} for {}, found {}",
                        spec.name, q.qmin(), q.qmax(), q.is_unsigned ? "U8" : "I8", q.zero_point);
    }
  }
  for (const auto& [name, q] : params.activations) {
    if (!expected_activations.contains(name)) {
      return make_error("quantization.activations: \"{}\" is not an activation of the int8 {} network", name,
                        to_string(network.head_kind));
    }
  }
  std::set<std::string> expected_weights;
  for (const QuantizedLayer& layer : quantized_layers(network)) {
    expected_weights.insert(layer.weight);
    const auto it = params.weights.find(layer.weight);
    if (it == params.weights.end()) {
      return make_error("quantization.weights: \"{}\" missing: expected {} per-channel scales", layer.weight,
                        layer.out_channels);
    }
    if (it->second.size() != static_cast<std::size_t>(layer.out_channels)) {
      return make_error("quantization.weights.\"{}\": expected {} per-channel scales, found {}", layer.weight,
                        layer.out_channels, it->second.size());
    }
    for (std::size_t c = 0; c < it->second.size(); ++c) {
      if (!(std::isfinite(it->second[c]) && it->second[c] > 0.0F)) {
        return make_error("quantization.weights.\"{}\"[{}]: expected a finite scale > 0, found {}",
                          layer.weight, c, it->second[c]);
      }
    }
  }
  for (const auto& [name, scales] : params.weights) {
    if (!expected_weights.contains(name))
      return make_error("quantization.weights: \"{}\" is not a quantized weight of the network", name);
  }
  return {};
}

platform::Status check_weight_range(std::string_view tensor, std::span<const std::int8_t> values,
                                    int weight_bits) {
  const int limit = weight_max(weight_bits);
  for (std::size_t i = 0; i < values.size(); ++i) {
    if (std::abs(static_cast<int>(values[i])) > limit) {
      return make_error("tensor \"{}\"[{}]: {} is outside [-{}, {}], the range of the file's {} weight bits",
                        tensor, i, static_cast<int>(values[i]), limit, limit, weight_bits);
    }
  }
  return {};
}

std::string to_json(const QuantizationParams& params) {
  json activations = json::object();
  for (const auto& [name, q] : params.activations) {
    activations[name] = {{"dtype", q.is_unsigned ? "U8" : "I8"},
                         {"scale", detail::float_for_json(q.scale)},
                         {"zero_point", q.zero_point}};
  }
  json weights = json::object();
  for (const auto& [name, scales] : params.weights) {
    json a = json::array();
    for (const float s : scales) a.push_back(detail::float_for_json(s));
    weights[name] = std::move(a);
  }
  const CalibrationInfo& c = params.calibration;
  const json calibration = {{"method", c.method},
                            {"percentile", c.percentile},
                            {"frames", c.frames},
                            {"sources", c.sources},
                            {"bias_correction", c.bias_correction}};
  return detail::dump_json({{"scheme", std::string(kQuantizationScheme)},
                            {"weight_bits", params.weight_bits},
                            {"calibration", calibration},
                            {"activations", std::move(activations)},
                            {"weights", std::move(weights)}});
}

platform::Result<QuantizationParams> quantization_from_json(std::string_view text,
                                                            const NetworkDescription& network) {
  auto parsed = detail::parse_json(text, 4, "quantization");
  if (!parsed) return parsed.error();
  if (!parsed->is_object()) return make_error("quantization: expected a JSON object");
  detail::FieldReader r(*parsed, "quantization");
  r.allow_only({"scheme", "weight_bits", "calibration", "activations", "weights"});
  if (const std::string scheme = r.string("scheme"); r.ok() && scheme != kQuantizationScheme) {
    r.fail_field("scheme", fmt::format("expected \"{}\", found \"{}\"", kQuantizationScheme, scheme));
  }
  QuantizationParams params;
  if (parsed->contains("weight_bits")) params.weight_bits = static_cast<int>(r.integer("weight_bits", 7, 8));
  if (const json* c = r.object("calibration")) {
    detail::FieldReader cr(*c, "quantization.calibration");
    cr.allow_only({"method", "percentile", "frames", "sources", "bias_correction"});
    params.calibration.method = cr.string("method");
    params.calibration.percentile = cr.number("percentile");
    params.calibration.frames = static_cast<int>(cr.integer("frames", 0, 1 << 30));
    // Files written before bias correction existed have none.
    params.calibration.bias_correction = cr.boolean_or("bias_correction", false);
    if (const json* s = cr.array("sources")) {
      for (std::size_t i = 0; i < s->size() && cr.ok(); ++i) {
        if (!(*s)[i].is_string()) {
          cr.fail_field(fmt::format("sources[{}]", i), "expected a string");
        } else {
          params.calibration.sources.push_back((*s)[i].get<std::string>());
        }
      }
    }
    r.absorb(cr.status());
  }
  if (const json* a = r.object("activations")) {
    for (const auto& item : a->items()) {
      if (!r.ok()) break;
      detail::FieldReader ar(item.value(), fmt::format("quantization.activations.\"{}\"", item.key()));
      if (!item.value().is_object()) {
        ar.fail("expected an object with dtype, scale and zero_point");
      } else {
        ar.allow_only({"dtype", "scale", "zero_point"});
        ActivationQuant q;
        const std::string dtype = ar.string("dtype");
        if (ar.ok() && dtype != "U8" && dtype != "I8")
          ar.fail_field("dtype", fmt::format("expected U8 or I8, found \"{}\"", dtype));
        q.is_unsigned = dtype == "U8";
        q.scale = static_cast<float>(ar.number("scale"));
        q.zero_point = static_cast<int>(ar.integer("zero_point", -128, 255));
        params.activations.emplace(item.key(), q);
      }
      r.absorb(ar.status());
    }
  }
  if (const json* w = r.object("weights")) {
    for (const auto& item : w->items()) {
      if (!r.ok()) break;
      if (!item.value().is_array()) {
        r.fail(fmt::format("weights.\"{}\": expected an array of per-channel scales", item.key()));
        break;
      }
      std::vector<float>& scales = params.weights[item.key()];
      for (std::size_t i = 0; i < item.value().size(); ++i) {
        if (!item.value()[i].is_number()) {
          r.fail(fmt::format("weights.\"{}\"[{}]: expected a number", item.key(), i));
          break;
        }
        scales.push_back(static_cast<float>(item.value()[i].get<double>()));
      }
    }
  }
  if (auto s = r.status(); !s) return s.error();
  if (auto s = validate(params, network); !s) return s.error();
  return params;
}

}  // namespace retrace::models
