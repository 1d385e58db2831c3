#include "models/onednn/onednn_int8_engine.h"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <utility>

#include <fmt/format.h>
#include <oneapi/dnnl/dnnl.hpp>

#include "models/int8/fixed_point.h"
#include "models/int8/int8_engine.h"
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
using Layer = int8::Int8ReferenceEngine::Layer;

// oneDNN's int8 kernels read u8 sources, so an I8 tensor is stored shifted by +128 wherever it is a
// primitive's input (its zero point shifts with it and is folded into the bias).
int u8_offset(const ActivationQuant& q) { return q.is_unsigned ? 0 : 128; }
int u8_zero_point(const ActivationQuant& q) { return q.zero_point + u8_offset(q); }
std::uint8_t to_u8(int q, const ActivationQuant& aq) { return static_cast<std::uint8_t>(q + u8_offset(aq)); }
DataType dtype_of(const ActivationQuant& q) { return q.is_unsigned ? DataType::u8 : DataType::s8; }

std::uint8_t* u8_data(const memory& m) { return static_cast<std::uint8_t*>(m.get_data_handle()); }
float* f32_data(const memory& m) { return static_cast<float*>(m.get_data_handle()); }

// Calls f with a typed pointer to a buffer that holds quantised values directly (u8 or s8).
template <typename F>
auto with_values(const memory& m, F&& f) {
  const void* p = m.get_data_handle();
  if (m.get_desc().data_type() == DataType::u8) return f(static_cast<const std::uint8_t*>(p));
  return f(static_cast<const std::int8_t*>(p));
}

[[maybe_unused]] bool has_vnni(dnnl::cpu_isa isa) {
  return isa == dnnl::cpu_isa::avx512_core_vnni || isa == dnnl::cpu_isa::avx512_core_bf16 ||
         isa == dnnl::cpu_isa::avx512_core_amx || isa == dnnl::cpu_isa::avx2_vnni;
}

// x86 ISAs whose int8 kernels multiply with vpmaddubsw: each u8 x s8 pair sum saturates to int16,
// exact only while 2 * 255 * max|w| stays below 32768, i.e. for 7-bit weights.
[[maybe_unused]] bool has_int16_pair_sums(dnnl::cpu_isa isa) {
  return isa == dnnl::cpu_isa::sse41 || isa == dnnl::cpu_isa::avx || isa == dnnl::cpu_isa::avx2 ||
         isa == dnnl::cpu_isa::avx512_core;
}

const char* isa_name(dnnl::cpu_isa isa) {
  switch (isa) {
    case dnnl::cpu_isa::sse41: return "sse41";
    case dnnl::cpu_isa::avx: return "avx";
    case dnnl::cpu_isa::avx2: return "avx2";
    case dnnl::cpu_isa::avx2_vnni: return "avx2_vnni";
    case dnnl::cpu_isa::avx512_core: return "avx512_core";
    case dnnl::cpu_isa::avx512_core_vnni: return "avx512_core_vnni";
    case dnnl::cpu_isa::avx512_core_bf16: return "avx512_core_bf16";
    case dnnl::cpu_isa::avx512_core_amx: return "avx512_core_amx";
    default: return "other";
  }
}

// Per output channel: s_in * s_w[o] / s_out for a requantised layer (in double, as the reference's
// multipliers), s_in * s_w[o] for a dequantised last layer (in float, as dequantize_accumulator).
std::vector<float> output_scales(const Layer& layer) {
  std::vector<float> scales(static_cast<std::size_t>(layer.out));
  for (int o = 0; o < layer.out; ++o) {
    scales[o] = layer.requantised ? static_cast<float>(static_cast<double>(layer.input.scale) *
                                                       layer.weight_scales[o] / layer.output.scale)
                                  : layer.input.scale * layer.weight_scales[o];
  }
  return scales;
}

// One dense layer of an fc head or the regressor: oneDNN computes the int32 accumulators, the
// reference's fixed-point code requantises them into the next stage's u8 source.
struct DenseStage {
  const Layer* layer = nullptr;
  memory src;  // u8 [1, in]
  memory acc;  // s32 [1, out]
  Step step;
};

class Int8Engine final : public InferenceEngine, public int8::Int8Traced {
 public:
  Int8Engine(const ModelFile& model, int8::Int8LayerPlan plan, int threads)
      : model_(model),
        network_(model.network()),
        plan_(std::move(plan)),
        threads_(threads > 0 ? threads : omp_get_num_procs()),
        isa_(dnnl::get_effective_cpu_isa()) {}

  // Creates every primitive and memory; oneDNN errors escape as dnnl::error, caught by the caller.
  platform::Status build();

