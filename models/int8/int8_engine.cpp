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

// A conv of any kernel, stride, zero padding and groups (models/backbone_graph.h): per group, an
// im2col of its input channels times its rows of the weight matrix, exact in int32 as accumulate().
// Integer sums do not depend on their order, so VGG's 3x3 convs give what they always gave.
QTensor conv(const QTensor& in, const Layer& layer) {
  const int h = in.height;
  const int w = in.width;
  const int k = layer.kernel;
  const int group_in = in.channels / layer.groups;
  const int group_out = layer.out / layer.groups;
  const int oh = (h + layer.pad.top + layer.pad.bottom - k) / layer.stride + 1;
  const int ow = (w + layer.pad.left + layer.pad.right - k) / layer.stride + 1;
  QTensor out{layer.out, oh, ow, layer.output,
              std::vector<std::int32_t>(static_cast<std::size_t>(layer.out) * oh * ow)};
  const int band_rows = std::clamp(
      static_cast<int>(kIm2colBudget / (static_cast<std::size_t>(layer.in) * std::max(ow, 1))), 1, oh);
  IntMatrix cols(layer.in, static_cast<Eigen::Index>(band_rows) * ow);
  const int zp = in.q.zero_point;
  for (int g = 0; g < layer.groups; ++g) {
    const ConstIntMap weight(layer.weight.data() + static_cast<std::size_t>(g) * group_out * layer.in,
                             group_out, layer.in);
    for (int y0 = 0; y0 < oh; y0 += band_rows) {
      const int rows = std::min(band_rows, oh - y0);
      const Eigen::Index n = static_cast<Eigen::Index>(rows) * ow;
      for (int c = 0; c < group_in; ++c) {
        const std::int32_t* plane = in.data.data() + static_cast<std::size_t>(g * group_in + c) * h * w;
        for (int ky = 0; ky < k; ++ky) {
          for (int kx = 0; kx < k; ++kx) {
            std::int32_t* dst = cols.row((c * k + ky) * k + kx).data();
            for (int y = 0; y < rows; ++y) {
              const int sy = (y0 + y) * layer.stride + ky - layer.pad.top;
              for (int x = 0; x < ow; ++x) {
                const int sx = x * layer.stride + kx - layer.pad.left;
                // Zero padding is a real 0, i.e. q = zero point: 0 once centred.
                const bool inside = sy >= 0 && sy < h && sx >= 0 && sx < w;
                dst[y * ow + x] = inside ? plane[static_cast<std::size_t>(sy) * w + sx] - zp : 0;
              }
            }
          }
        }
      }
      const IntMatrix acc = weight * cols.leftCols(n);
      for (int j = 0; j < group_out; ++j) {
        const int o = g * group_out + j;
        std::int32_t* dst =
            out.data.data() + static_cast<std::size_t>(o) * oh * ow + static_cast<std::size_t>(y0) * ow;
        for (Eigen::Index i = 0; i < n; ++i) dst[i] = requantize(acc(j, i) + layer.bias[o], layer, o);
      }
    }
  }
  return out;
}

// Max-pool on quantized values: the map q -> scale * (q - zp) is increasing, so the maximum is the
// same element and the scale is kept. `layer`'s kernel and stride, no padding, its output shape
// (floor: an odd last row or column is dropped).
QTensor max_pool(const QTensor& in, const BackboneLayer& layer) {
  const int k = layer.kernel;
  const int s = layer.stride;
  QTensor out{in.channels, layer.out.height, layer.out.width, in.q, {}};
  out.data.resize(static_cast<std::size_t>(out.channels) * out.height * out.width);
  for (int c = 0; c < in.channels; ++c) {
    const std::int32_t* p = in.data.data() + static_cast<std::size_t>(c) * in.height * in.width;
    for (int y = 0; y < out.height; ++y) {
      for (int x = 0; x < out.width; ++x) {
        std::int32_t m = p[static_cast<std::size_t>(y * s) * in.width + x * s];
        for (int ky = 0; ky < k; ++ky)
          for (int kx = 0; kx < k; ++kx)
            m = std::max(m, p[static_cast<std::size_t>(y * s + ky) * in.width + x * s + kx]);
        out.data[(static_cast<std::size_t>(c) * out.height + y) * out.width + x] = m;
      }
    }
  }
  return out;
}

