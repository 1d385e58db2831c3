#include "tools/bench/onednn_int8_floor.h"

#include <algorithm>
#include <random>
#include <unordered_map>
#include <vector>

#include <fmt/format.h>
#include <oneapi/dnnl/dnnl.hpp>

#include "models/backbone_graph.h"

namespace retrace::tools::bench {

namespace {

using dnnl::memory;
using Tag = memory::format_tag;
using DataType = memory::data_type;

memory::dims dims_of(const models::TensorShape& s) { return {1, s.channels, s.height, s.width}; }

memory::dim element_count(const memory::dims& dims) {
  memory::dim n = 1;
  for (const memory::dim d : dims) n *= d;
  return n;
}

struct Step {
  dnnl::primitive primitive;
  std::unordered_map<int, memory> args;
};

class Floor final : public Int8Floor {
 public:
  void build(const models::NetworkDescription& network);
  void run_backbone() override { run(backbone_); }
  void run_projection() override { run(projection_); }
  std::string describe() const override {
    std::string text = "onednn int8 floor";
    for (const std::string& impl : impls_) text += "; " + impl;
    return text;
  }

 private:
  void run(const std::vector<Step>& steps) {
    for (const Step& s : steps) s.primitive.execute(stream_, s.args);
    stream_.wait();
  }
  void note(const std::string& impl) {
    if (std::find(impls_.begin(), impls_.end(), impl) == impls_.end()) impls_.push_back(impl);
  }
  // Random s8 weights in PyTorch order, reordered once into what the primitive wants.
  memory weights(const memory::dims& dims, const memory::desc& wanted) {
    std::vector<std::int8_t> values(static_cast<std::size_t>(element_count(dims)));
    for (auto& v : values) v = static_cast<std::int8_t>(static_cast<int>(rng_() % 255) - 127);
    const Tag tag = dims.size() == 5 ? Tag::goihw : (dims.size() == 4 ? Tag::oihw : Tag::oi);
    memory user({dims, DataType::s8, tag}, engine_, values.data());
    memory out(wanted, engine_);
    dnnl::reorder(user, out).execute(stream_, user, out);
    stream_.wait();
    return out;
  }
  // `x` itself when it has the layout `wanted`, else a new memory filled by a reorder step.
  memory reordered(const memory& x, const memory::desc& wanted) {
    if (x.get_desc() == wanted) return x;
    memory y(wanted, engine_);
    backbone_.push_back({dnnl::reorder(x, y), {{DNNL_ARG_FROM, x}, {DNNL_ARG_TO, y}}});
    return y;
  }
  memory filled(const memory::desc& md) {
    memory m(md, engine_);
    auto* p = static_cast<std::uint8_t*>(m.get_data_handle());
    for (std::size_t i = 0; i < md.get_size(); ++i) p[i] = static_cast<std::uint8_t>(rng_() % 64);
    return m;
  }