  const NetworkDescription& network() const override { return network_; }
  std::string describe() const override {
    return fmt::format("int8-onednn ({} threads; isa: {}{})", threads_, isa_name(isa_), kernels_.text());
  }
  platform::Result<std::vector<float>> encode(const FeatureMap& input) override { return encode_impl(input, nullptr); }
  platform::Result<std::vector<float>> branch_vector(const FeatureMap& input) override {
    return branch_impl(input, nullptr);
  }
  platform::Result<std::array<float, 7>> regress(const std::vector<float>& branch_a,
                                                 const std::vector<float>& branch_b) override {
    return regress_impl(branch_a, branch_b, nullptr);
  }
  platform::Result<std::vector<float>> encode_traced(const FeatureMap& input, int8::QIntermediates& out) override {
    return encode_impl(input, &out);
  }
  platform::Result<std::vector<float>> branch_vector_traced(const FeatureMap& input,
                                                            int8::QIntermediates& out) override {
    return branch_impl(input, &out);
  }
  platform::Result<std::array<float, 7>> regress_traced(const std::vector<float>& branch_a,
                                                        const std::vector<float>& branch_b,
                                                        int8::QIntermediates& out) override {
    return regress_impl(branch_a, branch_b, &out);
  }

 private:
  // A backbone tensor a traced run reads back, by its reference name.
  struct Traced {
    std::string name;
    memory data;
    ActivationQuant q;
  };

  platform::Result<std::pair<memory, memory>> load_layer(const Layer& layer, const memory::dims& dims, Tag user_tag,
                                                          const memory::desc& wanted);
  platform::Result<memory> add_conv(const Layer& layer, const memory& src, bool first);
  memory add_pool(const memory& src);
  platform::Status build_netvlad(const NetVladHead& head);
  platform::Status build_dense(const std::vector<DenseLayer>& layers, std::string_view prefix, memory::dim in);

  platform::Result<std::vector<float>> encode_impl(const FeatureMap& input, int8::QIntermediates* trace);
  platform::Result<std::vector<float>> branch_impl(const FeatureMap& input, int8::QIntermediates* trace);
  platform::Result<std::array<float, 7>> regress_impl(const std::vector<float>& branch_a,
                                                      const std::vector<float>& branch_b,
                                                      int8::QIntermediates* trace);
  platform::Status run_backbone(const FeatureMap& input, int8::QIntermediates* trace);
  void netvlad_head(std::span<float> out, int8::QIntermediates* trace);
  void vectorise_into_dense(Vectorisation how);
  void run_dense(std::span<float> out, int8::QIntermediates* trace);
  int8::QTensor read_back(memory m, const ActivationQuant& q);  // a handle: oneDNN wants it non-const

  const ModelFile& model_;  // read while building only
  NetworkDescription network_;
  int8::Int8LayerPlan plan_;
  int threads_;
  dnnl::cpu_isa isa_;
  dnnl::engine engine_{dnnl::engine::kind::cpu, 0};
  dnnl::stream stream_{engine_};
  detail::KernelLog kernels_;

  // Backbone: the image quantised into an explicitly padded u8 nhwc buffer whose border holds the
  // input zero point, the conv / pool chain, its output as nchw (CHW order) u8 or s8.
  ActivationQuant input_q_;
  memory padded_;
  std::vector<Step> backbone_;
  std::vector<Traced> traced_;
  memory features_;
  ActivationQuant features_q_;

  // NetVLAD: local descriptors [N, D] in fp32 (dequantised, normalised), the assignment conv's u8
  // nhwc source and fp32 logits [N, K], the aggregation V [K, D], the projection's u8 source and
  // fp32 output.
  std::vector<float> local_;
  const Layer* assign_layer_ = nullptr;
  const Layer* projection_layer_ = nullptr;
  memory assign_src_;
  std::vector<Step> assign_;
  memory logits_;
  std::vector<Step> aggregate_;
  memory vlad_;
  std::vector<float> centroids_;
  std::vector<float> mass_;
  memory vlad_src_;
  std::vector<Step> projection_;
  memory projected_;

  std::vector<DenseStage> dense_;
};