// The residual add, element by element as fixed_point.h defines it.
QTensor add(const QTensor& a, const QTensor& b, const AddRequantization& r, const ActivationQuant& output) {
  QTensor out{a.channels, a.height, a.width, output, std::vector<std::int32_t>(a.data.size())};
  for (std::size_t i = 0; i < a.data.size(); ++i) out.data[i] = add_quantized(a.data[i], b.data[i], r);
  return out;
}

// Global average on quantized values, the scale kept (mean_quantized).
QTensor global_average(const QTensor& in) {
  QTensor out{in.channels, 1, 1, in.q, std::vector<std::int32_t>(static_cast<std::size_t>(in.channels))};
  const auto n = static_cast<std::int64_t>(in.height) * in.width;
  for (int c = 0; c < in.channels; ++c) out.data[c] = mean_quantized(in.data.data() + c * n, n, in.q);
  return out;
}

IntMatrix centred_column(const QTensor& x) {
  IntMatrix v(static_cast<Eigen::Index>(x.data.size()), 1);
  for (std::size_t i = 0; i < x.data.size(); ++i)
    v(static_cast<Eigen::Index>(i), 0) = x.data[i] - x.q.zero_point;
  return v;
}

// A dense layer on a vector: the requantized tensor, or (last layer) the dequantized floats.
QTensor dense_quantized(const QTensor& x, const Layer& layer) {
  const IntMatrix acc = accumulate(layer, centred_column(x));
  QTensor out{layer.out, 1, 1, layer.output, std::vector<std::int32_t>(static_cast<std::size_t>(layer.out))};
  for (int o = 0; o < layer.out; ++o) out.data[o] = requantize(acc(o, 0), layer, o);
  return out;
}

