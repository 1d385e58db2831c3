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
      continue;
    }
    if (const auto it = intermediates.find(spec.name); it != intermediates.end())
      add_values(spec.name, it->second.data);
  }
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

template <typename T>
TensorData tensor_of(std::string name, DType dtype, std::vector<std::int64_t> shape,
                     const std::vector<T>& values) {
  TensorData t{std::move(name), dtype, std::move(shape), std::vector<std::byte>(values.size() * sizeof(T))};
  if (!values.empty()) std::memcpy(t.bytes.data(), values.data(), t.bytes.size());
  return t;
}

}  // namespace

platform::Result<QuantizedModel> quantize_model(const ModelMetadata& metadata,
                                                const std::map<std::string, std::vector<float>>& weights,
                                                const std::map<std::string, TensorRange>& ranges,
                                                const CalibrationInfo& calibration, int weight_bits) {
  const NetworkDescription& network = metadata.network;
  if (metadata.is_int8()) return make_error("quantize: the model is already int8");
  if (weight_bits != 7 && weight_bits != 8)
    return make_error("quantize: weight bits must be 7 or 8, not {}", weight_bits);
  QuantizationParams params;
  params.weight_bits = weight_bits;
  params.calibration = calibration;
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
    by_name.emplace(layer.bias, tensor_of(layer.bias, DType::kI32, {layer.out_channels},
                                          quantize_bias(b->second, input_scale, q.scales)));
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

platform::Result<QuantizedModel> quantize_model(const ModelFile& model,
                                                const std::map<std::string, TensorRange>& ranges,
                                                const CalibrationInfo& calibration, int weight_bits) {
  std::map<std::string, std::vector<float>> weights;
  for (const TensorSpec& spec : expected_tensors(model.network())) {
    auto values = model.read_f32(spec.name);
    if (!values) return values.error();
    weights.emplace(spec.name, std::move(*values));
  }
  return quantize_model(model.metadata(), weights, ranges, calibration, weight_bits);
}

}  // namespace retrace::models::int8