platform::Result<std::pair<memory, memory>> Int8Engine::load_layer(const Layer& layer, const memory::dims& dims,
                                                                    Tag user_tag, const memory::desc& wanted) {
  auto w = model_.read_i8(layer.name + ".weight");
  if (!w) return w.error();
  auto b = model_.read_i32(layer.name + ".bias");
  if (!b) return b.error();
  if (static_cast<memory::dim>(w->size()) != element_count(dims) || b->size() != static_cast<std::size_t>(layer.out)) {
    return make_error("int8-onednn: layer \"{}\": expected {} weights and {} biases, found {} and {}", layer.name,
                      element_count(dims), layer.out, w->size(), b->size());
  }
  if (auto s = check_weight_range(layer.name + ".weight", *w, plan_.params.weight_bits); !s)
    return make_error("int8-onednn: {}", s.message());
  memory user({dims, DataType::s8, user_tag}, engine_, w->data());
  memory weights(wanted, engine_);
  dnnl::reorder(user, weights).execute(stream_, user, weights);
  stream_.wait();
  // sum_i w (x - z) = sum_i w x - z sum_i w: the (u8-shifted) input zero point folded into the bias.
  const std::int64_t zero = u8_zero_point(layer.input);
  const std::size_t in = w->size() / static_cast<std::size_t>(layer.out);
  memory bias({{layer.out}, DataType::s32, Tag::x}, engine_);
  auto* folded = static_cast<std::int32_t*>(bias.get_data_handle());
  for (int o = 0; o < layer.out; ++o) {
    std::int64_t sum = 0;
    for (std::size_t i = 0; i < in; ++i) sum += (*w)[o * in + i];
    const std::int64_t v = (*b)[o] - zero * sum;
    if (v < std::numeric_limits<std::int32_t>::min() || v > std::numeric_limits<std::int32_t>::max()) {
      return make_error("int8-onednn: tensor \"{}.bias\"[{}]: with the input zero point {} folded in it is {}, "
                        "outside int32",
                        layer.name, o, zero, v);
    }
    folded[o] = static_cast<std::int32_t>(v);
  }
  return std::pair{weights, bias};
}

platform::Result<memory> Int8Engine::add_conv(const Layer& layer, const memory& src, bool first) {
  const memory::dims sd = src.get_desc().dims();
  // The first conv reads the explicitly padded image (no padding of its own); the others read
  // post-ReLU u8 tensors whose zero point is 0, so oneDNN's zero padding is the real 0.
  const memory::dim pad = first ? 0 : 1;
  if (!first && u8_zero_point(layer.input) != 0) {
    return make_error("int8-onednn: {} reads a tensor with zero point {}; only the first convolution's input may "
                      "have one",
                      layer.name, layer.input.zero_point);
  }
  const memory::dim in_c = sd[1];
  const memory::dim out_c = layer.out;
  const memory::dim h = sd[2] - 2 * (1 - pad);
  const memory::dim w = sd[3] - 2 * (1 - pad);
  const memory::desc src_any({1, in_c, sd[2], sd[3]}, DataType::u8, Tag::any);
  const memory::desc w_any({out_c, in_c, 3, 3}, DataType::s8, Tag::any);
  const memory::desc b_md({out_c}, DataType::s32, Tag::x);
  const memory::desc dst_any({1, out_c, h, w}, dtype_of(layer.output), Tag::any);
  dnnl::primitive_attr attr;
  attr.set_output_scales(1 << 1, output_scales(layer));
  if (layer.output.zero_point != 0) attr.set_zero_points(DNNL_ARG_DST, 0, {layer.output.zero_point});
  if (layer.activation == Activation::relu) {
    dnnl::post_ops ops;
    ops.append_eltwise(1.0F, dnnl::algorithm::eltwise_relu, 0.0F, 0.0F);
    attr.set_post_ops(ops);
  }
  const dnnl::convolution_forward::primitive_desc pd(
      dnnl::convolution_forward::desc(dnnl::prop_kind::forward_inference, dnnl::algorithm::convolution_direct,
                                      src_any, w_any, b_md, dst_any, {1, 1}, {pad, pad}, {pad, pad}),
      attr, engine_);
  kernels_.note("conv", pd.impl_info_str());
  const memory in = detail::to_layout(engine_, backbone_, src, pd.src_desc(), kernels_);
  auto wb = load_layer(layer, {out_c, in_c, 3, 3}, Tag::oihw, pd.weights_desc());
  if (!wb) return wb.error();
  memory dst(pd.dst_desc(), engine_);
  backbone_.push_back({dnnl::convolution_forward(pd),
                       {{DNNL_ARG_SRC, in}, {DNNL_ARG_WEIGHTS, wb->first}, {DNNL_ARG_BIAS, wb->second},
                        {DNNL_ARG_DST, dst}}});
  return dst;
}

