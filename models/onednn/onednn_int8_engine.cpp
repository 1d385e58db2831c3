#include "models/onednn/onednn_int8_engine.h"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <utility>

#include <fmt/format.h>
#include <oneapi/dnnl/dnnl.hpp>

#include "models/backbone_graph.h"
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

// int8::quantize_value (fixed_point.h) as stored here (to_u8), without its call to lround, for
// the image and NetVLAD's tensors (at 224x224 the image's 150 528 values cost more than all of
// MobileNetV2's adds). Bit-identical: rounding is monotonic, so clamping x / scale to one step
// beyond the quantized range first changes no result (a NaN still ends at qmax, as fmin / fmax
// send it there in both), and on that small range a truncating conversion plus a half step away
// from zero is exactly lround, in a form the compiler vectorises.
class U8Quantizer {
 public:
  explicit U8Quantizer(const ActivationQuant& q)
      : scale_(q.scale),
        lo_(static_cast<float>(q.qmin() - q.zero_point - 1)),
        hi_(static_cast<float>(q.qmax() - q.zero_point + 1)),
        zero_(q.zero_point),
        qmin_(q.qmin()),
        qmax_(q.qmax()),
        offset_(q.is_unsigned ? 0 : 128) {}

  int quantized(float x) const {
    // std::fmin / std::fmax as comparisons (no libm calls): a NaN fails `<=` and becomes hi_.
    const float scaled = x / scale_;
    const float upper = scaled <= hi_ ? scaled : hi_;
    const float b = upper < lo_ ? lo_ : upper;
    const int t = static_cast<int>(b);
    const float frac = b - static_cast<float>(t);
    const int rounded = t + (frac >= 0.5F ? 1 : 0) - (frac <= -0.5F ? 1 : 0);
    return std::clamp(rounded + zero_, qmin_, qmax_);
  }
  std::uint8_t operator()(float x) const { return static_cast<std::uint8_t>(quantized(x) + offset_); }

 private:
  float scale_;
  float lo_;
  float hi_;
  int zero_;
  int qmin_;
  int qmax_;
  int offset_;
};

// A row of values through `q`. The division dominates: on x86 GCC also compiles AVX2 and AVX-512
// versions and picks one at load time (IEEE division is exact at any vector width, so all agree).
// Not under ThreadSanitizer: the load-time resolver runs instrumented before the sanitizer's runtime
// is up, and every binary crashed at start.
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && !defined(__SANITIZE_THREAD__)
__attribute__((target_clones("avx512f", "avx2", "default")))
#endif
void quantize_row(const U8Quantizer& q, const float* in, std::size_t n, std::uint8_t* out) {
  for (std::size_t i = 0; i < n; ++i) out[i] = q(in[i]);
}

std::uint8_t* u8_data(const memory& m) { return static_cast<std::uint8_t*>(m.get_data_handle()); }
float* f32_data(const memory& m) { return static_cast<float*>(m.get_data_handle()); }

// Calls f with a typed pointer to a buffer that holds quantized values directly (u8 or s8).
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

// Per output channel: s_in * s_w[o] / s_out for a requantized layer (in double, as the reference's
// multipliers), s_in * s_w[o] for a dequantized last layer (in float, as dequantize_accumulator).
std::vector<float> output_scales(const Layer& layer) {
  std::vector<float> scales(static_cast<std::size_t>(layer.out));
  for (int o = 0; o < layer.out; ++o) {
    scales[o] = layer.requantized ? static_cast<float>(static_cast<double>(layer.input.scale) *
                                                       layer.weight_scales[o] / layer.output.scale)
                                  : layer.input.scale * layer.weight_scales[o];
  }
  return scales;
}

