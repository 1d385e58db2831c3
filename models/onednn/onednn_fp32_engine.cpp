#include "models/onednn/onednn_fp32_engine.h"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <functional>

#include <fmt/format.h>
#include <oneapi/dnnl/dnnl.hpp>

#include "models/backbone_graph.h"
#include "models/onednn/onednn_common.h"
#include "models/reference/ops.h"

namespace retrace::models::onednn {

namespace {

using dnnl::memory;
using platform::make_error;
using Tag = memory::format_tag;
using DataType = memory::data_type;
using detail::element_count;
using detail::Step;

// Where weights come from: a model file or a map in memory; the error names the tensor.
using WeightSource = std::function<platform::Result<std::vector<float>>(const std::string&)>;

float* data_of(const memory& m) { return static_cast<float*>(m.get_data_handle()); }

dnnl::primitive_attr activation_attr(Activation activation, float negative_slope) {
  dnnl::primitive_attr attr;
  if (activation == Activation::kNone) return attr;
  dnnl::post_ops ops;
  if (activation == Activation::kLeakyRelu) {
    // oneDNN's eltwise_relu with alpha is leaky ReLU (x < 0 -> alpha x).
    ops.append_eltwise(1.0F, dnnl::algorithm::eltwise_relu, negative_slope, 0.0F);
  } else {
    detail::append_activation(ops, activation, 6.0F);
  }
  attr.set_post_ops(ops);
  return attr;
}

class Fp32Engine final : public InferenceEngine {
 public:
  Fp32Engine(NetworkDescription network, int threads)
      : network_(std::move(network)), threads_(threads > 0 ? threads : omp_get_num_procs()) {}

  // Creates every primitive and memory; oneDNN errors escape as dnnl::error, caught by the caller.
  platform::Status build(const WeightSource& weights);

  const NetworkDescription& network() const override { return network_; }
  std::string describe() const override;
  platform::Result<std::vector<float>> encode(const FeatureMap& input) override;
  platform::Result<std::vector<float>> branch_vector(const FeatureMap& input) override;
  platform::Result<std::array<float, 7>> regress(const std::vector<float>& branch_a,
                                                 const std::vector<float>& branch_b) override;

 private:
  platform::Result<memory> load(const WeightSource& weights, const std::string& name, const memory::dims& dims,
                                Tag user_tag, const memory::desc& wanted);
  memory to_layout(std::vector<Step>& steps, const memory& current, const memory::desc& wanted);
  platform::Result<memory> add_conv(std::vector<Step>& steps, const memory& src, const memory::desc& src_md,
                                    const memory::desc& dst_md, const WeightSource& weights,
                                    const BackboneLayer& layer);
  memory add_pool(std::vector<Step>& steps, const memory& src, const BackboneLayer& layer);
  memory add_sum(std::vector<Step>& steps, const memory& a, const memory& b);
  platform::Status build_dense(const std::vector<DenseLayer>& layers, std::string_view prefix,
                               memory::dim in_features, const WeightSource& weights);

  void run(const std::vector<Step>& steps);
  platform::Status run_backbone(const FeatureMap& input);
  void vectorise_into(Vectorisation how, float* out) const;
  void netvlad_head(float* out);

  NetworkDescription network_;
  int threads_;
  dnnl::engine engine_{dnnl::engine::kind::cpu, 0};
  dnnl::stream stream_{engine_};
  detail::KernelLog kernels_;

  std::vector<Step> backbone_;
  memory input_;     // nchw view onto the caller's FeatureMap, re-pointed every call
  memory features_;  // backbone output, nchw (= CHW order)

  // NetVLAD: normalised local descriptors (nchw, D x N), assignment logits (nchw, K x N), the
  // aggregation V [K, D] and the projection's output.
  memory normalized_;
  std::vector<Step> assign_;
  memory logits_;
  std::vector<Step> aggregate_;
  memory vlad_;
  std::vector<float> centroids_;
  std::vector<float> mass_;  // sum_i a_ki per cluster
  std::vector<Step> projection_;
  memory projected_;