memory Int8Engine::add_pool(const memory& src) {
  const memory::dims dims = src.get_desc().dims();
  // 2x2 stride 2 without padding drops an odd last row/column, as the reference.
  const memory::desc dst_any({dims[0], dims[1], dims[2] / 2, dims[3] / 2}, src.get_desc().data_type(), Tag::any);
  const dnnl::pooling_forward::primitive_desc pd(
      dnnl::pooling_forward::desc(dnnl::prop_kind::forward_inference, dnnl::algorithm::pooling_max, src.get_desc(),
                                  dst_any, {2, 2}, {2, 2}, {0, 0}, {0, 0}),
      engine_);
  kernels_.note("pool", pd.impl_info_str());
  memory dst(pd.dst_desc(), engine_);
  backbone_.push_back({dnnl::pooling_forward(pd), {{DNNL_ARG_SRC, src}, {DNNL_ARG_DST, dst}}});
  return dst;
}

platform::Status Int8Engine::build() {
  if (auto s = validate(network_); !s) return s.error();
  const BackboneSpec& bb = network_.backbone;
  input_q_ = plan_.params.activations.at("input");
  padded_ = memory({{1, bb.input_channels, bb.input_height + 2, bb.input_width + 2}, DataType::u8, Tag::nhwc},
                   engine_);
  std::memset(padded_.get_data_handle(), u8_zero_point(input_q_), padded_.get_desc().get_size());
  const std::vector<std::string> names = conv_layer_names(bb);
  memory x = padded_;
  std::size_t conv = 0;
  for (std::size_t b = 0; b < bb.blocks.size(); ++b) {
    for (int i = 0; i < bb.blocks[b].convs; ++i, ++conv) {
      const Layer& layer = plan_.layers.at("backbone." + names[conv]);
      auto y = add_conv(layer, x, conv == 0);
      if (!y) return y.error();
      x = *y;
      features_q_ = layer.output;
      traced_.push_back({layer.name, x, layer.output});
    }
    if (b + 1 < bb.blocks.size() || bb.pool_after_last_block) {
      x = add_pool(x);
      traced_.push_back({fmt::format("backbone.pool{}", b + 1), x, features_q_});
    }
  }
  const memory::dims dims = x.get_desc().dims();
  features_ = detail::to_layout(engine_, backbone_, x, {dims, dtype_of(features_q_), Tag::nchw}, kernels_);

  if (const NetVladHead* head = network_.netvlad()) return build_netvlad(*head);
  if (const FcHead* f = network_.fc()) return build_dense(f->layers, "fc", network_.branch_vector_size());
  if (const PoseRegressorHead* p = network_.pose_regressor())
    return build_dense(p->layers, "regressor", 2 * network_.branch_vector_size());
  return make_error("int8-onednn: head kind {} is not supported", to_string(network_.head_kind));
}