// One dense layer of an fc head or the regressor: oneDNN computes the int32 accumulators, the
// reference's fixed-point code requantizes them into the next stage's u8 source.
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
  // A backbone tensor as stored: the quantized value plus `offset` (128 for an I8 tensor that a
  // conv or add reads, stored as u8; else 0), in `data`'s type and layout. The traced runs read
  // these back by their reference names.
  struct Stored {
    std::string name;
    memory data;
    ActivationQuant q;
    int offset = 0;
  };

  platform::Result<std::pair<memory, memory>> load_layer(const Layer& layer, const memory::dims& dims, Tag user_tag,
                                                          const memory::desc& wanted);
  platform::Result<memory> add_conv(const Layer& layer, const BackboneLayer& geometry, const memory& src,
                                    bool first, const Stored& out);
  memory add_pool(const memory& src, const BackboneLayer& layer);
  platform::Result<memory> add_sum(const Stored& a, const Stored& b, const Stored& out);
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
  int8::QTensor read_back(const Stored& t);

  const ModelFile& model_;  // read while building only
  NetworkDescription network_;
  int8::Int8LayerPlan plan_;
  int threads_;
  dnnl::cpu_isa isa_;
  dnnl::engine engine_{dnnl::engine::kind::cpu, 0};
  dnnl::stream stream_{engine_};
  detail::KernelLog kernels_;

  // Backbone: the image quantized into an explicitly padded u8 nhwc buffer (the first conv's
  // padding, top / left at `stem_pad_`) whose border holds the input zero point, the graph's
  // primitives, its output as nchw (CHW order) u8 or s8.
  ActivationQuant input_q_;
  std::vector<std::uint8_t> row_;  // one quantized image row
  Padding stem_pad_;
  memory padded_;
  std::vector<Step> backbone_;
  std::vector<Stored> traced_;
  memory features_;
  ActivationQuant features_q_;

  // NetVLAD: local descriptors [N, D] in fp32 (dequantized, normalised), the assignment conv's u8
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

platform::Result<memory> Int8Engine::add_conv(const Layer& layer, const BackboneLayer& geometry,
                                              const memory& src, bool first, const Stored& out) {
  // oneDNN pads with a real 0 only where the stored zero point is 0: true of every padded conv's
  // input but the image (post-ReLU / ReLU6 tensors, U8 with zero point 0); the first conv reads
  // the explicitly padded image instead (`geometry` has no padding then). 1x1 convs have no
  // padding, so the projections' I8 outputs with any zero point are read exactly.
  const bool padded = geometry.pad != Padding{};
  if (!first && padded && u8_zero_point(layer.input) != 0) {
    return make_error(
        "int8-onednn: {} pads a tensor with zero point {}; only the first convolution's padded input "
        "may have one",
        layer.name, layer.input.zero_point);
  }
  const memory::dim out_c = geometry.out.channels;
  const detail::ConvWeights wd = detail::conv_weights(geometry);
  const memory::desc src_any(detail::dims_of(geometry.in), DataType::u8, Tag::any);
  const memory::desc w_any(wd.dims, DataType::s8, Tag::any);
  const memory::desc b_md({out_c}, DataType::s32, Tag::x);
  const memory::desc dst_any(detail::dims_of(geometry.out), out.data.get_desc().data_type(), Tag::any);
  dnnl::primitive_attr attr;
  attr.set_output_scales(1 << 1, output_scales(layer));
  if (const int zero = out.q.zero_point + out.offset; zero != 0)
    attr.set_zero_points(DNNL_ARG_DST, 0, {zero});
  // Post-ops see the output in units of its scale, before the zero point is added: ReLU6's 6 is
  // 6 / s_out there; clipped before rounding, as the reference's clamp after it (monotonic).
  dnnl::post_ops ops;
  detail::append_activation(ops, geometry.activation, 6.0F / out.q.scale);
  attr.set_post_ops(ops);
  const dnnl::convolution_forward::primitive_desc pd(
      dnnl::convolution_forward::desc(dnnl::prop_kind::forward_inference, dnnl::algorithm::convolution_direct,
                                      src_any, w_any, b_md, dst_any, detail::strides_of(geometry),
                                      detail::padding_l(geometry), detail::padding_r(geometry)),
      attr, engine_);
  kernels_.note(geometry.depthwise() ? "dw conv" : "conv", pd.impl_info_str());
  const memory in = detail::to_layout(engine_, backbone_, src, pd.src_desc(), kernels_);
  auto wb = load_layer(layer, wd.dims, wd.user_tag, pd.weights_desc());
  if (!wb) return wb.error();
  memory dst(pd.dst_desc(), engine_);
  backbone_.push_back({dnnl::convolution_forward(pd),
                       {{DNNL_ARG_SRC, in}, {DNNL_ARG_WEIGHTS, wb->first}, {DNNL_ARG_BIAS, wb->second},
                        {DNNL_ARG_DST, dst}}});
  return dst;
}