std::vector<float> dense_dequantized(const QTensor& x, const Layer& layer) {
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

// int32 accumulator of output channel o -> the output tensor's quantized value, activation fused:
// ReLU clamps at the zero point, ReLU6 also at the quantized 6 (TFLite's fused activation range),
// leaky ReLU uses the multiplier scaled by the slope below zero.
int requantize(std::int32_t acc, const Int8ReferenceEngine::Layer& layer, int o) {
  const bool negative_side = acc < 0 && layer.activation == Activation::kLeakyRelu;
  const QuantizedMultiplier m = negative_side ? layer.negative_multiplier[o] : layer.multiplier[o];
  const ActivationQuant& q = layer.output;
  const bool clamped_below = layer.activation == Activation::kRelu || layer.activation == Activation::kRelu6;
  const int lo = clamped_below ? std::max(q.qmin(), q.zero_point) : q.qmin();
  int hi = q.qmax();
  if (layer.activation == Activation::kRelu6) {
    // round(6 / scale) in double from the stored float scale, ties away from zero; at least 255 for
    // a calibrated range (max <= 6), so the clamp only bites for a range wider than the ReLU6's.
    const double six = std::round(6.0 / static_cast<double>(q.scale));
    hi = six < static_cast<double>(q.qmax() - q.zero_point) ? q.zero_point + static_cast<int>(six) : q.qmax();
  }
  return clamp_to(q.zero_point + multiply_by_quantized_multiplier(acc, m), lo, hi);
}

// The dequantized value of a last layer's accumulator, activation in fp32.
float dequantize_accumulator(std::int32_t acc, const Int8ReferenceEngine::Layer& layer, int o) {
  float v = static_cast<float>(acc) * (layer.input.scale * layer.weight_scales[o]);
  if (layer.activation == Activation::kRelu) v = std::max(v, 0.0F);
  if (layer.activation == Activation::kRelu6) v = std::min(std::max(v, 0.0F), 6.0F);
  if (layer.activation == Activation::kLeakyRelu && v < 0.0F) v *= layer.negative_slope;
  return v;
}

QTensor quantize_vector(std::span<const float> v, const ActivationQuant& q) {
  QTensor t{static_cast<int>(v.size()), 1, 1, q, std::vector<std::int32_t>(v.size())};
  for (std::size_t i = 0; i < v.size(); ++i)
    t.data[i] = quantize_value(v[i], q.scale, q.zero_point, q.qmin(), q.qmax());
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
                                         std::map<std::string, AddRequantization> adds,
                                         QuantizationParams params, std::vector<float> centroids)
    : network_(std::move(network)),
      graph_(lower(network_.backbone)),
      layers_(std::move(layers)),
      adds_(std::move(adds)),
      params_(std::move(params)),
      centroids_(std::move(centroids)) {}

platform::Result<Int8LayerPlan> plan_int8_layers(const ModelFile& model) {
  const NetworkDescription& network = model.network();
  if (!model.metadata().is_int8()) {
    return make_error(
        "{}: int8 engine: this is an fp32 model (empty \"quantization\"); quantize it with "
        "`retrace quantize` first",
        model.label());
  }
  auto params = quantization_from_json(model.metadata().quantization, network);
  if (!params) return make_error("{}: metadata \"quantization\": {}", model.label(), params.message());

  // Activation, slope and output of every dense layer, by layer name.
  std::map<std::string, const DenseLayer*> dense;
  const auto note_dense = [&](std::string_view prefix, const std::vector<DenseLayer>& ls) {
    for (std::size_t i = 0; i < ls.size(); ++i) dense[fmt::format("{}.fc{}", prefix, i + 1)] = &ls[i];
  };
  if (const FcHead* f = network.fc()) note_dense("fc", f->layers);
  if (const PoseRegressorHead* p = network.pose_regressor()) note_dense("regressor", p->layers);
  // Every conv's geometry and activation, by layer name.
  const BackboneGraph graph = lower(network.backbone);
  std::map<std::string, const BackboneLayer*> convs;
  for (const BackboneLayer& l : graph.layers) {
    if (l.op == LayerOp::kConv) convs[l.name] = &l;
  }
  // Each weight's [out, in] row length, from the shapes the network requires.
  std::map<std::string, std::int64_t> row_length;
  for (const TensorSpec& spec : expected_tensors(network)) {
    std::int64_t n = 1;
    for (std::size_t d = 1; d < spec.shape.size(); ++d) n *= spec.shape[d];
    row_length[spec.name] = n;
  }

  Int8LayerPlan plan;
  for (const QuantizedLayer& spec : quantized_layers(network)) {
    Layer layer;
    layer.name = spec.weight.substr(0, spec.weight.size() - std::string_view(".weight").size());
    layer.out = spec.out_channels;
    layer.in = static_cast<int>(row_length.at(spec.weight));
    layer.weight_scales = params->weights.at(spec.weight);
    layer.input = params->activations.at(spec.input);
    layer.requantized = !spec.output.empty();
    if (layer.requantized) layer.output = params->activations.at(spec.output);
    if (const auto c = convs.find(layer.name); c != convs.end()) {
      const BackboneLayer& l = *c->second;
      layer.activation = l.activation;
      layer.kernel = l.kernel;
      layer.stride = l.stride;
      layer.pad = l.pad;
      layer.groups = l.groups;
      layer.in = l.patch();
    } else {
      layer.kernel = 1;
      layer.pad = {};
      if (const auto it = dense.find(layer.name); it != dense.end()) {
        layer.activation = it->second->activation;
        layer.negative_slope = it->second->negative_slope;
      }
    }
    for (int o = 0; layer.requantized && o < layer.out; ++o) {
      // In double from the stored float scales, so every engine derives the same multipliers.
      const double m = static_cast<double>(layer.input.scale) * layer.weight_scales[o] / layer.output.scale;
      layer.multiplier.push_back(quantize_multiplier(m));
      layer.negative_multiplier.push_back(quantize_multiplier(m * layer.negative_slope));
    }
    plan.layers.emplace(layer.name, std::move(layer));
  }
  // Validated above: every add's operands and output have their parameters.
  for (std::size_t i = 0; i < graph.layers.size(); ++i) {
    const BackboneLayer& l = graph.layers[i];
    if (l.op != LayerOp::kAdd) continue;
    const ActivationQuant& a = params->activations.at(graph.quantized_source(l.input));
    const ActivationQuant& b = params->activations.at(graph.quantized_source(l.residual));
    const ActivationQuant& out = params->activations.at(l.name);
    plan.adds.emplace(l.name, add_requantization(a.scale, a.zero_point, b.scale, b.zero_point, out.scale,
                                                 out.zero_point, out.qmin(), out.qmax()));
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
    if (w->size() != static_cast<std::size_t>(layer.out) * static_cast<std::size_t>(layer.in)) {
      return make_error("{}: tensor \"{}.weight\": expected {} x {} values, found {}", model.label(), name,
                        layer.out, layer.in, w->size());
    }
    if (auto s = check_weight_range(name + ".weight", *w, plan->params.weight_bits); !s)
      return make_error("{}: {}", model.label(), s.message());
    auto b = model.read_i32(name + ".bias");
    if (!b) return b.error();
    layer.weight = widen(*w);
    layer.bias = widen(*b);
  }
  std::vector<float> centroids;
  if (model.network().netvlad() != nullptr) {
    auto c = model.read_f32("netvlad.centroids");
    if (!c) return c.error();
    centroids = std::move(*c);
  }
  return Int8ReferenceEngine(model.network(), std::move(plan->layers), std::move(plan->adds),
                             std::move(plan->params), std::move(centroids));
}

void Int8ReferenceEngine::Trace::take(const std::string& name, QTensor& t) const {
  if (fp != nullptr) (*fp)[name] = dequantize(t);
  if (q != nullptr) (*q)[name] = t;
  if (feed == nullptr) return;
  if (const auto it = feed->find(name); it != feed->end()) t = it->second;
}

platform::Result<QTensor> Int8ReferenceEngine::run_backbone(const FeatureMap& input,
                                                            const Trace& trace) const {
  if (auto s = check_input(kName, network_, input); !s) return s.error();
  QTensor x = quantize(input, params_.activations.at("input"));
  trace.take("input", x);
  // As the fp32 reference: an output lives until the last layer that reads it.
  const std::vector<int> last_reader = graph_.last_readers();
  std::vector<QTensor> outputs(graph_.layers.size());
  const auto output_of = [&](int index) -> const QTensor& { return index < 0 ? x : outputs[index]; };
  for (std::size_t i = 0; i < graph_.layers.size(); ++i) {
    const BackboneLayer& l = graph_.layers[i];
    switch (l.op) {
      case LayerOp::kConv:
        outputs[i] = conv(output_of(l.input), layer(l.name));
        break;
      case LayerOp::kMaxPool:
        outputs[i] = max_pool(output_of(l.input), l);
        break;
      case LayerOp::kAdd:
        outputs[i] =
            add(output_of(l.input), output_of(l.residual), adds_.at(l.name), params_.activations.at(l.name));
        break;
    }
    trace.take(l.name, outputs[i]);
    for (std::size_t j = 0; j < i; ++j) {
      if (last_reader[j] == static_cast<int>(i)) outputs[j] = QTensor();
    }
  }
  if (!outputs.empty()) x = std::move(outputs.back());
  return x;
}

std::vector<float> Int8ReferenceEngine::run_dense(QTensor x, std::string_view prefix,
                                                  const std::vector<DenseLayer>& layers,
                                                  const Trace& trace) const {
  for (std::size_t i = 0; i + 1 < layers.size(); ++i) {
    const std::string name = fmt::format("{}.fc{}", prefix, i + 1);
    x = dense_quantized(x, layer(name));
    trace.take(name, x);
  }
  const std::string last = fmt::format("{}.fc{}", prefix, layers.size());
  std::vector<float> y = dense_dequantized(x, layer(last));
  if (trace.fp != nullptr) (*trace.fp)[last] = FeatureMap::vector(y);
  return y;
}

platform::Result<std::vector<float>> Int8ReferenceEngine::encode(const FeatureMap& input,
                                                                 Intermediates* intermediates,
                                                                 QIntermediates* quantized,
                                                                 const QIntermediates* feed) const {
  if (auto s = check_call(kName, network_, EngineCall::kEncode); !s) return s.error();
  const Trace trace{intermediates, quantized, feed};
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
        for (int c = 0; c < d; ++c)
          sum += static_cast<double>(features.data[c * n + i]) * features.data[c * n + i];
        const float inv = 1.0F / std::max(static_cast<float>(std::sqrt(sum)), reference::kNormEpsilon);
        for (int c = 0; c < d; ++c) features.data[c * n + i] *= inv;
      }
      assign_input = quantize(features, params_.activations.at("netvlad.input"));
      // int8 only, as before: no fp32 tensor of this name.
      const Trace assign_trace{nullptr, quantized, feed};
      assign_trace.take("netvlad.input", assign_input);
    }
    // Soft assignment: int8 1x1 conv to int32 logits, dequantized, softmax over k in fp32.
    const Layer& assign = layer("netvlad.assign");
    IntMatrix centred(d, n);
    for (int c = 0; c < d; ++c)
      for (Eigen::Index i = 0; i < n; ++i)
        centred(c, i) = assign_input.data[c * n + i] - assign_input.q.zero_point;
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
    // Aggregation and normalisations in fp32 on the (normalised) dequantized features.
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
      const Trace vlad_trace{nullptr, quantized, feed};  // the fp32 "netvlad.vlad" is the unquantized vector
      vlad_trace.take("netvlad.vlad", qv);
      out = dense_dequantized(qv, layer("projection"));
      if (intermediates != nullptr) (*intermediates)["projection"] = FeatureMap::vector(out);
      reference::l2_normalize(out);
    }
  } else if (const FcHead* f = network_.fc()) {
    QTensor v = f->vectorisation == Vectorisation::kFlatten ? *x : global_average(*x);
    out = run_dense(std::move(v), "fc", f->layers, trace);
    if (network_.head_kind == HeadKind::kFcnorm) reference::l2_normalize(out);
  }
  if (intermediates != nullptr) (*intermediates)["descriptor"] = FeatureMap::vector(out);
  return out;
}

