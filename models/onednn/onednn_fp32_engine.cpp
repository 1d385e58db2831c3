#include "models/onednn/onednn_fp32_engine.h"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <functional>

#include <fmt/format.h>
#include <oneapi/dnnl/dnnl.hpp>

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
  if (activation == Activation::none) return attr;
  // oneDNN's eltwise_relu with alpha is leaky ReLU (x < 0 -> alpha x); alpha 0 is plain ReLU.
  dnnl::post_ops ops;
  ops.append_eltwise(1.0F, dnnl::algorithm::eltwise_relu,
                     activation == Activation::leaky_relu ? negative_slope : 0.0F, 0.0F);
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
                                    const std::string& prefix, int kernel, bool relu);
  memory add_pool(std::vector<Step>& steps, const memory& src);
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
                                              const WeightSource& weights, const std::string& prefix, int kernel,
                                              bool relu) {
  const memory::dim in_c = src_md.dims()[1];
  const memory::dim out_c = dst_md.dims()[1];
  const memory::dim pad = kernel / 2;
  const memory::dims w_dims = {out_c, in_c, kernel, kernel};
  const memory::desc w_any(w_dims, DataType::f32, Tag::any);
  const memory::desc b_md({out_c}, DataType::f32, Tag::x);
  // Direct, not auto: oneDNN's Winograd would round differently from the reference.
  const dnnl::convolution_forward::desc desc(dnnl::prop_kind::forward_inference,
                                             dnnl::algorithm::convolution_direct, src_md, w_any, b_md, dst_md,
                                             {1, 1}, {pad, pad}, {pad, pad});
  const dnnl::convolution_forward::primitive_desc pd(
      desc, activation_attr(relu ? Activation::relu : Activation::none, 0.0F), engine_);
  kernels_.note("conv", pd.impl_info_str());
  const memory in = to_layout(steps, src, pd.src_desc());
  auto w = load(weights, prefix + ".weight", w_dims, Tag::oihw, pd.weights_desc());
  if (!w) return w.error();
  auto b = load(weights, prefix + ".bias", {out_c}, Tag::x, b_md);
  if (!b) return b.error();
  memory dst(pd.dst_desc(), engine_);
  steps.push_back({dnnl::convolution_forward(pd),
                   {{DNNL_ARG_SRC, in}, {DNNL_ARG_WEIGHTS, *w}, {DNNL_ARG_BIAS, *b}, {DNNL_ARG_DST, dst}}});
  return dst;
}

memory Fp32Engine::add_pool(std::vector<Step>& steps, const memory& src) {
  const memory::dims dims = src.get_desc().dims();
  // 2x2 stride 2 without padding drops an odd last row/column, PyTorch's floor mode.
  const memory::desc dst_any({dims[0], dims[1], dims[2] / 2, dims[3] / 2}, DataType::f32, Tag::any);
  const dnnl::pooling_forward::desc desc(dnnl::prop_kind::forward_inference, dnnl::algorithm::pooling_max,
                                         src.get_desc(), dst_any, {2, 2}, {2, 2}, {0, 0}, {0, 0});
  const dnnl::pooling_forward::primitive_desc pd(desc, engine_);
  kernels_.note("pool", pd.impl_info_str());
  memory dst(pd.dst_desc(), engine_);
  steps.push_back({dnnl::pooling_forward(pd), {{DNNL_ARG_SRC, src}, {DNNL_ARG_DST, dst}}});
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
  const std::vector<std::string> names = conv_layer_names(bb);
  memory x = input_;
  memory::dim channels = bb.input_channels;
  memory::dim h = bb.input_height;
  memory::dim w = bb.input_width;
  std::size_t conv = 0;
  for (std::size_t b = 0; b < bb.blocks.size(); ++b) {
    const bool last_block = b + 1 == bb.blocks.size();
    for (int i = 0; i < bb.blocks[b].convs; ++i, ++conv) {
      const bool last_conv = last_block && i + 1 == bb.blocks[b].convs;
      const memory::desc src_any({1, channels, h, w}, DataType::f32, Tag::any);
      channels = bb.blocks[b].channels;
      const memory::desc dst_any({1, channels, h, w}, DataType::f32, Tag::any);
      auto y = add_conv(backbone_, x, src_any, dst_any, weights, "backbone." + names[conv], 3,
                        !last_conv || bb.relu_after_last_conv);
      if (!y) return y.error();
      x = *y;
    }
    if (!last_block || bb.pool_after_last_block) {
      x = add_pool(backbone_, x);
      h /= 2;
      w /= 2;
    }
  }
  const memory::desc chw({1, channels, h, w}, DataType::f32, Tag::nchw);
  features_ = to_layout(backbone_, x, chw);
  const memory::dim n = h * w;

  if (const NetVladHead* head = network_.netvlad()) {
    const memory::dim k = head->clusters;
    normalized_ = head->normalize_input ? memory(chw, engine_) : features_;
    const memory::desc logits_md({1, k, h, w}, DataType::f32, Tag::nchw);
    auto logits = add_conv(assign_, normalized_, chw, logits_md, weights, "netvlad.assign", 1, false);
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
  Vectorisation how = Vectorisation::flatten;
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
  dense_in_ = pose == nullptr && how == Vectorisation::flatten ? memory(in_md, engine_, features_.get_data_handle())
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
  if (how == Vectorisation::flatten) {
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
  if (auto s = check_call(kFp32Kind, network_, EngineCall::encode); !s) return s.error();
  try {
    if (auto s = run_backbone(input); !s) return s.error();
    std::vector<float> out(static_cast<std::size_t>(network_.output_size()));
    if (network_.netvlad() != nullptr) {
      netvlad_head(out.data());
      return out;
    }
    const FcHead& fc = *network_.fc();
    if (fc.vectorisation == Vectorisation::global_average) vectorise_into(fc.vectorisation, data_of(dense_in_));
    run(dense_);
    const float* y = data_of(dense_out_);
    std::copy(y, y + out.size(), out.begin());
    if (network_.head_kind == HeadKind::fcnorm) reference::l2_normalize(out);
    return out;
  } catch (const dnnl::error& e) {
    return make_error("onednn-fp32: encode failed: {}", e.what());
  }
}

platform::Result<std::vector<float>> Fp32Engine::branch_vector(const FeatureMap& input) {
  if (auto s = check_call(kFp32Kind, network_, EngineCall::branch_vector); !s) return s.error();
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