platform::Status Int8Engine::build_netvlad(const NetVladHead& head) {
  const memory::dims dims = features_.get_desc().dims();
  const memory::dim d = dims[1];
  const memory::dim n = dims[2] * dims[3];
  const memory::dim k = head.clusters;
  local_.assign(static_cast<std::size_t>(n * d), 0.0F);
  const Layer& assign = plan_.layers.at("netvlad.assign");
  assign_layer_ = &assign;
  assign_src_ = memory({dims, DataType::u8, Tag::nhwc}, engine_);
  const memory::desc logits_md({1, k, dims[2], dims[3]}, DataType::f32, Tag::nhwc);  // [N, K]
  dnnl::primitive_attr attr;
  attr.set_output_scales(1 << 1, output_scales(assign));
  const dnnl::convolution_forward::primitive_desc pd(
      dnnl::convolution_forward::desc(dnnl::prop_kind::forward_inference, dnnl::algorithm::convolution_direct,
                                      assign_src_.get_desc(), memory::desc({k, d, 1, 1}, DataType::s8, Tag::any),
                                      memory::desc({k}, DataType::s32, Tag::x), logits_md, {1, 1}, {0, 0},
                                      {0, 0}),
      attr, engine_);
  kernels_.note("assign conv", pd.impl_info_str());
  const memory in = detail::to_layout(engine_, assign_, assign_src_, pd.src_desc(), kernels_);
  auto wb = load_layer(assign, {k, d, 1, 1}, Tag::oihw, pd.weights_desc());
  if (!wb) return wb.error();
  logits_ = memory(logits_md, engine_);
  assign_.push_back({dnnl::convolution_forward(pd),
                     {{DNNL_ARG_SRC, in}, {DNNL_ARG_WEIGHTS, wb->first}, {DNNL_ARG_BIAS, wb->second},
                      {DNNL_ARG_DST, logits_}}});
  // V = A^T X: the [N, K] soft assignment read transposed through strides, X the [N, D] descriptors.
  const memory::desc at_md({k, n}, DataType::f32, memory::dims{1, k});
  const memory::desc x_md({n, d}, DataType::f32, Tag::ab);
  const memory::desc v_md({k, d}, DataType::f32, Tag::ab);
  const dnnl::matmul::primitive_desc mm(dnnl::matmul::desc(at_md, x_md, v_md), engine_);
  kernels_.note("matmul", mm.impl_info_str());
  vlad_ = memory(v_md, engine_);
  aggregate_.push_back({dnnl::matmul(mm),
                        {{DNNL_ARG_SRC, memory(at_md, engine_, logits_.get_data_handle())},
                         {DNNL_ARG_WEIGHTS, memory(x_md, engine_, local_.data())},
                         {DNNL_ARG_DST, vlad_}}});
  auto c = model_.read_f32("netvlad.centroids");
  if (!c) return c.error();
  if (static_cast<memory::dim>(c->size()) != k * d) {
    return make_error("int8-onednn: tensor \"netvlad.centroids\": expected {} values, found {}", k * d, c->size());
  }
  centroids_ = std::move(*c);
  mass_.assign(static_cast<std::size_t>(k), 0.0F);
  if (head.output_dim == 0) return {};
  const Layer& projection = plan_.layers.at("projection");
  projection_layer_ = &projection;
  const memory::dim out = head.output_dim;
  vlad_src_ = memory({{1, k * d}, DataType::u8, Tag::nc}, engine_);
  dnnl::primitive_attr pattr;
  pattr.set_output_scales(1 << 1, output_scales(projection));
  const memory::desc dst_md({1, out}, DataType::f32, Tag::nc);
  const dnnl::inner_product_forward::primitive_desc ip(
      dnnl::inner_product_forward::desc(dnnl::prop_kind::forward_inference, vlad_src_.get_desc(),
                                        memory::desc({out, k * d}, DataType::s8, Tag::any),
                                        memory::desc({out}, DataType::s32, Tag::x), dst_md),
      pattr, engine_);
  kernels_.note("projection", ip.impl_info_str());
  auto pwb = load_layer(projection, {out, k * d}, Tag::oi, ip.weights_desc());
  if (!pwb) return pwb.error();
  projected_ = memory(dst_md, engine_);
  projection_.push_back({dnnl::inner_product_forward(ip),
                         {{DNNL_ARG_SRC, vlad_src_}, {DNNL_ARG_WEIGHTS, pwb->first}, {DNNL_ARG_BIAS, pwb->second},
                          {DNNL_ARG_DST, projected_}}});
  return {};
}

platform::Status Int8Engine::build_dense(const std::vector<DenseLayer>& layers, std::string_view prefix,
                                         memory::dim in) {
  for (std::size_t i = 0; i < layers.size(); ++i) {
    const Layer& layer = plan_.layers.at(fmt::format("{}.fc{}", prefix, i + 1));
    const memory::dim out = layer.out;
    memory src({{1, in}, DataType::u8, Tag::nc}, engine_);
    const memory::desc acc_md({1, out}, DataType::s32, Tag::nc);
    const dnnl::inner_product_forward::primitive_desc pd(
        dnnl::inner_product_forward::desc(dnnl::prop_kind::forward_inference, src.get_desc(),
                                          memory::desc({out, in}, DataType::s8, Tag::any),
                                          memory::desc({out}, DataType::s32, Tag::x), acc_md),
        engine_);
    kernels_.note("dense", pd.impl_info_str());
    auto wb = load_layer(layer, {out, in}, Tag::oi, pd.weights_desc());
    if (!wb) return wb.error();
    memory acc(acc_md, engine_);
    dense_.push_back({&layer, src, acc,
                      {dnnl::inner_product_forward(pd),
                       {{DNNL_ARG_SRC, src}, {DNNL_ARG_WEIGHTS, wb->first}, {DNNL_ARG_BIAS, wb->second},
                        {DNNL_ARG_DST, acc}}}});
    in = out;
  }
  return {};
}

int8::QTensor Int8Engine::read_back(memory m, const ActivationQuant& q) {
  const memory::dims dims = m.get_desc().dims();
  memory plain({dims, m.get_desc().data_type(), Tag::nchw}, engine_);
  dnnl::reorder(m, plain).execute(stream_, m, plain);
  stream_.wait();
  int8::QTensor t{static_cast<int>(dims[1]), static_cast<int>(dims[2]), static_cast<int>(dims[3]), q, {}};
  t.data.resize(static_cast<std::size_t>(element_count(dims)));
  with_values(plain, [&](const auto* v) { std::copy(v, v + t.data.size(), t.data.begin()); });
  return t;
}