platform::Result<std::vector<float>> Int8ReferenceEngine::branch_vector(const FeatureMap& input,
                                                                        Intermediates* intermediates,
                                                                        QIntermediates* quantized,
                                                                        const QIntermediates* feed) const {
  if (auto s = check_call(kName, network_, EngineCall::kBranchVector); !s) return s.error();
  const PoseRegressorHead* p = network_.pose_regressor();
  auto x = run_backbone(input, {intermediates, quantized, feed});
  if (!x) return x.error();
  return dequantize(p->vectorisation == Vectorisation::kFlatten ? *x : global_average(*x)).data;
}

platform::Result<std::array<float, 7>> Int8ReferenceEngine::regress(const std::vector<float>& branch_a,
                                                                    const std::vector<float>& branch_b,
                                                                    Intermediates* intermediates,
                                                                    QIntermediates* quantized,
                                                                    const QIntermediates* feed) const {
  if (auto s = check_branches(kName, network_, branch_a, branch_b); !s) return s.error();
  const PoseRegressorHead* p = network_.pose_regressor();
  std::vector<float> joined = branch_a;
  joined.insert(joined.end(), branch_b.begin(), branch_b.end());
  // Both branches carry the backbone output's scale, so this re-quantization is exact (and the
  // dequantized "regressor.input" is the joined vector itself).
  QTensor x = quantize_vector(joined, layer("regressor.fc1").input);
  const Trace trace{intermediates, quantized, feed};
  trace.take("regressor.input", x);
  const std::vector<float> y = run_dense(std::move(x), "regressor", p->layers, trace);
  std::array<float, 7> out{};
  std::copy(y.begin(), y.end(), out.begin());
  return out;
}

}  // namespace retrace::models::int8