memory Int8Engine::add_pool(const memory& src, const BackboneLayer& layer) {
  // Without padding an odd last row/column is dropped, as the reference (the graph's shapes).
  const memory::desc dst_any(detail::dims_of(layer.out), src.get_desc().data_type(), Tag::any);
  const memory::dim k = layer.kernel;
  const dnnl::pooling_forward::primitive_desc pd(
      dnnl::pooling_forward::desc(dnnl::prop_kind::forward_inference, dnnl::algorithm::pooling_max,
                                  src.get_desc(), dst_any, {k, k}, detail::strides_of(layer), {0, 0}, {0, 0}),
      engine_);
  kernels_.note("pool", pd.impl_info_str());
  memory dst(pd.dst_desc(), engine_);
  backbone_.push_back({dnnl::pooling_forward(pd), {{DNNL_ARG_SRC, src}, {DNNL_ARG_DST, dst}}});
  return dst;
}

// The residual add: one binary primitive computing, in float, s_a / s_out * a + s_b / s_out * b
// plus the constant that folds the three stored zero points in, rounded to nearest and saturated
// by oneDNN. The exact sum lies within 2^-12 LSB of what add_quantized (models/int8/fixed_point.h)
// rounds, and float's error here is below 1e-4 LSB, so the two differ by at most 1 LSB, only near a
// rounding tie. A separate primitive rather than a sum post-op on the project conv: the project's
// own requantized output is a traced tensor the reference rounds on its own, and the add reads it.
platform::Result<memory> Int8Engine::add_sum(const Stored& a, const Stored& b, const Stored& out) {
  if (a.data.get_desc().data_type() != DataType::u8 || b.data.get_desc().data_type() != DataType::u8)
    return make_error("int8-onednn: {} reads {} and {}, which are not stored as u8", out.name, a.name,
                      b.name);
  const memory rb = detail::to_layout(engine_, backbone_, b.data, a.data.get_desc(), kernels_);
  const double s_out = out.q.scale;
  const double scale_a = a.q.scale / s_out;
  const double scale_b = b.q.scale / s_out;
  const double constant = (out.q.zero_point + out.offset) - scale_a * (a.q.zero_point + a.offset) -
                          scale_b * (b.q.zero_point + b.offset);
  dnnl::primitive_attr attr;
  attr.set_scales(DNNL_ARG_SRC_0, 0, {static_cast<float>(scale_a)});
  attr.set_scales(DNNL_ARG_SRC_1, 0, {static_cast<float>(scale_b)});
  dnnl::post_ops ops;
  ops.append_eltwise(1.0F, dnnl::algorithm::eltwise_linear, 1.0F, static_cast<float>(constant));
  attr.set_post_ops(ops);
  const dnnl::binary::primitive_desc pd(
      dnnl::binary::desc(dnnl::algorithm::binary_add, a.data.get_desc(), rb.get_desc(),
                         memory::desc(a.data.get_desc().dims(), out.data.get_desc().data_type(), Tag::any)),
      attr, engine_);
  kernels_.note("add", pd.impl_info_str());
  memory dst(pd.dst_desc(), engine_);
  backbone_.push_back(
      {dnnl::binary(pd), {{DNNL_ARG_SRC_0, a.data}, {DNNL_ARG_SRC_1, rb}, {DNNL_ARG_DST, dst}}});
  return dst;
}

