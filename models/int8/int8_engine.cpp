#include "models/int8/int8_engine.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Core>
#include <fmt/format.h>

#include "models/reference/ops.h"

namespace retrace::models::int8 {

namespace {

using platform::make_error;
// The name the engine checks (models/engine.h) give this engine in their messages.
constexpr std::string_view kName = "int8 engine";
using IntMatrix = Eigen::Matrix<std::int32_t, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using ConstIntMap = Eigen::Map<const IntMatrix>;
using IntMap = Eigen::Map<IntMatrix>;

// As the fp32 reference: im2col in bands of output rows to bound the column matrix.
constexpr std::size_t kIm2colBudget = std::size_t{1} << 22;

int clamp_to(int v, int lo, int hi) { return std::min(std::max(v, lo), hi); }

using Layer = Int8ReferenceEngine::Layer;

// acc = W (x - zp_in) + bias, exact in int32: |w| <= 127 and |x - zp| <= 255, so even VGG16's
// 4608-long conv5 patches stay below 2^28.
IntMatrix accumulate(const Layer& layer, const IntMatrix& centred) {
  IntMatrix acc = ConstIntMap(layer.weight.data(), layer.out, layer.in) * centred;
  for (int o = 0; o < layer.out; ++o) acc.row(o).array() += layer.bias[o];
  return acc;
}

QTensor conv3x3(const QTensor& in, const Layer& layer) {
  const int h = in.height;
  const int w = in.width;
  QTensor out{layer.out, h, w, layer.output, std::vector<std::int32_t>(static_cast<std::size_t>(layer.out) * h * w)};
  const int band_rows =
      std::clamp(static_cast<int>(kIm2colBudget / (static_cast<std::size_t>(layer.in) * std::max(w, 1))), 1, h);
  IntMatrix cols(layer.in, static_cast<Eigen::Index>(band_rows) * w);
  const int zp = in.q.zero_point;
  for (int y0 = 0; y0 < h; y0 += band_rows) {
    const int rows = std::min(band_rows, h - y0);
    const Eigen::Index n = static_cast<Eigen::Index>(rows) * w;
    cols.setZero();  // zero padding is a real 0, i.e. q = zero point: 0 once centred
    for (int c = 0; c < in.channels; ++c) {
      const std::int32_t* plane = in.data.data() + static_cast<std::size_t>(c) * h * w;
      for (int ky = 0; ky < 3; ++ky) {
        for (int kx = 0; kx < 3; ++kx) {
          std::int32_t* dst = cols.row(c * 9 + ky * 3 + kx).data();
          for (int y = 0; y < rows; ++y) {
            const int sy = y0 + y + ky - 1;
            if (sy < 0 || sy >= h) continue;
            for (int x = 0; x < w; ++x) {
              const int sx = x + kx - 1;
              if (sx >= 0 && sx < w) dst[y * w + x] = plane[static_cast<std::size_t>(sy) * w + sx] - zp;
            }
          }
        }
      }
    }
    const IntMatrix acc = accumulate(layer, cols.leftCols(n));
    for (int o = 0; o < layer.out; ++o) {
      std::int32_t* dst = out.data.data() + static_cast<std::size_t>(o) * h * w + static_cast<std::size_t>(y0) * w;
      for (Eigen::Index i = 0; i < n; ++i) dst[i] = requantize(acc(o, i), layer, o);
    }
  }
  return out;
}

// Max-pool on quantised values: the map q -> scale * (q - zp) is increasing, so the maximum is the
// same element and the scale is kept.
QTensor max_pool_2x2(const QTensor& in) {
  QTensor out{in.channels, in.height / 2, in.width / 2, in.q, {}};
  out.data.resize(static_cast<std::size_t>(out.channels) * out.height * out.width);
  for (int c = 0; c < in.channels; ++c) {
    const std::int32_t* p = in.data.data() + static_cast<std::size_t>(c) * in.height * in.width;
    for (int y = 0; y < out.height; ++y) {
      for (int x = 0; x < out.width; ++x) {
        const std::int32_t* r0 = p + static_cast<std::size_t>(2 * y) * in.width + 2 * x;
        const std::int32_t* r1 = r0 + in.width;
        out.data[(static_cast<std::size_t>(c) * out.height + y) * out.width + x] =
            std::max(std::max(r0[0], r0[1]), std::max(r1[0], r1[1]));
      }
    }
  }
  return out;
}

// Global average on quantised values, the scale kept (mean_quantised).
QTensor global_average(const QTensor& in) {
  QTensor out{in.channels, 1, 1, in.q, std::vector<std::int32_t>(static_cast<std::size_t>(in.channels))};
  const auto n = static_cast<std::int64_t>(in.height) * in.width;
  for (int c = 0; c < in.channels; ++c) out.data[c] = mean_quantised(in.data.data() + c * n, n, in.q);
  return out;
}

IntMatrix centred_column(const QTensor& x) {
  IntMatrix v(static_cast<Eigen::Index>(x.data.size()), 1);
  for (std::size_t i = 0; i < x.data.size(); ++i) v(static_cast<Eigen::Index>(i), 0) = x.data[i] - x.q.zero_point;
  return v;
}

// A dense layer on a vector: the requantised tensor, or (last layer) the dequantised floats.
QTensor dense_quantised(const QTensor& x, const Layer& layer) {
  const IntMatrix acc = accumulate(layer, centred_column(x));
  QTensor out{layer.out, 1, 1, layer.output, std::vector<std::int32_t>(static_cast<std::size_t>(layer.out))};
  for (int o = 0; o < layer.out; ++o) out.data[o] = requantize(acc(o, 0), layer, o);
  return out;
}

std::vector<float> dense_dequantised(const QTensor& x, const Layer& layer) {
  const IntMatrix acc = accumulate(layer, centred_column(x));
  std::vector<float> out(static_cast<std::size_t>(layer.out));
  for (int o = 0; o < layer.out; ++o) out[o] = dequantize_accumulator(acc(o, 0), layer, o);
  return out;
}

template <typename T>
std::vector<std::int32_t> widen(const std::vector<T>& v) {
  return {v.begin(), v.end()};
}

}  // namespace

// int32 accumulator of output channel o -> the output tensor's quantised value, activation fused:
// ReLU clamps at the zero point, leaky ReLU uses the multiplier scaled by the slope below zero.
int requantize(std::int32_t acc, const Int8ReferenceEngine::Layer& layer, int o) {
  const bool negative_side = acc < 0 && layer.activation == Activation::leaky_relu;
  const QuantizedMultiplier m = negative_side ? layer.negative_multiplier[o] : layer.multiplier[o];
  const int lo = layer.activation == Activation::relu ? std::max(layer.output.qmin(), layer.output.zero_point)
                                                      : layer.output.qmin();
  return clamp_to(layer.output.zero_point + multiply_by_quantized_multiplier(acc, m), lo, layer.output.qmax());
}

// The dequantised value of a last layer's accumulator, activation in fp32.
float dequantize_accumulator(std::int32_t acc, const Int8ReferenceEngine::Layer& layer, int o) {
  float v = static_cast<float>(acc) * (layer.input.scale * layer.weight_scales[o]);
  if (layer.activation == Activation::relu) v = std::max(v, 0.0F);
  if (layer.activation == Activation::leaky_relu && v < 0.0F) v *= layer.negative_slope;
  return v;
}

QTensor quantize_vector(std::span<const float> v, const ActivationQuant& q) {
  QTensor t{static_cast<int>(v.size()), 1, 1, q, std::vector<std::int32_t>(v.size())};
  for (std::size_t i = 0; i < v.size(); ++i) t.data[i] = quantize_value(v[i], q.scale, q.zero_point, q.qmin(), q.qmax());
  return t;
}

FeatureMap dequantize(const QTensor& t) {
  FeatureMap m(t.channels, t.height, t.width);
  for (std::size_t i = 0; i < t.data.size(); ++i)
    m.data[i] = t.q.scale * static_cast<float>(t.data[i] - t.q.zero_point);
  return m;
}

QTensor quantize(const FeatureMap& m, const ActivationQuant& q) {
  QTensor t = quantize_vector(m.data, q);
  t.channels = m.channels;
  t.height = m.height;
  t.width = m.width;
  return t;
}

Int8ReferenceEngine::Int8ReferenceEngine(NetworkDescription network, std::map<std::string, Layer> layers,
                                         QuantisationParams params, std::vector<float> centroids)
    : network_(std::move(network)),
      layers_(std::move(layers)),
      params_(std::move(params)),
      centroids_(std::move(centroids)) {}

platform::Result<Int8LayerPlan> plan_int8_layers(const ModelFile& model) {
  const NetworkDescription& network = model.network();
  if (!model.metadata().is_int8()) {
    return make_error("{}: int8 engine: this is an fp32 model (empty \"quantisation\"); quantise it with "
                      "`retrace quantize` first",
                      model.label());
  }
  auto params = quantisation_from_json(model.metadata().quantisation, network);
  if (!params) return make_error("{}: metadata \"quantisation\": {}", model.label(), params.message());

  // Activation, slope and output of every dense layer, by layer name.
  std::map<std::string, const DenseLayer*> dense;
  const auto note_dense = [&](std::string_view prefix, const std::vector<DenseLayer>& ls) {
    for (std::size_t i = 0; i < ls.size(); ++i) dense[fmt::format("{}.fc{}", prefix, i + 1)] = &ls[i];
  };
  if (const FcHead* f = network.fc()) note_dense("fc", f->layers);
  if (const PoseRegressorHead* p = network.pose_regressor()) note_dense("regressor", p->layers);

  Int8LayerPlan plan;
  for (const QuantisedLayer& spec : quantised_layers(network)) {
    Layer layer;
    layer.name = spec.weight.substr(0, spec.weight.size() - std::string_view(".weight").size());
    layer.out = spec.out_channels;
    layer.weight_scales = params->weights.at(spec.weight);
    layer.input = params->activations.at(spec.input);
    layer.requantised = !spec.output.empty();
    if (layer.requantised) layer.output = params->activations.at(spec.output);
    if (spec.weight.starts_with("backbone.")) {
      const bool last = spec.output == "backbone." + conv_layer_names(network.backbone).back();
      layer.activation = !last || network.backbone.relu_after_last_conv ? Activation::relu : Activation::none;
    } else if (const auto it = dense.find(layer.name); it != dense.end()) {
      layer.activation = it->second->activation;
      layer.negative_slope = it->second->negative_slope;
    }
    for (int o = 0; layer.requantised && o < layer.out; ++o) {
      // In double from the stored float scales, so every engine derives the same multipliers.
      const double m = static_cast<double>(layer.input.scale) * layer.weight_scales[o] / layer.output.scale;
      layer.multiplier.push_back(quantize_multiplier(m));
      layer.negative_multiplier.push_back(quantize_multiplier(m * layer.negative_slope));
    }
    plan.layers.emplace(layer.name, std::move(layer));
  }
  plan.params = std::move(*params);
  return plan;
}

platform::Result<Int8ReferenceEngine> Int8ReferenceEngine::create(const ModelFile& model) {
  auto plan = plan_int8_layers(model);
  if (!plan) return plan.error();
  for (auto& [name, layer] : plan->layers) {
    auto w = model.read_i8(name + ".weight");
    if (!w) return w.error();
    if (auto s = check_weight_range(name + ".weight", *w, plan->params.weight_bits); !s)
      return make_error("{}: {}", model.label(), s.message());
    auto b = model.read_i32(name + ".bias");
    if (!b) return b.error();
    layer.in = static_cast<int>(w->size() / static_cast<std::size_t>(layer.out));
    layer.weight = widen(*w);
    layer.bias = widen(*b);
  }
  std::vector<float> centroids;
  if (model.network().netvlad() != nullptr) {
    auto c = model.read_f32("netvlad.centroids");
    if (!c) return c.error();
    centroids = std::move(*c);
  }
  return Int8ReferenceEngine(model.network(), std::move(plan->layers), std::move(plan->params),
                             std::move(centroids));
}

void Int8ReferenceEngine::Trace::take(const std::string& name, QTensor& t) const {
  if (fp != nullptr) (*fp)[name] = dequantize(t);
  if (q != nullptr) (*q)[name] = t;
  if (feed == nullptr) return;
  if (const auto it = feed->find(name); it != feed->end()) t = it->second;
}

platform::Result<QTensor> Int8ReferenceEngine::run_backbone(const FeatureMap& input, const Trace& trace) const {
  if (auto s = check_input(kName, network_, input); !s) return s.error();
  const BackboneSpec& bb = network_.backbone;
  QTensor x = quantize(input, params_.activations.at("input"));
  trace.take("input", x);
  const std::vector<std::string> names = conv_layer_names(bb);
  std::size_t conv = 0;
  for (std::size_t b = 0; b < bb.blocks.size(); ++b) {
    for (int i = 0; i < bb.blocks[b].convs; ++i, ++conv) {
      const std::string name = "backbone." + names[conv];
      x = conv3x3(x, layer(name));
      trace.take(name, x);
    }
    if (b + 1 < bb.blocks.size() || bb.pool_after_last_block) {
      x = max_pool_2x2(x);
      trace.take(fmt::format("backbone.pool{}", b + 1), x);
    }
  }
  return x;
}

std::vector<float> Int8ReferenceEngine::run_dense(QTensor x, std::string_view prefix,
                                                  const std::vector<DenseLayer>& layers,
                                                  const Trace& trace) const {
  for (std::size_t i = 0; i + 1 < layers.size(); ++i) {
    const std::string name = fmt::format("{}.fc{}", prefix, i + 1);
    x = dense_quantised(x, layer(name));
    trace.take(name, x);
  }
  const std::string last = fmt::format("{}.fc{}", prefix, layers.size());
  std::vector<float> y = dense_dequantised(x, layer(last));
  if (trace.fp != nullptr) (*trace.fp)[last] = FeatureMap::vector(y);
  return y;
}

platform::Result<std::vector<float>> Int8ReferenceEngine::encode(const FeatureMap& input,
                                                                 Intermediates* intermediates,
                                                                 QIntermediates* quantised,
                                                                 const QIntermediates* feed) const {
  if (auto s = check_call(kName, network_, EngineCall::encode); !s) return s.error();
  const Trace trace{intermediates, quantised, feed};
  auto x = run_backbone(input, trace);
  if (!x) return x.error();
  std::vector<float> out;
  if (const NetVladHead* h = network_.netvlad()) {
    const int d = x->channels;
    const auto n = static_cast<Eigen::Index>(x->height) * x->width;
    FeatureMap features = dequantize(*x);
    QTensor assign_input = *x;
    if (h->normalize_input) {
      for (Eigen::Index i = 0; i < n; ++i) {
        double sum = 0.0;
        for (int c = 0; c < d; ++c) sum += static_cast<double>(features.data[c * n + i]) * features.data[c * n + i];
        const float inv = 1.0F / std::max(static_cast<float>(std::sqrt(sum)), reference::kNormEpsilon);
        for (int c = 0; c < d; ++c) features.data[c * n + i] *= inv;
      }
      assign_input = quantize(features, params_.activations.at("netvlad.input"));
      const Trace assign_trace{nullptr, quantised, feed};  // int8 only, as before: no fp32 tensor of this name
      assign_trace.take("netvlad.input", assign_input);
    }
    // Soft assignment: int8 1x1 conv to int32 logits, dequantised, softmax over k in fp32.
    const Layer& assign = layer("netvlad.assign");
    IntMatrix centred(d, n);
    for (int c = 0; c < d; ++c)
      for (Eigen::Index i = 0; i < n; ++i) centred(c, i) = assign_input.data[c * n + i] - assign_input.q.zero_point;
    const IntMatrix logits = accumulate(assign, centred);
    Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> a(h->clusters, n);
    std::vector<float> column(static_cast<std::size_t>(h->clusters));
    for (Eigen::Index i = 0; i < n; ++i) {
      for (int k = 0; k < h->clusters; ++k) column[k] = dequantize_accumulator(logits(k, i), assign, k);
      reference::softmax(column);
      for (int k = 0; k < h->clusters; ++k) a(k, i) = column[k];
    }
    if (intermediates != nullptr) {
      FeatureMap sa(h->clusters, x->height, x->width);
      std::copy(a.data(), a.data() + a.size(), sa.data.begin());
      (*intermediates)["netvlad.soft_assign"] = std::move(sa);
    }
    // Aggregation and normalisations in fp32 on the (normalised) dequantised features.
    const Eigen::Map<const Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>> xf(
        features.data.data(), d, n);
    Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> v = a * xf.transpose();
    for (int k = 0; k < h->clusters; ++k) {
      const float mass = a.row(k).sum();
      for (int j = 0; j < d; ++j) v(k, j) -= mass * centroids_[static_cast<std::size_t>(k) * d + j];
    }
    out.assign(v.data(), v.data() + v.size());
    for (int k = 0; k < h->clusters; ++k)
      reference::l2_normalize(std::span<float>(out).subspan(static_cast<std::size_t>(k) * d, d));
    reference::l2_normalize(out);
    if (intermediates != nullptr) (*intermediates)["netvlad.vlad"] = FeatureMap::vector(out);
    if (h->output_dim > 0) {
      QTensor qv = quantize_vector(out, params_.activations.at("netvlad.vlad"));
      const Trace vlad_trace{nullptr, quantised, feed};  // the fp32 "netvlad.vlad" is the unquantised vector
      vlad_trace.take("netvlad.vlad", qv);
      out = dense_dequantised(qv, layer("projection"));
      if (intermediates != nullptr) (*intermediates)["projection"] = FeatureMap::vector(out);
      reference::l2_normalize(out);
    }
  } else if (const FcHead* f = network_.fc()) {
    QTensor v = f->vectorisation == Vectorisation::flatten ? *x : global_average(*x);
    out = run_dense(std::move(v), "fc", f->layers, trace);
    if (network_.head_kind == HeadKind::fcnorm) reference::l2_normalize(out);
  }
  if (intermediates != nullptr) (*intermediates)["descriptor"] = FeatureMap::vector(out);
  return out;
}

platform::Result<std::vector<float>> Int8ReferenceEngine::branch_vector(const FeatureMap& input,
                                                                        Intermediates* intermediates,
                                                                        QIntermediates* quantised,
                                                                        const QIntermediates* feed) const {
  if (auto s = check_call(kName, network_, EngineCall::branch_vector); !s) return s.error();
  const PoseRegressorHead* p = network_.pose_regressor();
  auto x = run_backbone(input, {intermediates, quantised, feed});
  if (!x) return x.error();
  return dequantize(p->vectorisation == Vectorisation::flatten ? *x : global_average(*x)).data;
}

platform::Result<std::array<float, 7>> Int8ReferenceEngine::regress(const std::vector<float>& branch_a,
                                                                    const std::vector<float>& branch_b,
                                                                    Intermediates* intermediates,
                                                                    QIntermediates* quantised,
                                                                    const QIntermediates* feed) const {
  if (auto s = check_branches(kName, network_, branch_a, branch_b); !s) return s.error();
  const PoseRegressorHead* p = network_.pose_regressor();
  std::vector<float> joined = branch_a;
  joined.insert(joined.end(), branch_b.begin(), branch_b.end());
  // Both branches carry the backbone output's scale, so this re-quantisation is exact (and the
  // dequantised "regressor.input" is the joined vector itself).
  QTensor x = quantize_vector(joined, layer("regressor.fc1").input);
  const Trace trace{intermediates, quantised, feed};
  trace.take("regressor.input", x);
  const std::vector<float> y = run_dense(std::move(x), "regressor", p->layers, trace);
  std::array<float, 7> out{};
  std::copy(y.begin(), y.end(), out.begin());
  return out;
}

}  // namespace retrace::models::int8