  dnnl::engine engine_{dnnl::engine::kind::cpu, 0};
  dnnl::stream stream_{engine_};
  std::mt19937 rng_{1};
  std::vector<Step> backbone_;
  std::vector<Step> projection_;
  std::vector<std::string> impls_;
};

void Floor::build(const models::NetworkDescription& network) {
  // The backbone's graph layer by layer, as the int8 engine runs it: each conv with its stride,
  // padding, groups and activation, each max-pool, each shortcut add (a plain u8 binary add).
  const models::BackboneGraph graph = models::lower(network.backbone);
  std::vector<memory> outputs(graph.layers.size());
  const memory input = filled({dims_of(graph.input), DataType::u8, Tag::nhwc});
  const auto output_of = [&](int index) {
    return index < 0 ? input : outputs[static_cast<std::size_t>(index)];
  };
  for (std::size_t i = 0; i < graph.layers.size(); ++i) {
    const models::BackboneLayer& l = graph.layers[i];
    memory x = output_of(l.input);
    if (l.op == models::LayerOp::kMaxPool) {
      const memory::dim k = l.kernel;
      const dnnl::pooling_forward::primitive_desc pd(
          dnnl::pooling_forward::desc(dnnl::prop_kind::forward_inference, dnnl::algorithm::pooling_max,
                                      x.get_desc(), memory::desc(dims_of(l.out), DataType::u8, Tag::any),
                                      {k, k}, {l.stride, l.stride}, {0, 0}, {0, 0}),
          engine_);
      note(fmt::format("pool: {}", pd.impl_info_str()));
      memory dst(pd.dst_desc(), engine_);
      backbone_.push_back({dnnl::pooling_forward(pd), {{DNNL_ARG_SRC, x}, {DNNL_ARG_DST, dst}}});
      outputs[i] = dst;
      continue;
    }
    if (l.op == models::LayerOp::kAdd) {
      memory r = reordered(output_of(l.residual), x.get_desc());
      const dnnl::binary::primitive_desc pd(
          dnnl::binary::desc(dnnl::algorithm::binary_add, x.get_desc(), r.get_desc(),
                             memory::desc(dims_of(l.out), DataType::u8, Tag::any)),
          engine_);
      note(fmt::format("add: {}", pd.impl_info_str()));
      memory dst(pd.dst_desc(), engine_);
      backbone_.push_back(
          {dnnl::binary(pd), {{DNNL_ARG_SRC_0, x}, {DNNL_ARG_SRC_1, r}, {DNNL_ARG_DST, dst}}});
      outputs[i] = dst;
      continue;
    }
    const memory::dim o = l.out.channels;
    const memory::dim k = l.kernel;
    const memory::dim g = l.groups;
    const memory::dims w_dims =
        g == 1 ? memory::dims{o, l.in.channels, k, k} : memory::dims{g, o / g, l.in.channels / g, k, k};
    const memory::desc src_md(dims_of(l.in), DataType::u8, Tag::any);
    const memory::desc w_md(w_dims, DataType::s8, Tag::any);
    const memory::desc bias_md({o}, DataType::s32, Tag::x);
    const memory::desc dst_md(dims_of(l.out), DataType::u8, Tag::any);
    dnnl::primitive_attr attr;
    attr.set_output_scales(1 << 1, std::vector<float>(static_cast<std::size_t>(o), 1.0F / 512.0F));
    dnnl::post_ops ops;
    if (l.activation == models::Activation::kRelu)
      ops.append_eltwise(1.0F, dnnl::algorithm::eltwise_relu, 0.0F, 0.0F);
    if (l.activation == models::Activation::kRelu6)
      ops.append_eltwise(1.0F, dnnl::algorithm::eltwise_clip, 0.0F, 255.0F);
    attr.set_post_ops(ops);
    const dnnl::convolution_forward::primitive_desc pd(
        dnnl::convolution_forward::desc(
            dnnl::prop_kind::forward_inference, dnnl::algorithm::convolution_direct, src_md, w_md, bias_md,
            dst_md, {l.stride, l.stride}, {l.pad.top, l.pad.left}, {l.pad.bottom, l.pad.right}),
        attr, engine_);
    note(fmt::format("{}: {}", l.depthwise() ? "dw conv" : "conv", pd.impl_info_str()));
    x = reordered(x, pd.src_desc());
    memory dst(pd.dst_desc(), engine_);
    memory bias(bias_md, engine_);
    std::fill_n(static_cast<std::int32_t*>(bias.get_data_handle()), o, 0);
    backbone_.push_back({dnnl::convolution_forward(pd),
                         {{DNNL_ARG_SRC, x},
                          {DNNL_ARG_WEIGHTS, weights(w_dims, pd.weights_desc())},
                          {DNNL_ARG_BIAS, bias},
                          {DNNL_ARG_DST, dst}}});
    outputs[i] = dst;
  }
  const models::NetVladHead* head = network.netvlad();
  if (head == nullptr || head->output_dim == 0) return;
  const memory::dim in = memory::dim{head->clusters} * head->dim;
  const memory::dim out = head->output_dim;
  const memory::desc src_md({1, in}, DataType::u8, Tag::nc);
  const memory::desc dst_md({1, out}, DataType::f32, Tag::nc);
  dnnl::primitive_attr attr;
  attr.set_output_scales(1 << 1, std::vector<float>(static_cast<std::size_t>(out), 1.0F / 4096.0F));
  const dnnl::inner_product_forward::primitive_desc pd(
      dnnl::inner_product_forward::desc(dnnl::prop_kind::forward_inference, src_md,
                                        memory::desc({out, in}, DataType::s8, Tag::any), dst_md),
      attr, engine_);
  note(fmt::format("ip: {}", pd.impl_info_str()));
  projection_.push_back({dnnl::inner_product_forward(pd),
                         {{DNNL_ARG_SRC, filled(src_md)},
                          {DNNL_ARG_WEIGHTS, weights({out, in}, pd.weights_desc())},
                          {DNNL_ARG_DST, memory(dst_md, engine_)}}});
}

}  // namespace

platform::Result<std::unique_ptr<Int8Floor>> make_int8_floor(const models::NetworkDescription& network) {
  try {
    auto floor = std::make_unique<Floor>();
    floor->build(network);
    return std::unique_ptr<Int8Floor>(std::move(floor));
  } catch (const dnnl::error& e) {
    return platform::make_error("int8 floor: oneDNN refused {}: {}", network.name, e.what());
  }
}

}  // namespace retrace::tools::bench