platform::Status Int8Engine::build() {
  if (auto s = validate(network_); !s) return s.error();
  const BackboneSpec& bb = network_.backbone;
  const BackboneGraph graph = lower(bb);
  const std::size_t n = graph.layers.size();
  if (n == 0 || graph.layers.front().op != LayerOp::kConv)
    return make_error("int8-onednn: the {} backbone does not start with a convolution", bb.family);
  for (std::size_t i = 1; i < n; ++i) {
    const BackboneLayer& l = graph.layers[i];
    if (l.input < 0 || (l.op == LayerOp::kAdd && l.residual < 0))
      return make_error("int8-onednn: {} reads the network input; only the first convolution may", l.name);
  }
  // The first conv reads the image quantized into a buffer with that conv's padding around it,
  // filled with the input zero point (a real 0): its zero point then folds into the bias exactly,
  // for any stride and asymmetric padding (MobileNetV2's stem: TensorFlow "same", stride 2).
  const BackboneLayer& stem = graph.layers.front();
  input_q_ = plan_.params.activations.at("input");
  stem_pad_ = stem.pad;
  BackboneLayer stem_geometry = stem;
  stem_geometry.in.height += stem.pad.top + stem.pad.bottom;
  stem_geometry.in.width += stem.pad.left + stem.pad.right;
  stem_geometry.pad = {};
  padded_ = memory(memory::desc(detail::dims_of(stem_geometry.in), DataType::u8, Tag::nhwc), engine_);
  std::memset(padded_.get_data_handle(), u8_zero_point(input_q_), padded_.get_desc().get_size());

  // Which outputs a conv or an add reads, directly or through max-pools: an I8 one is stored as u8
  // (+128), the only source type oneDNN's int8 kernels read exactly (see the header). The others
  // (the backbone output) keep their own type.
  std::vector<bool> read_as_u8(n, false);
  for (std::size_t i = n; i-- > 0;) {
    const BackboneLayer& l = graph.layers[i];
    if (l.op == LayerOp::kMaxPool && !read_as_u8[i]) continue;
    for (const int source : {l.input, l.residual})
      if (source >= 0) read_as_u8[static_cast<std::size_t>(source)] = true;
  }
  std::vector<Stored> stored(n);
  for (std::size_t i = 0; i < n; ++i) {
    const BackboneLayer& l = graph.layers[i];
    Stored& out = stored[i];
    out.name = l.name;
    if (l.op == LayerOp::kMaxPool) {
      // The input's values, scale and storage.
      const Stored& in = stored[static_cast<std::size_t>(l.input)];
      out.q = in.q;
      out.offset = in.offset;
      out.data = add_pool(in.data, l);
      traced_.push_back(out);
      continue;
    }
    out.q = plan_.params.activations.at(l.name);
    out.offset = read_as_u8[i] ? u8_offset(out.q) : 0;
    // A placeholder of the stored type; the primitive picks the layout.
    out.data = memory(
        memory::desc(detail::dims_of(l.out), out.offset != 0 ? DataType::u8 : dtype_of(out.q), Tag::nchw),
        engine_, DNNL_MEMORY_NONE);
    platform::Result<memory> y = memory();
    if (l.op == LayerOp::kConv) {
      const Layer& layer = plan_.layers.at(l.name);
      y = i == 0 ? add_conv(layer, stem_geometry, padded_, true, out)
                 : add_conv(layer, l, stored[static_cast<std::size_t>(l.input)].data, false, out);
    } else {
      y = add_sum(stored[static_cast<std::size_t>(l.input)], stored[static_cast<std::size_t>(l.residual)],
                  out);
    }
    if (!y) return y.error();
    out.data = *y;
    traced_.push_back(out);
  }
  const Stored& last = stored.back();
  if (last.offset != 0) return make_error("int8-onednn: the backbone output {} is stored shifted", last.name);
  features_q_ = last.q;
  const memory::dims dims = last.data.get_desc().dims();
  features_ = detail::to_layout(engine_, backbone_, last.data,
                                {dims, last.data.get_desc().data_type(), Tag::nchw}, kernels_);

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

int8::QTensor Int8Engine::read_back(const Stored& s) {
  // oneDNN wants a non-const handle.
  memory m = s.data;
  const memory::dims dims = m.get_desc().dims();
  memory plain({dims, m.get_desc().data_type(), Tag::nchw}, engine_);
  dnnl::reorder(m, plain).execute(stream_, m, plain);
  stream_.wait();
  int8::QTensor t{static_cast<int>(dims[1]), static_cast<int>(dims[2]), static_cast<int>(dims[3]), s.q, {}};
  t.data.resize(static_cast<std::size_t>(element_count(dims)));
  with_values(plain, [&](const auto* v) {
    for (std::size_t i = 0; i < t.data.size(); ++i) t.data[i] = static_cast<std::int32_t>(v[i]) - s.offset;
  });
  return t;
}

platform::Status Int8Engine::run_backbone(const FeatureMap& input, int8::QIntermediates* trace) {
  if (auto s = check_input(kInt8Kind, network_, input); !s) return s;
  // OpenMP's thread count is per calling thread, so it is set on every call, not once.
  omp_set_num_threads(threads_);
  // The image quantized as the reference does, into the interior of the padded nhwc buffer.
  const int c_count = input.channels;
  const int h = input.height;
  const int w = input.width;
  std::uint8_t* p = u8_data(padded_);
  const ActivationQuant& q = input_q_;
  const auto top = static_cast<std::size_t>(stem_pad_.top);
  const auto left = static_cast<std::size_t>(stem_pad_.left);
  const auto row_pixels = static_cast<std::size_t>(padded_.get_desc().dims()[3]);
  const U8Quantizer quantize(q);
  row_.resize(static_cast<std::size_t>(w));  // no-op after the first call
  // Locals: a u8 store may alias anything, so members would be reloaded on every element.
  std::uint8_t* const row = row_.data();
  const std::size_t width = row_.size();
  const auto stride = static_cast<std::size_t>(c_count);
  for (int c = 0; c < c_count; ++c) {
    for (int y = 0; y < h; ++y) {
      // Quantized contiguously (vectorised), then interleaved into the nhwc buffer.
      quantize_row(quantize, input.data.data() + (static_cast<std::size_t>(c) * h + y) * w, width, row);
      std::uint8_t* dst = p + ((static_cast<std::size_t>(y) + top) * row_pixels + left) * stride + c;
      for (std::size_t x = 0; x < width; ++x) dst[x * stride] = row[x];
    }
  }
  detail::run(stream_, backbone_);
  if (trace == nullptr) return {};
  int8::QTensor in{c_count, h, w, q, std::vector<std::int32_t>(static_cast<std::size_t>(c_count) * h * w)};
  for (int c = 0; c < c_count; ++c)
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x)
        in.data[(static_cast<std::size_t>(c) * h + y) * w + x] =
            p[((static_cast<std::size_t>(y) + top) * row_pixels + left + x) * c_count + c] - u8_offset(q);
  (*trace)["input"] = std::move(in);
  for (const Stored& t : traced_) (*trace)[t.name] = read_back(t);
  return {};
}