platform::Status Int8Engine::run_backbone(const FeatureMap& input, int8::QIntermediates* trace) {
  if (auto s = check_input(kInt8Kind, network_, input); !s) return s;
  // OpenMP's thread count is per calling thread, so it is set on every call, not once.
  omp_set_num_threads(threads_);
  // The image quantised as the reference does, into the interior of the padded nhwc buffer.
  const int c_count = input.channels;
  const int h = input.height;
  const int w = input.width;
  std::uint8_t* p = u8_data(padded_);
  const ActivationQuant& q = input_q_;
  for (int c = 0; c < c_count; ++c) {
    for (int y = 0; y < h; ++y) {
      const float* row = input.data.data() + (static_cast<std::size_t>(c) * h + y) * w;
      std::uint8_t* dst = p + ((static_cast<std::size_t>(y) + 1) * (w + 2) + 1) * c_count + c;
      for (int x = 0; x < w; ++x)
        dst[static_cast<std::size_t>(x) * c_count] =
            to_u8(int8::quantize_value(row[x], q.scale, q.zero_point, q.qmin(), q.qmax()), q);
    }
  }
  detail::run(stream_, backbone_);
  if (trace == nullptr) return {};
  int8::QTensor in{c_count, h, w, q, std::vector<std::int32_t>(static_cast<std::size_t>(c_count) * h * w)};
  for (int c = 0; c < c_count; ++c)
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x)
        in.data[(static_cast<std::size_t>(c) * h + y) * w + x] =
            p[((static_cast<std::size_t>(y) + 1) * (w + 2) + x + 1) * c_count + c] - u8_offset(q);
  (*trace)["input"] = std::move(in);
  for (const Traced& t : traced_) (*trace)[t.name] = read_back(t.data, t.q);
  return {};
}

void Int8Engine::netvlad_head(std::span<float> out, int8::QIntermediates* trace) {
  const NetVladHead& head = *network_.netvlad();
  const memory::dims dims = features_.get_desc().dims();
  const auto d = static_cast<std::size_t>(dims[1]);
  const auto n = static_cast<std::size_t>(dims[2] * dims[3]);
  const auto k = static_cast<std::size_t>(head.clusters);
  // conv5_3 dequantised as the reference, location-major for the per-location maths below.
  const ActivationQuant& fq = features_q_;
  with_values(features_, [&](const auto* f) {
    for (std::size_t c = 0; c < d; ++c)
      for (std::size_t i = 0; i < n; ++i) local_[i * d + c] = fq.scale * static_cast<float>(f[c * n + i] - fq.zero_point);
  });
  const ActivationQuant& aq = assign_layer_->input;
  std::uint8_t* src = u8_data(assign_src_);
  if (head.normalize_input) {
    for (std::size_t i = 0; i < n; ++i) {
      float* x = local_.data() + i * d;
      double sum = 0.0;
      for (std::size_t c = 0; c < d; ++c) sum += static_cast<double>(x[c]) * x[c];
      const float inv = 1.0F / std::max(static_cast<float>(std::sqrt(sum)), reference::kNormEpsilon);
      for (std::size_t c = 0; c < d; ++c) {
        x[c] *= inv;
        src[i * d + c] = to_u8(int8::quantize_value(x[c], aq.scale, aq.zero_point, aq.qmin(), aq.qmax()), aq);
      }
    }
    if (trace != nullptr) {
      int8::QTensor t{static_cast<int>(d), static_cast<int>(dims[2]), static_cast<int>(dims[3]), aq,
                      std::vector<std::int32_t>(n * d)};
      for (std::size_t c = 0; c < d; ++c)
        for (std::size_t i = 0; i < n; ++i) t.data[c * n + i] = src[i * d + c] - u8_offset(aq);
      (*trace)["netvlad.input"] = std::move(t);
    }
  } else {
    with_values(features_, [&](const auto* f) {
      for (std::size_t c = 0; c < d; ++c)
        for (std::size_t i = 0; i < n; ++i) src[i * d + c] = to_u8(f[c * n + i], aq);
    });
  }
  detail::run(stream_, assign_);
  float* a = f32_data(logits_);
  for (std::size_t i = 0; i < n; ++i) reference::softmax(std::span<float>(a + i * k, k));
  detail::run(stream_, aggregate_);
  for (std::size_t c = 0; c < k; ++c) {
    double mass = 0.0;
    for (std::size_t i = 0; i < n; ++i) mass += a[i * k + c];
    mass_[c] = static_cast<float>(mass);
  }
  const std::span<float> v(f32_data(vlad_), k * d);
  detail::finish_vlad(v, mass_, centroids_, static_cast<int>(d));
  if (head.output_dim == 0) {
    std::copy(v.begin(), v.end(), out.begin());
    return;
  }
  const ActivationQuant& vq = projection_layer_->input;
  std::uint8_t* vs = u8_data(vlad_src_);
  for (std::size_t j = 0; j < v.size(); ++j)
    vs[j] = to_u8(int8::quantize_value(v[j], vq.scale, vq.zero_point, vq.qmin(), vq.qmax()), vq);
  if (trace != nullptr) {
    int8::QTensor t{static_cast<int>(v.size()), 1, 1, vq, std::vector<std::int32_t>(v.size())};
    for (std::size_t j = 0; j < v.size(); ++j) t.data[j] = vs[j] - u8_offset(vq);
    (*trace)["netvlad.vlad"] = std::move(t);
  }
  detail::run(stream_, projection_);
  const float* y = f32_data(projected_);
  std::copy(y, y + out.size(), out.begin());
  reference::l2_normalize(out);
}