  // FC heads and the regressor: input [1, n] nc, the chain of inner products, its output.
  memory dense_in_;
  std::vector<Step> dense_;
  memory dense_out_;
};

platform::Result<memory> Fp32Engine::load(const WeightSource& weights, const std::string& name,
                                          const memory::dims& dims, Tag user_tag, const memory::desc& wanted) {
  auto values = weights(name);
  if (!values) return values.error();
  if (static_cast<memory::dim>(values->size()) != element_count(dims)) {
    return make_error("onednn-fp32: tensor \"{}\": expected {} values, found {}", name, element_count(dims),
                      values->size());
  }
  memory user({dims, DataType::f32, user_tag}, engine_, values->data());
  memory out(wanted, engine_);
  dnnl::reorder(user, out).execute(stream_, user, out);
  stream_.wait();
  return out;
}

memory Fp32Engine::to_layout(std::vector<Step>& steps, const memory& current, const memory::desc& wanted) {
  return detail::to_layout(engine_, steps, current, wanted, kernels_);
}

platform::Result<memory> Fp32Engine::add_conv(std::vector<Step>& steps, const memory& src,
                                              const memory::desc& src_md, const memory::desc& dst_md,
                                              const WeightSource& weights, const BackboneLayer& layer) {
  const memory::dim out_c = layer.out.channels;
  const detail::ConvWeights wd = detail::conv_weights(layer);
  const memory::desc w_any(wd.dims, DataType::f32, Tag::any);
  const memory::desc b_md({out_c}, DataType::f32, Tag::x);
  // Direct, not auto: oneDNN's Winograd would round differently from the reference.
  const dnnl::convolution_forward::desc desc(
      dnnl::prop_kind::forward_inference, dnnl::algorithm::convolution_direct, src_md, w_any, b_md, dst_md,
      detail::strides_of(layer), detail::padding_l(layer), detail::padding_r(layer));
  const dnnl::convolution_forward::primitive_desc pd(desc, activation_attr(layer.activation, 0.0F), engine_);
  kernels_.note(layer.depthwise() ? "dw conv" : "conv", pd.impl_info_str());
  const memory in = to_layout(steps, src, pd.src_desc());
  auto w = load(weights, layer.name + ".weight", wd.dims, wd.user_tag, pd.weights_desc());
  if (!w) return w.error();
  auto b = load(weights, layer.name + ".bias", {out_c}, Tag::x, b_md);
  if (!b) return b.error();
  memory dst(pd.dst_desc(), engine_);
  steps.push_back({dnnl::convolution_forward(pd),
                   {{DNNL_ARG_SRC, in}, {DNNL_ARG_WEIGHTS, *w}, {DNNL_ARG_BIAS, *b}, {DNNL_ARG_DST, dst}}});
  return dst;
}

memory Fp32Engine::add_pool(std::vector<Step>& steps, const memory& src, const BackboneLayer& layer) {
  // Without padding an odd last row/column is dropped, PyTorch's floor mode (the graph's shapes).
  const memory::desc dst_any(detail::dims_of(layer.out), DataType::f32, Tag::any);
  const memory::dim k = layer.kernel;
  const dnnl::pooling_forward::desc desc(dnnl::prop_kind::forward_inference, dnnl::algorithm::pooling_max,
                                         src.get_desc(), dst_any, {k, k}, detail::strides_of(layer), {0, 0},
                                         {0, 0});
  const dnnl::pooling_forward::primitive_desc pd(desc, engine_);
  kernels_.note("pool", pd.impl_info_str());
  memory dst(pd.dst_desc(), engine_);
  steps.push_back({dnnl::pooling_forward(pd), {{DNNL_ARG_SRC, src}, {DNNL_ARG_DST, dst}}});
  return dst;
}

memory Fp32Engine::add_sum(std::vector<Step>& steps, const memory& a, const memory& b) {
  // The shortcut add as a binary primitive in `a`'s layout; the residual is reordered only if its
  // producer chose another one.
  const memory rb = to_layout(steps, b, a.get_desc());
  const dnnl::binary::primitive_desc pd(
      dnnl::binary::desc(dnnl::algorithm::binary_add, a.get_desc(), rb.get_desc(),
                         memory::desc(a.get_desc().dims(), DataType::f32, Tag::any)),
      engine_);
  kernels_.note("add", pd.impl_info_str());
  memory dst(pd.dst_desc(), engine_);
  steps.push_back({dnnl::binary(pd), {{DNNL_ARG_SRC_0, a}, {DNNL_ARG_SRC_1, rb}, {DNNL_ARG_DST, dst}}});
  return dst;
}

platform::Status Fp32Engine::build_dense(const std::vector<DenseLayer>& layers, std::string_view prefix,
                                         memory::dim in_features, const WeightSource& weights) {
  memory current = dense_in_;
  memory::dim in = in_features;
  for (std::size_t i = 0; i < layers.size(); ++i) {
    const memory::dim out = layers[i].out_features;
    const std::string name = fmt::format("{}.fc{}", prefix, i + 1);
    const memory::desc w_any({out, in}, DataType::f32, Tag::any);
    const memory::desc b_md({out}, DataType::f32, Tag::x);
    const memory::desc dst_md({1, out}, DataType::f32, Tag::nc);
    const dnnl::inner_product_forward::desc desc(dnnl::prop_kind::forward_inference, current.get_desc(), w_any,
                                                 b_md, dst_md);
    const dnnl::inner_product_forward::primitive_desc pd(
        desc, activation_attr(layers[i].activation, layers[i].negative_slope), engine_);
    kernels_.note("ip", pd.impl_info_str());
    auto w = load(weights, name + ".weight", {out, in}, Tag::oi, pd.weights_desc());
    if (!w) return w.error();
    auto b = load(weights, name + ".bias", {out}, Tag::x, b_md);
    if (!b) return b.error();
    memory dst(pd.dst_desc(), engine_);
    dense_.push_back({dnnl::inner_product_forward(pd),
                      {{DNNL_ARG_SRC, current}, {DNNL_ARG_WEIGHTS, *w}, {DNNL_ARG_BIAS, *b}, {DNNL_ARG_DST, dst}}});
    current = dst;
    in = out;
  }
  dense_out_ = current;
  return {};
}

platform::Status Fp32Engine::build(const WeightSource& weights) {
  if (auto s = validate(network_); !s) return s.error();
  const BackboneSpec& bb = network_.backbone;
  input_ = memory({{1, bb.input_channels, bb.input_height, bb.input_width}, DataType::f32, Tag::nchw}, engine_,
                  DNNL_MEMORY_NONE);
  // The backbone's graph in its order, each layer's output kept as a memory of its own (oneDNN's
  // primitives run once per call, so buffers are not recycled: MobileNetV2 at 224x224 needs a few
  // MB).
  const BackboneGraph graph = lower(bb);
  if (graph.layers.empty()) return make_error("onednn-fp32: backbone family {} has no layers", bb.family);
  std::vector<memory> outputs(graph.layers.size());
  const auto output_of = [&](int index) {
    return index < 0 ? input_ : outputs[static_cast<std::size_t>(index)];
  };
  for (std::size_t i = 0; i < graph.layers.size(); ++i) {
    const BackboneLayer& l = graph.layers[i];
    const memory x = output_of(l.input);
    switch (l.op) {
      case LayerOp::kConv: {
        auto y = add_conv(backbone_, x, memory::desc(detail::dims_of(l.in), DataType::f32, Tag::any),
                          memory::desc(detail::dims_of(l.out), DataType::f32, Tag::any), weights, l);
        if (!y) return y.error();
        outputs[i] = *y;
        break;
      }
      case LayerOp::kMaxPool:
        outputs[i] = add_pool(backbone_, x, l);
        break;
      case LayerOp::kAdd:
        outputs[i] = add_sum(backbone_, x, output_of(l.residual));
        break;
    }
  }
  const TensorShape& features = graph.output();
  const memory::dim channels = features.channels;
  const memory::dim h = features.height;
  const memory::dim w = features.width;
  const memory::desc chw(detail::dims_of(features), DataType::f32, Tag::nchw);
  const memory x = outputs.back();
  features_ = to_layout(backbone_, x, chw);
  const memory::dim n = h * w;

  if (const NetVladHead* head = network_.netvlad()) {
    const memory::dim k = head->clusters;
    normalized_ = head->normalize_input ? memory(chw, engine_) : features_;
    const memory::desc logits_md({1, k, h, w}, DataType::f32, Tag::nchw);
    BackboneLayer assign;  // a 1x1 conv over the descriptors
    assign.name = "netvlad.assign";
    assign.in = features;
    assign.out = {static_cast<int>(k), features.height, features.width};
    assign.kernel = 1;
    assign.pad = {};
    auto logits = add_conv(assign_, normalized_, chw, logits_md, weights, assign);
    if (!logits) return logits.error();
    logits_ = *logits;
    // V = A X^T: A is the logits buffer as [K, N] after the in-place softmax, X^T is the
    // normalised [D, N] buffer read transposed through strides, so nothing is copied.
    const memory::desc a_md({k, n}, DataType::f32, Tag::ab);
    const memory::desc xt_md({n, channels}, DataType::f32, memory::dims{1, n});
    const memory::desc v_md({k, channels}, DataType::f32, Tag::ab);
    const dnnl::matmul::primitive_desc mm(dnnl::matmul::desc(a_md, xt_md, v_md), engine_);
    kernels_.note("matmul", mm.impl_info_str());
    vlad_ = memory(v_md, engine_);
    aggregate_.push_back({dnnl::matmul(mm),
                          {{DNNL_ARG_SRC, memory(a_md, engine_, logits_.get_data_handle())},
                           {DNNL_ARG_WEIGHTS, memory(xt_md, engine_, normalized_.get_data_handle())},
                           {DNNL_ARG_DST, vlad_}}});
    auto c = weights("netvlad.centroids");
    if (!c) return c.error();
    if (static_cast<memory::dim>(c->size()) != k * channels) {
      return make_error("onednn-fp32: tensor \"netvlad.centroids\": expected {} values, found {}", k * channels,
                        c->size());
    }
    centroids_ = std::move(*c);
    mass_.assign(static_cast<std::size_t>(k), 0.0F);
    if (head->output_dim > 0) {
      const memory::dim out = head->output_dim;
      const memory::desc src_md({1, k * channels}, DataType::f32, Tag::nc);
      const memory::desc w_any({out, k * channels}, DataType::f32, Tag::any);
      const memory::desc b_md({out}, DataType::f32, Tag::x);
      const memory::desc dst_md({1, out}, DataType::f32, Tag::nc);
      const dnnl::inner_product_forward::primitive_desc pd(
          dnnl::inner_product_forward::desc(dnnl::prop_kind::forward_inference, src_md, w_any, b_md, dst_md),
          engine_);
      kernels_.note("ip", pd.impl_info_str());
      auto pw = load(weights, "projection.weight", {out, k * channels}, Tag::oi, pd.weights_desc());
      if (!pw) return pw.error();
      auto pb = load(weights, "projection.bias", {out}, Tag::x, b_md);
      if (!pb) return pb.error();
      projected_ = memory(dst_md, engine_);
      projection_.push_back({dnnl::inner_product_forward(pd),
                             {{DNNL_ARG_SRC, memory(src_md, engine_, vlad_.get_data_handle())},
                              {DNNL_ARG_WEIGHTS, *pw},
                              {DNNL_ARG_BIAS, *pb},
                              {DNNL_ARG_DST, projected_}}});
    }
    return {};
  }
  const std::vector<DenseLayer>* layers = nullptr;
  Vectorisation how = Vectorisation::kFlatten;
  if (const FcHead* f = network_.fc()) {
    layers = &f->layers;
    how = f->vectorisation;
  }
  const PoseRegressorHead* pose = network_.pose_regressor();
  if (pose != nullptr) layers = &pose->layers;
  if (layers == nullptr) return make_error("onednn-fp32: head kind {} is not supported", to_string(network_.head_kind));
  const memory::dim branch = network_.branch_vector_size();
  const memory::dim in = pose != nullptr ? 2 * branch : branch;
  const memory::desc in_md({1, in}, DataType::f32, Tag::nc);
  // A flattened FC input is the backbone output itself (CHW order); anything else is computed
  // into a buffer of its own (channel means; the regressor's concatenated pair).
  dense_in_ = pose == nullptr && how == Vectorisation::kFlatten
                  ? memory(in_md, engine_, features_.get_data_handle())
                  : memory(in_md, engine_);
  return build_dense(*layers, pose != nullptr ? "regressor" : "fc", in, weights);
}

std::string Fp32Engine::describe() const {
  return fmt::format("onednn-fp32 ({} threads{})", threads_, kernels_.text());
}

void Fp32Engine::run(const std::vector<Step>& steps) { detail::run(stream_, steps); }

platform::Status Fp32Engine::run_backbone(const FeatureMap& input) {
  if (auto s = models::check_input(kFp32Kind, network_, input); !s) return s;
  // OpenMP's thread count is per calling thread, so it is set on every call, not once.
  omp_set_num_threads(threads_);
  // oneDNN only reads the source; the handle is non-const in its API.
  input_.set_data_handle(const_cast<float*>(input.data.data()));
  run(backbone_);
  return {};
}

void Fp32Engine::vectorise_into(Vectorisation how, float* out) const {
  const memory::dims dims = features_.get_desc().dims();
  const memory::dim plane = dims[2] * dims[3];
  const float* f = data_of(features_);
  if (how == Vectorisation::kFlatten) {
    std::memcpy(out, f, sizeof(float) * static_cast<std::size_t>(dims[1] * plane));
    return;
  }
  for (memory::dim c = 0; c < dims[1]; ++c) {
    double sum = 0.0;  // double, as the reference, so long planes do not lose the mean's low bits
    for (memory::dim i = 0; i < plane; ++i) sum += f[c * plane + i];
    out[c] = static_cast<float>(sum / static_cast<double>(plane));
  }
}

void Fp32Engine::netvlad_head(float* out) {
  const NetVladHead& head = *network_.netvlad();
  const memory::dims dims = features_.get_desc().dims();
  const memory::dim d = dims[1];
  const memory::dim n = dims[2] * dims[3];
  const memory::dim k = head.clusters;
  if (head.normalize_input) {
    const float* f = data_of(features_);
    float* x = data_of(normalized_);
    for (memory::dim i = 0; i < n; ++i) {
      double sum = 0.0;
      for (memory::dim c = 0; c < d; ++c) sum += static_cast<double>(f[c * n + i]) * f[c * n + i];
      const float inv = 1.0F / std::max(static_cast<float>(std::sqrt(sum)), reference::kNormEpsilon);
      for (memory::dim c = 0; c < d; ++c) x[c * n + i] = f[c * n + i] * inv;
    }
  }
  run(assign_);
  // Softmax over the K logits of each location, column by column of the [K, N] buffer.
  float* a = data_of(logits_);
  for (memory::dim i = 0; i < n; ++i) {
    float max = a[i];
    for (memory::dim c = 1; c < k; ++c) max = std::max(max, a[c * n + i]);
    double sum = 0.0;
    for (memory::dim c = 0; c < k; ++c) {
      a[c * n + i] = std::exp(a[c * n + i] - max);
      sum += a[c * n + i];
    }
    const auto inv = static_cast<float>(1.0 / sum);
    for (memory::dim c = 0; c < k; ++c) a[c * n + i] *= inv;
  }
  run(aggregate_);
  // V(k, :) -= (sum_i a_ki) c_k, then intra-normalisation and the global L2, as the reference.
  float* v = data_of(vlad_);
  for (memory::dim c = 0; c < k; ++c) {
    double mass = 0.0;
    for (memory::dim i = 0; i < n; ++i) mass += a[c * n + i];
    mass_[static_cast<std::size_t>(c)] = static_cast<float>(mass);
  }
  detail::finish_vlad(std::span<float>(v, static_cast<std::size_t>(k * d)), mass_, centroids_, static_cast<int>(d));
  if (head.output_dim == 0) {
    std::copy(v, v + k * d, out);
    return;
  }
  run(projection_);
  const float* p = data_of(projected_);
  std::copy(p, p + head.output_dim, out);
  reference::l2_normalize(std::span<float>(out, static_cast<std::size_t>(head.output_dim)));
}

platform::Result<std::vector<float>> Fp32Engine::encode(const FeatureMap& input) {
  if (auto s = check_call(kFp32Kind, network_, EngineCall::kEncode); !s) return s.error();
  try {
    if (auto s = run_backbone(input); !s) return s.error();
    std::vector<float> out(static_cast<std::size_t>(network_.output_size()));
    if (network_.netvlad() != nullptr) {
      netvlad_head(out.data());
      return out;
    }
    const FcHead& fc = *network_.fc();
    if (fc.vectorisation == Vectorisation::kGlobalAverage)
      vectorise_into(fc.vectorisation, data_of(dense_in_));
    run(dense_);
    const float* y = data_of(dense_out_);
    std::copy(y, y + out.size(), out.begin());
    if (network_.head_kind == HeadKind::kFcnorm) reference::l2_normalize(out);
    return out;
  } catch (const dnnl::error& e) {
    return make_error("onednn-fp32: encode failed: {}", e.what());
  }
}

platform::Result<std::vector<float>> Fp32Engine::branch_vector(const FeatureMap& input) {
  if (auto s = check_call(kFp32Kind, network_, EngineCall::kBranchVector); !s) return s.error();
  const PoseRegressorHead* pose = network_.pose_regressor();
  try {
    if (auto s = run_backbone(input); !s) return s.error();
    std::vector<float> out(static_cast<std::size_t>(network_.branch_vector_size()));
    vectorise_into(pose->vectorisation, out.data());
    return out;
  } catch (const dnnl::error& e) {
    return make_error("onednn-fp32: branch_vector failed: {}", e.what());
  }
}

platform::Result<std::array<float, 7>> Fp32Engine::regress(const std::vector<float>& branch_a,
                                                           const std::vector<float>& branch_b) {
  if (auto s = check_branches(kFp32Kind, network_, branch_a, branch_b); !s) return s.error();
  const auto expected = static_cast<std::size_t>(network_.branch_vector_size());
  try {
    omp_set_num_threads(threads_);
    float* in = data_of(dense_in_);
    std::copy(branch_a.begin(), branch_a.end(), in);
    std::copy(branch_b.begin(), branch_b.end(), in + expected);
    run(dense_);
    std::array<float, 7> out{};
    const float* y = data_of(dense_out_);
    std::copy(y, y + out.size(), out.begin());
    return out;
  } catch (const dnnl::error& e) {
    return make_error("onednn-fp32: regress failed: {}", e.what());
  }
}

platform::Result<std::unique_ptr<InferenceEngine>> make(const NetworkDescription& network,
                                                        const WeightSource& weights, int threads) {
  try {
    auto engine = std::make_unique<Fp32Engine>(network, threads);
    if (auto s = engine->build(weights); !s) return s.error();
    return std::unique_ptr<InferenceEngine>(std::move(engine));
  } catch (const dnnl::error& e) {
    return make_error("onednn-fp32: cannot set up {}: {} (status {})", network.name, e.what(),
                      static_cast<int>(e.status));
  }
}

}  // namespace

platform::Result<std::unique_ptr<InferenceEngine>> make_fp32_engine(const ModelFile& model, int threads) {
  return make(model.network(), [&model](const std::string& name) { return model.read_f32(name); }, threads);
}

platform::Result<std::unique_ptr<InferenceEngine>> make_fp32_engine(
    const NetworkDescription& network, const std::map<std::string, std::vector<float>>& weights, int threads) {
  return make(
      network,
      [&weights](const std::string& name) -> platform::Result<std::vector<float>> {
        const auto it = weights.find(name);
        if (it == weights.end()) return make_error("onednn-fp32: tensor \"{}\" missing", name);
        return it->second;
      },
      threads);
}

}  // namespace retrace::models::onednn