void Int8Engine::netvlad_head(std::span<float> out, int8::QIntermediates* trace) {
  const NetVladHead& head = *network_.netvlad();
  const memory::dims dims = features_.get_desc().dims();
  const auto d = static_cast<std::size_t>(dims[1]);
  const auto n = static_cast<std::size_t>(dims[2] * dims[3]);
  const auto k = static_cast<std::size_t>(head.clusters);
  // conv5_3 dequantized as the reference, location-major for the per-location maths below.
  const ActivationQuant& fq = features_q_;
  with_values(features_, [&](const auto* f) {
    for (std::size_t c = 0; c < d; ++c)
      for (std::size_t i = 0; i < n; ++i) local_[i * d + c] = fq.scale * static_cast<float>(f[c * n + i] - fq.zero_point);
  });
  const ActivationQuant& aq = assign_layer_->input;
  const U8Quantizer quantize_assign(aq);
  std::uint8_t* src = u8_data(assign_src_);
  if (head.normalize_input) {
    for (std::size_t i = 0; i < n; ++i) {
      float* x = local_.data() + i * d;
      double sum = 0.0;
      for (std::size_t c = 0; c < d; ++c) sum += static_cast<double>(x[c]) * x[c];
      const float inv = 1.0F / std::max(static_cast<float>(std::sqrt(sum)), reference::kNormEpsilon);
      for (std::size_t c = 0; c < d; ++c) {
        x[c] *= inv;
        src[i * d + c] = quantize_assign(x[c]);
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
  quantize_row(U8Quantizer(vq), v.data(), v.size(), vs);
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
    if (how == Vectorisation::kFlatten) {
      for (std::size_t i = 0; i < channels * plane; ++i) dst[i] = to_u8(f[i], features_q_);
      return;
    }
    for (std::size_t c = 0; c < channels; ++c)
      dst[c] = to_u8(int8::mean_quantized(f + c * plane, static_cast<std::int64_t>(plane), features_q_),
                     features_q_);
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
    // The reference's own requantization, into the next layer's u8 source.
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
  if (auto s = check_call(kInt8Kind, network_, EngineCall::kEncode); !s) return s.error();
  try {
    if (auto s = run_backbone(input, trace); !s) return s.error();
    std::vector<float> out(static_cast<std::size_t>(network_.output_size()));
    if (network_.netvlad() != nullptr) {
      netvlad_head(out, trace);
      return out;
    }
    vectorise_into_dense(network_.fc()->vectorisation);
    run_dense(out, trace);
    if (network_.head_kind == HeadKind::kFcnorm) reference::l2_normalize(out);
    return out;
  } catch (const dnnl::error& e) {
    return make_error("int8-onednn: encode failed: {}", e.what());
  }
}

platform::Result<std::vector<float>> Int8Engine::branch_impl(const FeatureMap& input, int8::QIntermediates* trace) {
  if (auto s = check_call(kInt8Kind, network_, EngineCall::kBranchVector); !s) return s.error();
  const PoseRegressorHead* pose = network_.pose_regressor();
  try {
    if (auto s = run_backbone(input, trace); !s) return s.error();
    // Dequantized as the reference, so regress() re-quantizes it losslessly.
    const memory::dims dims = features_.get_desc().dims();
    const auto channels = static_cast<std::size_t>(dims[1]);
    const auto plane = static_cast<std::size_t>(dims[2] * dims[3]);
    const ActivationQuant& q = features_q_;
    std::vector<float> out(static_cast<std::size_t>(network_.branch_vector_size()));
    with_values(features_, [&](const auto* f) {
      const auto dequantized = [&q](int v) { return q.scale * static_cast<float>(v - q.zero_point); };
      if (pose->vectorisation == Vectorisation::kFlatten) {
        for (std::size_t i = 0; i < channels * plane; ++i) out[i] = dequantized(f[i]);
        return;
      }
      for (std::size_t c = 0; c < channels; ++c)
        out[c] = dequantized(int8::mean_quantized(f + c * plane, static_cast<std::int64_t>(plane), q));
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
    // Both branches carry the backbone output's scale, so this re-quantization is exact.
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
        "which {}-bit weights can saturate (breaking parity with int8-reference); quantize with "
        "`retrace quantize --weight-bits {}` for this CPU",
        isa_name(isa), weight_bits, kPortableWeightBits);
  }
  return fmt::format(
      "oneDNN has no int8 kernels for this CPU (isa: {}) that compute what int8-reference computes",
      isa_name(isa));
#endif
}

std::string int8_unsupported_reason(const ModelFile& model) {
  auto params = quantization_from_json(model.metadata().quantization, model.network());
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