void Int8Engine::vectorise_into_dense(Vectorisation how) {
  const memory::dims dims = features_.get_desc().dims();
  const auto channels = static_cast<std::size_t>(dims[1]);
  const auto plane = static_cast<std::size_t>(dims[2] * dims[3]);
  std::uint8_t* dst = u8_data(dense_.front().src);
  with_values(features_, [&](const auto* f) {
    if (how == Vectorisation::flatten) {
      for (std::size_t i = 0; i < channels * plane; ++i) dst[i] = to_u8(f[i], features_q_);
      return;
    }
    for (std::size_t c = 0; c < channels; ++c)
      dst[c] = to_u8(int8::mean_quantised(f + c * plane, static_cast<std::int64_t>(plane), features_q_), features_q_);
  });
}

void Int8Engine::run_dense(std::span<float> out, int8::QIntermediates* trace) {
  for (std::size_t i = 0; i < dense_.size(); ++i) {
    const DenseStage& stage = dense_[i];
    stage.step.primitive.execute(stream_, stage.step.args);
    stream_.wait();
    const auto* acc = static_cast<const std::int32_t*>(stage.acc.get_data_handle());
    const Layer& layer = *stage.layer;
    if (i + 1 == dense_.size()) {
      for (int o = 0; o < layer.out; ++o) out[o] = int8::dequantize_accumulator(acc[o], layer, o);
      return;
    }
    // The reference's own requantisation, into the next layer's u8 source.
    std::uint8_t* next = u8_data(dense_[i + 1].src);
    int8::QTensor* t = nullptr;
    if (trace != nullptr) {
      t = &((*trace)[layer.name] =
                int8::QTensor{layer.out, 1, 1, layer.output, std::vector<std::int32_t>(static_cast<std::size_t>(layer.out))});
    }
    for (int o = 0; o < layer.out; ++o) {
      const int q = int8::requantize(acc[o], layer, o);
      next[o] = to_u8(q, layer.output);
      if (t != nullptr) t->data[o] = q;
    }
  }
}

platform::Result<std::vector<float>> Int8Engine::encode_impl(const FeatureMap& input, int8::QIntermediates* trace) {
  if (auto s = check_call(kInt8Kind, network_, EngineCall::encode); !s) return s.error();
  try {
    if (auto s = run_backbone(input, trace); !s) return s.error();
    std::vector<float> out(static_cast<std::size_t>(network_.output_size()));
    if (network_.netvlad() != nullptr) {
      netvlad_head(out, trace);
      return out;
    }
    vectorise_into_dense(network_.fc()->vectorisation);
    run_dense(out, trace);
    if (network_.head_kind == HeadKind::fcnorm) reference::l2_normalize(out);
    return out;
  } catch (const dnnl::error& e) {
    return make_error("int8-onednn: encode failed: {}", e.what());
  }
}

