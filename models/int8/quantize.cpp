#include "models/int8/quantize.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

#include <fmt/format.h>

#include "models/backbone_graph.h"
#include "models/int8/fixed_point.h"
#include "models/reference/ops.h"

namespace retrace::models::int8 {

using platform::make_error;

Calibrator::Calibrator(NetworkDescription network, CalibrationOptions options)
    : network_(std::move(network)), options_(options) {}

void Calibrator::add_values(const std::string& name, std::span<const float> values) {
  if (values.empty()) return;
  Stats& s = stats_[name];
  const auto [lo, hi] = std::minmax_element(values.begin(), values.end());
  s.min = s.seen ? std::min(s.min, *lo) : *lo;
  s.max = s.seen ? std::max(s.max, *hi) : *hi;
  s.seen = true;
  if (options_.method != RangeMethod::kPercentile) return;
  const std::size_t budget = std::max<std::size_t>(options_.samples_per_frame, 1);
  const std::size_t stride = (values.size() + budget - 1) / budget;
  for (std::size_t i = 0; i < values.size(); i += stride) s.samples.push_back(values[i]);
}

void Calibrator::observe(const Intermediates& intermediates) {
  // The fp32 reference records every backbone layer's output under its graph layer name, so each
  // conv (ReLU, ReLU6 or none) and each residual add is found by the name of its activation.
  const BackboneGraph graph = lower(network_.backbone);
  const std::string backbone_output = graph.layers.empty() ? "input" : graph.layers.back().name;
  for (const ActivationSpec& spec : required_activations(network_)) {
    if (spec.name == "netvlad.input") {
      // Not an fp32 intermediate: the backbone output (what NetVLAD reads, whichever layer ends the
      // backbone) L2-normalised per location, as NetVLAD does.
      const auto it = intermediates.find(backbone_output);
      if (it == intermediates.end()) continue;
      const FeatureMap& f = it->second;
      std::vector<float> normalised(f.data.size());
      const std::size_t n = f.plane();
      std::vector<float> column(static_cast<std::size_t>(f.channels));
      for (std::size_t i = 0; i < n; ++i) {
        for (int c = 0; c < f.channels; ++c) column[c] = f.data[c * n + i];
        reference::l2_normalize(column);
        for (int c = 0; c < f.channels; ++c) normalised[c * n + i] = column[c];
      }
      add_values(spec.name, normalised);
      FeatureMap map = f;
      map.data = std::move(normalised);
      add_channel_sums(spec.name, map);
      continue;
    }
    if (const auto it = intermediates.find(spec.name); it != intermediates.end())
      add_values(spec.name, it->second.data);
  }
  for (const auto& [name, map] : intermediates) add_channel_sums(name, map);
}

void Calibrator::add_channel_sums(const std::string& name, const FeatureMap& map) {
  ChannelSums& s = channel_sums_[name];
  const auto channels = static_cast<std::size_t>(map.channels);
  if (channels == 0) return;
  const std::size_t plane = map.data.size() / channels;
  if (s.sums.empty()) s.sums.assign(channels, 0.0);
  if (s.sums.size() != channels) return;  // a tensor whose shape changed between frames: no mean
  for (std::size_t c = 0; c < channels; ++c) {
    double sum = 0.0;
    for (std::size_t i = 0; i < plane; ++i) sum += map.data[c * plane + i];
    s.sums[c] += sum;
  }
  s.positions += static_cast<double>(plane);
}

std::map<std::string, std::vector<float>> Calibrator::channel_means() const {
  std::map<std::string, std::vector<float>> out;
  for (const auto& [name, s] : channel_sums_) {
    if (s.positions <= 0.0) continue;
    std::vector<float>& m = out[name];
    m.reserve(s.sums.size());
    for (const double sum : s.sums) m.push_back(static_cast<float>(sum / s.positions));
  }
  return out;
}

platform::Status Calibrator::add_frame(const reference::ReferenceEngine& engine, const FeatureMap& input) {
  Intermediates intermediates;
  if (network_.head_kind == HeadKind::kPoseRegressor) {
    auto v = engine.branch_vector(input, &intermediates);
    if (!v) return v.error();
    branches_.push_back(std::move(*v));
  } else {
    auto d = engine.encode(input, &intermediates);
    if (!d) return d.error();
  }
  observe(intermediates);
  ++frames_;
  return {};
}

platform::Status Calibrator::add_pairs(const reference::ReferenceEngine& engine) {
  // Consecutive calibration frames are nearby views, the kind of pair the regressor sees.
  for (std::size_t i = 0; i + 1 < branches_.size(); ++i) {
    Intermediates intermediates;
    auto y = engine.regress(branches_[i], branches_[i + 1], &intermediates);
    if (!y) return y.error();
    observe(intermediates);
  }
  return {};
}

platform::Result<std::map<std::string, TensorRange>> Calibrator::ranges() const {
  std::map<std::string, TensorRange> out;
  for (const ActivationSpec& spec : required_activations(network_)) {
    const auto it = stats_.find(spec.name);
    if (it == stats_.end() || !it->second.seen) {
      return make_error(
          "calibration: no values of \"{}\" observed ({} frames; a pose regressor needs at least 2)",
          spec.name, frames_);
    }
    const Stats& s = it->second;
    TensorRange r{s.min, s.max};
    if (options_.method == RangeMethod::kPercentile && options_.percentile < 100.0 && !s.samples.empty()) {
      std::vector<float> v = s.samples;
      const auto at = [&](double p) {
        const auto k = static_cast<std::size_t>(std::llround(p / 100.0 * static_cast<double>(v.size() - 1)));
        std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
        return v[k];
      };
      r = {at(100.0 - options_.percentile), at(options_.percentile)};
    }
    out.emplace(spec.name, r);
  }
  return out;
}

ActivationQuant activation_params(TensorRange range, bool post_relu) {
  const float lo = std::min(range.min, 0.0F);
  const float hi = std::max(range.max, 0.0F);
  ActivationQuant q;
  q.is_unsigned = post_relu;
  if (!(hi - lo > 0.0F) || !std::isfinite(hi - lo)) return q;  // an all-zero tensor: any scale is exact
  if (post_relu) {
    q.scale = hi / 255.0F;
    return q;
  }
  q.scale = (hi - lo) / 255.0F;
  q.zero_point = static_cast<int>(std::clamp<long>(std::lround(-128.0F - lo / q.scale), -128, 127));
  return q;
}

QuantizedWeights quantize_weights(std::span<const float> weights, int out_channels, int weight_bits) {
  const int limit = weight_max(weight_bits);
  QuantizedWeights q;
  const std::size_t row = weights.size() / static_cast<std::size_t>(out_channels);
  q.values.resize(weights.size());
  q.scales.resize(static_cast<std::size_t>(out_channels));
  for (int o = 0; o < out_channels; ++o) {
    const std::span<const float> w = weights.subspan(static_cast<std::size_t>(o) * row, row);
    float max_abs = 0.0F;
    for (const float v : w) max_abs = std::max(max_abs, std::fabs(v));
    const float scale = max_abs > 0.0F ? max_abs / static_cast<float>(limit) : 1.0F;
    q.scales[o] = scale;
    for (std::size_t i = 0; i < row; ++i)
      q.values[o * row + i] = static_cast<std::int8_t>(quantize_value(w[i], scale, 0, -limit, limit));
  }
  return q;
}

std::vector<std::int32_t> quantize_bias(std::span<const float> bias, float input_scale,
                                        std::span<const float> weight_scales) {
  std::vector<std::int32_t> out(bias.size());
  for (std::size_t o = 0; o < bias.size(); ++o) {
    const double v =
        std::round(static_cast<double>(bias[o]) / (static_cast<double>(input_scale) * weight_scales[o]));
    out[o] = static_cast<std::int32_t>(
        std::clamp(v, static_cast<double>(kInt32Min), static_cast<double>(kInt32Max)));
  }
  return out;
}

namespace {

// The fp32 tensor a layer reads, by its weight tensor's name, and how its weights map onto that
// tensor's channels (groups: a depthwise conv has one group per channel).
struct LayerInput {
  std::string tensor;
  int in_channels = 0;
  int groups = 1;
};

std::map<std::string, LayerInput> layer_inputs(const NetworkDescription& network) {
  std::map<std::string, LayerInput> out;
  const BackboneGraph graph = lower(network.backbone);
  const auto name_of = [&](int index) { return index < 0 ? std::string("input") : graph.layers[index].name; };
  for (const BackboneLayer& l : graph.layers) {
    if (l.op == LayerOp::kConv) out[l.name + ".weight"] = {name_of(l.input), l.in.channels, l.groups};
  }
  if (const NetVladHead* n = network.netvlad()) {
    const int d = graph.output().channels;
    const int last = static_cast<int>(graph.layers.size()) - 1;
    out["netvlad.assign.weight"] = {n->normalize_input ? "netvlad.input" : name_of(last), d, 1};
    if (n->output_dim > 0) out["projection.weight"] = {"netvlad.vlad", n->clusters * d, 1};
  }
  return out;
}

}  // namespace

std::map<std::string, std::vector<float>> corrected_biases(
    const NetworkDescription& network, const std::map<std::string, std::vector<float>>& weights,
    const std::map<std::string, std::vector<float>>& channel_means, int weight_bits) {
  std::map<std::string, std::vector<float>> out;
  const std::map<std::string, LayerInput> inputs = layer_inputs(network);
  for (const QuantizedLayer& layer : quantized_layers(network)) {
    const auto in = inputs.find(layer.weight);
    const auto w = weights.find(layer.weight);
    const auto b = weights.find(layer.bias);
    if (in == inputs.end() || w == weights.end() || b == weights.end()) continue;
    const auto mean = channel_means.find(in->second.tensor);
    const int channels = in->second.in_channels;
    const int groups = in->second.groups;
    if (mean == channel_means.end() || mean->second.size() != static_cast<std::size_t>(channels)) continue;
    const int out_channels = layer.out_channels;
    if (groups <= 0 || channels % groups != 0 || out_channels % groups != 0) continue;
    const std::size_t row = w->second.size() / static_cast<std::size_t>(out_channels);
    const auto per_group = static_cast<std::size_t>(channels / groups);
    if (row == 0 || row % per_group != 0 || b->second.size() != static_cast<std::size_t>(out_channels))
      continue;
    const std::size_t taps = row / per_group;  // kernel positions per input channel
    const QuantizedWeights q = quantize_weights(w->second, out_channels, weight_bits);
    std::vector<float> bias = b->second;
    for (int o = 0; o < out_channels; ++o) {
      const std::size_t first_channel = static_cast<std::size_t>(o / (out_channels / groups)) * per_group;
      double shift = 0.0;
      for (std::size_t i = 0; i < row; ++i) {
        const std::size_t k = static_cast<std::size_t>(o) * row + i;
        const double error = static_cast<double>(q.values[k]) * q.scales[o] - w->second[k];
        shift += error * mean->second[first_channel + i / taps];
      }
      bias[static_cast<std::size_t>(o)] -= static_cast<float>(shift);
    }
    out.emplace(layer.bias, std::move(bias));
  }
  return out;
}

namespace {

template <typename T>
TensorData tensor_of(std::string name, DType dtype, std::vector<std::int64_t> shape,
                     const std::vector<T>& values) {
  TensorData t{std::move(name), dtype, std::move(shape), std::vector<std::byte>(values.size() * sizeof(T))};
  if (!values.empty()) std::memcpy(t.bytes.data(), values.data(), t.bytes.size());
  return t;
}

}  // namespace

platform::Result<QuantizedModel> quantize_model(
    const ModelMetadata& metadata, const std::map<std::string, std::vector<float>>& weights,
    const std::map<std::string, TensorRange>& ranges, const CalibrationInfo& calibration, int weight_bits,
    const std::map<std::string, std::vector<float>>& channel_means) {
  const NetworkDescription& network = metadata.network;
  if (metadata.is_int8()) return make_error("quantize: the model is already int8");
  if (weight_bits != 7 && weight_bits != 8)
    return make_error("quantize: weight bits must be 7 or 8, not {}", weight_bits);
  QuantizationParams params;
  params.weight_bits = weight_bits;
  params.calibration = calibration;
  params.calibration.bias_correction = !channel_means.empty();
  const std::map<std::string, std::vector<float>> corrected =
      channel_means.empty() ? std::map<std::string, std::vector<float>>{}
                            : corrected_biases(network, weights, channel_means, weight_bits);
  for (const ActivationSpec& spec : required_activations(network)) {
    const auto it = ranges.find(spec.name);
    if (it == ranges.end())
      return make_error("quantize: no calibrated range for activation \"{}\"", spec.name);
    params.activations.emplace(spec.name, activation_params(it->second, spec.post_relu));
  }
  std::map<std::string, TensorData> by_name;
  for (const QuantizedLayer& layer : quantized_layers(network)) {
    const auto w = weights.find(layer.weight);
    const auto b = weights.find(layer.bias);
    if (w == weights.end() || b == weights.end()) {
      return make_error("quantize: tensor \"{}\" missing", w == weights.end() ? layer.weight : layer.bias);
    }
    QuantizedWeights q = quantize_weights(w->second, layer.out_channels, weight_bits);
    const float input_scale = params.activations.at(layer.input).scale;
    const auto c = corrected.find(layer.bias);
    const std::vector<float>& bias = c != corrected.end() ? c->second : b->second;
    by_name.emplace(layer.bias, tensor_of(layer.bias, DType::kI32, {layer.out_channels},
                                          quantize_bias(bias, input_scale, q.scales)));
    params.weights.emplace(layer.weight, q.scales);
    by_name.emplace(layer.weight, tensor_of(layer.weight, DType::kI8, {}, q.values));
  }
  QuantizedModel out;
  for (const TensorSpec& spec : expected_tensors(network)) {
    if (const auto it = by_name.find(spec.name); it != by_name.end()) {
      it->second.shape = spec.shape;
      out.tensors.push_back(std::move(it->second));
      continue;
    }
    const auto it = weights.find(spec.name);  // kept in fp32 (the NetVLAD centroids)
    if (it == weights.end()) return make_error("quantize: tensor \"{}\" missing", spec.name);
    out.tensors.push_back(TensorData::from_f32(spec.name, spec.shape, it->second));
  }
  if (auto s = validate(params, network); !s) return make_error("quantize: {}", s.message());
  out.metadata = metadata;
  out.metadata.quantization = to_json(params);
  return out;
}

platform::Result<QuantizedModel> quantize_model(
    const ModelFile& model, const std::map<std::string, TensorRange>& ranges,
    const CalibrationInfo& calibration, int weight_bits,
    const std::map<std::string, std::vector<float>>& channel_means) {
  std::map<std::string, std::vector<float>> weights;
  for (const TensorSpec& spec : expected_tensors(model.network())) {
    auto values = model.read_f32(spec.name);
    if (!values) return values.error();
    weights.emplace(spec.name, std::move(*values));
  }
  return quantize_model(model.metadata(), weights, ranges, calibration, weight_bits, channel_means);
}

}  // namespace retrace::models::int8