platform::Result<std::vector<float>> Int8Engine::branch_impl(const FeatureMap& input, int8::QIntermediates* trace) {
  if (auto s = check_call(kInt8Kind, network_, EngineCall::branch_vector); !s) return s.error();
  const PoseRegressorHead* pose = network_.pose_regressor();
  try {
    if (auto s = run_backbone(input, trace); !s) return s.error();
    // Dequantised as the reference, so regress() re-quantises it losslessly.
    const memory::dims dims = features_.get_desc().dims();
    const auto channels = static_cast<std::size_t>(dims[1]);
    const auto plane = static_cast<std::size_t>(dims[2] * dims[3]);
    const ActivationQuant& q = features_q_;
    std::vector<float> out(static_cast<std::size_t>(network_.branch_vector_size()));
    with_values(features_, [&](const auto* f) {
      const auto dequantised = [&q](int v) { return q.scale * static_cast<float>(v - q.zero_point); };
      if (pose->vectorisation == Vectorisation::flatten) {
        for (std::size_t i = 0; i < channels * plane; ++i) out[i] = dequantised(f[i]);
        return;
      }
      for (std::size_t c = 0; c < channels; ++c)
        out[c] = dequantised(int8::mean_quantised(f + c * plane, static_cast<std::int64_t>(plane), q));
    });
    return out;
  } catch (const dnnl::error& e) {
    return make_error("int8-onednn: branch_vector failed: {}", e.what());
  }
}

platform::Result<std::array<float, 7>> Int8Engine::regress_impl(const std::vector<float>& branch_a,
                                                                const std::vector<float>& branch_b,
                                                                int8::QIntermediates* trace) {
  if (auto s = check_branches(kInt8Kind, network_, branch_a, branch_b); !s) return s.error();
  const auto expected = static_cast<std::size_t>(network_.branch_vector_size());
  try {
    omp_set_num_threads(threads_);
    const ActivationQuant& q = dense_.front().layer->input;
    std::uint8_t* src = u8_data(dense_.front().src);
    int8::QTensor* t = nullptr;
    if (trace != nullptr) {
      t = &((*trace)["regressor.input"] =
                int8::QTensor{static_cast<int>(2 * expected), 1, 1, q, std::vector<std::int32_t>(2 * expected)});
    }
    // Both branches carry the backbone output's scale, so this re-quantisation is exact.
    for (std::size_t j = 0; j < 2 * expected; ++j) {
      const float v = j < expected ? branch_a[j] : branch_b[j - expected];
      const int qv = int8::quantize_value(v, q.scale, q.zero_point, q.qmin(), q.qmax());
      src[j] = to_u8(qv, q);
      if (t != nullptr) t->data[j] = qv;
    }
    std::array<float, 7> out{};
    run_dense(out, trace);
    return out;
  } catch (const dnnl::error& e) {
    return make_error("int8-onednn: regress failed: {}", e.what());
  }
}

}  // namespace

std::string int8_unsupported_reason(int weight_bits) {
#if defined(__aarch64__)
  // oneDNN's AArch64 int8 convolutions and inner products accumulate in int32 (no int16 pair
  // sums), so any weight bits are exact there; the parity tests check it under qemu
  // (docs/cross-build.md).
  (void)weight_bits;
  return {};
#else
  const dnnl::cpu_isa isa = dnnl::get_effective_cpu_isa();
  if (has_vnni(isa)) return {};
  if (has_int16_pair_sums(isa)) {
    if (weight_bits <= kPortableWeightBits) return {};
    return fmt::format(
        "oneDNN runs this CPU as {}, without VNNI: its int8 kernels sum u8 x s8 pairs in int16, "
        "which {}-bit weights can saturate (breaking parity with int8-reference); quantise with "
        "`retrace quantize --weight-bits {}` for this CPU",
        isa_name(isa), weight_bits, kPortableWeightBits);
  }
  return fmt::format(
      "oneDNN has no int8 kernels for this CPU (isa: {}) that compute what int8-reference computes",
      isa_name(isa));
#endif
}

std::string int8_unsupported_reason(const ModelFile& model) {
  auto params = quantisation_from_json(model.metadata().quantisation, model.network());
  // A broken file is refused by make_int8_engine with the parser's message.
  return int8_unsupported_reason(params ? params->weight_bits : kPortableWeightBits);
}

platform::Result<std::unique_ptr<InferenceEngine>> make_int8_engine(const ModelFile& model, int threads) {
  auto plan = int8::plan_int8_layers(model);
  if (!plan) return plan.error();
  if (const std::string why = int8_unsupported_reason(plan->params.weight_bits); !why.empty())
    return make_error("{}: int8-onednn: {}", model.label(), why);
  try {
    auto engine = std::make_unique<Int8Engine>(model, std::move(*plan), threads);
    if (auto s = engine->build(); !s) return make_error("{}: {}", model.label(), s.message());
    return std::unique_ptr<InferenceEngine>(std::move(engine));
  } catch (const dnnl::error& e) {
    return make_error("{}: int8-onednn: cannot set up {}: {} (status {})", model.label(), model.network().name,
                      e.what(), static_cast<int>(e.status));
  }
}

}  // namespace retrace::models::onednn
