#include "models/onnx/onnx_model.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <initializer_list>
#include <limits>
#include <optional>
#include <sstream>

#include <fmt/format.h>
#include <onnx/onnx_pb.h>

#include "models/backbone_graph.h"
#include "models/random_model.h"
#include "platform/file_io.h"

namespace retrace::models::onnx {

namespace {

using platform::make_error;
using Weights = std::map<std::string, std::vector<float>>;

// Initializer names: PyTorch's, so pytorch-NetVlad and torchvision tooling recognise them.
TorchLayout layout_for(const NetworkDescription& network) {
  return network.netvlad() != nullptr ? TorchLayout::kPytorchNetvlad : TorchLayout::kTorchvision;
}

// Appends nodes with generated, unique output names; the graph reads in forward order.
class GraphBuilder {
 public:
  explicit GraphBuilder(::onnx::GraphProto* graph) : graph_(graph) {}

  struct Attr {
    std::string name;
    std::vector<std::int64_t> ints;  // INTS unless `is_int`
    bool is_int = false;
    std::optional<float> f;
  };
  static Attr ints(std::string name, std::vector<std::int64_t> v) { return {std::move(name), std::move(v), false, {}}; }
  static Attr one(std::string name, std::int64_t v) { return {std::move(name), {v}, true, {}}; }
  static Attr real(std::string name, float v) { return {std::move(name), {}, false, v}; }

  std::string node(const std::string& op, std::initializer_list<std::string> inputs, std::vector<Attr> attrs = {},
                   std::string output = {}) {
    ::onnx::NodeProto* n = graph_->add_node();
    n->set_op_type(op);
    n->set_name(fmt::format("{}_{}", op, count_));
    for (const std::string& in : inputs) n->add_input(in);
    if (output.empty()) output = fmt::format("{}_{}", op, count_);
    ++count_;
    n->add_output(output);
    for (const Attr& a : attrs) {
      ::onnx::AttributeProto* attr = n->add_attribute();
      attr->set_name(a.name);
      if (a.f) {
        attr->set_type(::onnx::AttributeProto::FLOAT);
        attr->set_f(*a.f);
      } else if (a.is_int) {
        attr->set_type(::onnx::AttributeProto::INT);
        attr->set_i(a.ints.front());
      } else {
        attr->set_type(::onnx::AttributeProto::INTS);
        for (const std::int64_t v : a.ints) attr->add_ints(v);
      }
    }
    return output;
  }

  void floats(const std::string& name, const std::vector<std::int64_t>& shape, const std::vector<float>& values) {
    ::onnx::TensorProto* t = graph_->add_initializer();
    t->set_name(name);
    t->set_data_type(::onnx::TensorProto::FLOAT);
    for (const std::int64_t d : shape) t->add_dims(d);
    t->set_raw_data(values.data(), values.size() * sizeof(float));  // little-endian hosts only, as safetensors
  }

  // A constant int64 vector (Reshape targets), stored once per distinct value.
  std::string shape_constant(const std::vector<std::int64_t>& values) {
    std::string name = "shape";
    for (const std::int64_t v : values) name += fmt::format("_{}", v);
    if (std::find(constants_.begin(), constants_.end(), name) != constants_.end()) return name;
    constants_.push_back(name);
    ::onnx::TensorProto* t = graph_->add_initializer();
    t->set_name(name);
    t->set_data_type(::onnx::TensorProto::INT64);
    t->add_dims(static_cast<std::int64_t>(values.size()));
    for (const std::int64_t v : values) t->add_int64_data(v);
    return name;
  }

  // A constant float scalar (0-d tensor, Clip's bounds), stored once under `name`.
  std::string scalar(const std::string& name, float v) {
    if (std::find(constants_.begin(), constants_.end(), name) != constants_.end()) return name;
    constants_.push_back(name);
    floats(name, {}, {v});
    return name;
  }

  void value(bool input, const std::string& name, const std::vector<std::int64_t>& shape) {
    ::onnx::ValueInfoProto* v = input ? graph_->add_input() : graph_->add_output();
    v->set_name(name);
    auto* type = v->mutable_type()->mutable_tensor_type();
    type->set_elem_type(::onnx::TensorProto::FLOAT);
    for (const std::int64_t d : shape) type->mutable_shape()->add_dim()->set_dim_value(d);
  }

 private:
  ::onnx::GraphProto* graph_;
  int count_ = 0;
  std::vector<std::string> constants_;
};

using Attr = GraphBuilder::Attr;

// Retrace tensor name -> initializer name, and the initializers themselves (PyTorch shapes).
struct Names {
  std::map<std::string, std::string> torch;
};

Names add_initializers(GraphBuilder& g, const NetworkDescription& network, const Weights& weights,
                       bool backbone, bool head) {
  Names names;
  for (const TorchName& t : torch_names(network, layout_for(network))) {
    names.torch[t.retrace_name] = t.torch_name;
    const bool is_backbone = t.retrace_name.starts_with("backbone.");
    if (is_backbone ? backbone : head) g.floats(t.torch_name, t.torch_shape, weights.at(t.retrace_name));
  }
  return names;
}

// The backbone graph (models/backbone_graph.h) node for node: a conv is Conv (pads in ONNX's
// [top, left, bottom, right] order, `group` for depthwise convs) and its activation, Relu or, for
// ReLU6, Clip(0, 6) with the bounds as scalar initializer inputs (the form from opset 11 on, which
// torch.onnx writes too; OpenCV DNN 4.6 still wants opset 6's attributes, which
// ExportOptions::opencv_4_6_clip writes); a max-pool is MaxPool, an add Add.
std::string add_backbone(GraphBuilder& g, const NetworkDescription& network, const Names& names,
                         const ExportOptions& options, std::string x) {
  const BackboneGraph graph = lower(network.backbone);
  std::vector<std::string> outputs(graph.layers.size());
  const auto output_of = [&](int index) { return index < 0 ? x : outputs[static_cast<std::size_t>(index)]; };
  for (std::size_t i = 0; i < graph.layers.size(); ++i) {
    const BackboneLayer& l = graph.layers[i];
    const std::string in = output_of(l.input);
    switch (l.op) {
      case LayerOp::kConv: {
        std::vector<Attr> attrs = {
            GraphBuilder::ints("kernel_shape", {l.kernel, l.kernel}),
            GraphBuilder::ints("pads", {l.pad.top, l.pad.left, l.pad.bottom, l.pad.right}),
            GraphBuilder::ints("strides", {l.stride, l.stride})};
        if (l.groups != 1) attrs.push_back(GraphBuilder::one("group", l.groups));
        std::string y =
            g.node("Conv", {in, names.torch.at(l.name + ".weight"), names.torch.at(l.name + ".bias")},
                   std::move(attrs));
        if (l.activation == Activation::kRelu) y = g.node("Relu", {y});
        if (l.activation == Activation::kRelu6 && options.opencv_4_6_clip) {
          y = g.node("Clip", {y}, {GraphBuilder::real("min", 0.0F), GraphBuilder::real("max", 6.0F)});
        } else if (l.activation == Activation::kRelu6) {
          y = g.node("Clip", {y, g.scalar("clip.min", 0.0F), g.scalar("clip.max", 6.0F)});
        }
        outputs[i] = y;
        break;
      }
      case LayerOp::kMaxPool:
        outputs[i] = g.node("MaxPool", {in},
                            {GraphBuilder::ints("kernel_shape", {l.kernel, l.kernel}),
                             GraphBuilder::ints("strides", {l.stride, l.stride})});
        break;
      case LayerOp::kAdd:
        outputs[i] = g.node("Add", {in, output_of(l.residual)});
        break;
    }
  }
  return graph.layers.empty() ? x : outputs.back();
}

// x / ||x||_2 along `axis`, spelt as ReduceL2 and Div (what torch.onnx writes for F.normalize):
// OpenCV DNN 4.6 has no LpNormalization. Without the reference's epsilon, which only matters for
// an all-zero vector.
std::string l2(GraphBuilder& g, const std::string& x, std::int64_t axis) {
  const std::string norm = g.node("ReduceL2", {x}, {GraphBuilder::ints("axes", {axis}), GraphBuilder::one("keepdims", 1)});
  return g.node("Div", {x, norm});
}

std::string add_netvlad(GraphBuilder& g, const NetworkDescription& network, const Names& names, std::string x) {
  const NetVladHead& h = *network.netvlad();
  const std::int64_t k = h.clusters;
  const std::int64_t d = h.dim;
  const BackboneSpec::OutputShape out = network.backbone.output_shape();
  const std::int64_t n = std::int64_t{out.height} * out.width;
  if (h.normalize_input) x = l2(g, x, 1);
  std::string a = g.node("Conv", {x, names.torch.at("netvlad.assign.weight"), names.torch.at("netvlad.assign.bias")},
                         {GraphBuilder::ints("kernel_shape", {1, 1})});
  a = g.node("Softmax", {a}, {GraphBuilder::one("axis", 1)});
  a = g.node("Reshape", {a, g.shape_constant({1, k, n})});
  const std::string xt = g.node("Transpose", {g.node("Reshape", {x, g.shape_constant({1, d, n})})},
                                {GraphBuilder::ints("perm", {0, 2, 1})});
  // V = A X^T - (A 1) .* C; the mass term as a product with a 2-d ones matrix [N, D] keeps every
  // operand the same shape (no broadcasting, which not every runtime does for 3-d tensors).
  g.floats("netvlad.ones", {n, d}, std::vector<float>(static_cast<std::size_t>(n * d), 1.0F));
  const std::string mass = g.node("MatMul", {a, "netvlad.ones"});
  const std::string c = g.node("Reshape", {names.torch.at("netvlad.centroids"), g.shape_constant({1, k, d})});
  std::string v = g.node("Sub", {g.node("MatMul", {a, xt}), g.node("Mul", {mass, c})});
  v = l2(g, v, 2);
  v = l2(g, g.node("Reshape", {v, g.shape_constant({1, k * d})}), 1);
  if (h.output_dim == 0) return v;
  // pytorch-NetVlad's WPCA: a 1x1 conv over the [KD, 1, 1] map.
  v = g.node("Conv", {g.node("Reshape", {v, g.shape_constant({1, k * d, 1, 1})}), names.torch.at("projection.weight"),
                      names.torch.at("projection.bias")},
             {GraphBuilder::ints("kernel_shape", {1, 1})});
  return l2(g, g.node("Flatten", {v}, {GraphBuilder::one("axis", 1)}), 1);
}

std::string vectorise(GraphBuilder& g, Vectorisation how, const std::string& x) {
  const std::string v = how == Vectorisation::kGlobalAverage ? g.node("GlobalAveragePool", {x}) : x;
  return g.node("Flatten", {v}, {GraphBuilder::one("axis", 1)});
}

std::string add_dense(GraphBuilder& g, const std::vector<DenseLayer>& layers, std::string_view prefix,
                      const Names& names, std::string x) {
  for (std::size_t i = 0; i < layers.size(); ++i) {
    const std::string p = fmt::format("{}.fc{}", prefix, i + 1);
    x = g.node("Gemm", {x, names.torch.at(p + ".weight"), names.torch.at(p + ".bias")}, {GraphBuilder::one("transB", 1)});
    if (layers[i].activation == Activation::kRelu) x = g.node("Relu", {x});
    if (layers[i].activation == Activation::kLeakyRelu) {
      x = g.node("LeakyRelu", {x}, {GraphBuilder::real("alpha", layers[i].negative_slope)});
    }
  }
  return x;
}

void rename_output(::onnx::GraphProto* graph, const std::string& from, const std::string& to) {
  for (auto& node : *graph->mutable_node()) {
    for (auto& out : *node.mutable_output()) {
      if (out == from) out = to;
    }
  }
}

std::vector<std::int64_t> input_shape(const BackboneSpec& bb) {
  return {1, bb.input_channels, bb.input_height, bb.input_width};
}

}  // namespace

platform::Result<std::string> export_onnx(const ModelMetadata& metadata, const Weights& weights,
                                          const ExportOptions& options) {
  const NetworkDescription& network = metadata.network;
  if (auto s = validate(network); !s) return s.error();
  if (metadata.quantization != "{}" && !metadata.quantization.empty()) {
    return make_error("export-onnx: {} is an int8 model; only fp32 models are exported", network.name);
  }
  for (const TensorSpec& spec : expected_tensors(network)) {
    const auto it = weights.find(spec.name);
    std::size_t n = 1;
    for (const std::int64_t dim : spec.shape) n *= static_cast<std::size_t>(dim);
    if (it == weights.end() || it->second.size() != n) {
      return make_error("export-onnx: tensor \"{}\": expected {} values, found {}", spec.name, n,
                        it == weights.end() ? 0 : it->second.size());
    }
  }
  ::onnx::ModelProto model;
  model.set_ir_version(7);  // ONNX 1.8+, opset 13 era
  model.set_producer_name("retrace");
  model.set_model_version(1);
  model.add_opset_import()->set_version(kOpset);
  for (const auto& [key, value] : metadata_to_strings(metadata)) {
    auto* prop = model.add_metadata_props();
    prop->set_key(key);
    prop->set_value(value);
  }
  ::onnx::GraphProto* graph = model.mutable_graph();
  graph->set_name(network.name);
  GraphBuilder g(graph);
  const BackboneSpec& bb = network.backbone;
  const PoseRegressorHead* pose = network.pose_regressor();
  const bool backbone = pose == nullptr || options.pose_part != PosePart::kHead;
  const bool head = pose == nullptr || options.pose_part != PosePart::kBranch;
  const Names names = add_initializers(g, network, weights, backbone, head);

  std::string out;
  std::string out_name = "descriptor";
  std::int64_t out_size = network.output_size();
  if (pose == nullptr) {
    g.value(true, "input", input_shape(bb));
    out = add_backbone(g, network, names, options, "input");
    if (network.netvlad() != nullptr) {
      out = add_netvlad(g, network, names, out);
    } else {
      out = add_dense(g, network.fc()->layers, "fc", names, vectorise(g, network.fc()->vectorisation, out));
      if (network.head_kind == HeadKind::kFcnorm) out = l2(g, out, 1);
    }
  } else if (options.pose_part == PosePart::kBranch) {
    g.value(true, "image", input_shape(bb));
    out = vectorise(g, pose->vectorisation, add_backbone(g, network, names, options, "image"));
    out_name = "branch";
    out_size = network.branch_vector_size();
  } else {
    std::string a = "branch_a";
    std::string b = "branch_b";
    if (options.pose_part == PosePart::kBoth) {
      g.value(true, "image_a", input_shape(bb));
      g.value(true, "image_b", input_shape(bb));
      a = vectorise(g, pose->vectorisation, add_backbone(g, network, names, options, "image_a"));
      b = vectorise(g, pose->vectorisation, add_backbone(g, network, names, options, "image_b"));
    } else {
      g.value(true, "branch_a", {1, network.branch_vector_size()});
      g.value(true, "branch_b", {1, network.branch_vector_size()});
    }
    out = add_dense(g, pose->layers, "regressor", names, g.node("Concat", {a, b}, {GraphBuilder::one("axis", 1)}));
    out_name = "pose";
  }
  rename_output(graph, out, out_name);
  g.value(false, out_name, {1, out_size});

  std::string bytes;
  if (!model.SerializeToString(&bytes)) return make_error("export-onnx: {}: protobuf serialisation failed", network.name);
  return bytes;
}

platform::Status export_onnx_file(const ModelFile& model, const std::string& path, const ExportOptions& options) {
  Weights weights;
  for (const TensorSpec& spec : expected_tensors(model.network())) {
    auto values = model.read_f32(spec.name);
    if (!values) return make_error("{}: {}", model.label(), values.message());
    weights.emplace(spec.name, std::move(*values));
  }
  auto bytes = export_onnx(model.metadata(), weights, options);
  if (!bytes) return bytes.error();
  return platform::write_file_atomically(path, std::string_view(*bytes));
}

namespace {

struct Initializer {
  std::vector<std::int64_t> shape;
  std::vector<float> values;
};
using Initializers = std::map<std::string, Initializer>;

platform::Result<Initializer> read_tensor(const ::onnx::TensorProto& t, std::string_view what,
                                          const std::string& label) {
  Initializer init;
  std::int64_t n = 1;
  for (const std::int64_t d : t.dims()) {
    if (d < 0 || d > (std::int64_t{1} << 34))
      return make_error("{}: {} \"{}\": dimension {} out of range", label, what, t.name(), d);
    init.shape.push_back(d);
    // Checked before multiplying: two dimensions of 2^34 would overflow int64 (fuzz_onnx).
    if (d > 0 && n > (std::int64_t{1} << 34) / d) {
      return make_error("{}: {} \"{}\" is too large", label, what, t.name());
    }
    n *= d;
  }
  if (t.has_data_location() && t.data_location() == ::onnx::TensorProto::EXTERNAL) {
    return make_error("{}: {} \"{}\" uses external data, which is not supported", label, what, t.name());
  }
  if (!t.raw_data().empty()) {
    if (t.raw_data().size() != static_cast<std::size_t>(n) * sizeof(float)) {
      return make_error("{}: {} \"{}\": expected {} bytes of raw data for shape, found {}", label, what,
                        t.name(), n * 4, t.raw_data().size());
    }
    init.values.resize(static_cast<std::size_t>(n));
    std::memcpy(init.values.data(), t.raw_data().data(), t.raw_data().size());
  } else {
    if (t.float_data_size() != n) {
      return make_error("{}: {} \"{}\": expected {} floats, found {}", label, what, t.name(), n,
                        t.float_data_size());
    }
    init.values.assign(t.float_data().begin(), t.float_data().end());
  }
  return init;
}

platform::Result<Initializers> read_initializers(const ::onnx::GraphProto& graph, const std::string& label) {
  Initializers out;
  for (const ::onnx::TensorProto& t : graph.initializer()) {
    if (t.data_type() != ::onnx::TensorProto::FLOAT) continue;  // shapes and other constants
    auto init = read_tensor(t, "initializer", label);
    if (!init) return init.error();
    out.emplace(t.name(), std::move(*init));
  }
  return out;
}

// pytorch-NetVlad's head: pool.centroids [K, D] and an optional WPCA.0.weight projection.
platform::Result<NetVladHead> infer_netvlad_head(const Initializers& inits, const std::string& label) {
  const auto c = inits.find("pool.centroids");
  if (c == inits.end() || c->second.shape.size() != 2) {
    return make_error("{}: initializer \"pool.centroids\" [K, D] missing", label);
  }
  NetVladHead h;
  h.clusters = static_cast<int>(c->second.shape[0]);
  h.dim = static_cast<int>(c->second.shape[1]);
  h.normalize_input = true;
  const auto p = inits.find("WPCA.0.weight");
  h.output_dim = p == inits.end() ? 0 : static_cast<int>(p->second.shape.empty() ? 0 : p->second.shape[0]);
  return h;
}

// pytorch-NetVlad's encoder is torchvision's VGG features cut before the last ReLU and pool; the
// module indices give the blocks back (conv, relu = +2 within a block; a pool adds one more).
platform::Result<NetworkDescription> infer_netvlad(const Initializers& inits, int input_h, int input_w,
                                                   const std::string& label) {
  std::vector<std::pair<int, const Initializer*>> convs;
  for (const auto& [name, init] : inits) {
    int index = 0;
    char tail[16] = {};
    if (std::sscanf(name.c_str(), "encoder.%d.%15s", &index, tail) == 2 && std::string(tail) == "weight") {
      if (init.shape.size() != 4 || init.shape[2] != 3 || init.shape[3] != 3) {
        return make_error("{}: initializer \"{}\": expected a 3x3 conv weight [O, I, 3, 3]", label, name);
      }
      convs.emplace_back(index, &init);
    }
  }
  if (convs.empty()) return make_error("{}: no encoder.N.weight initializers: not the pytorch-NetVlad layout", label);
  std::sort(convs.begin(), convs.end());
  NetworkDescription n;
  n.name = "netvlad-imported";
  n.head_kind = HeadKind::kNetvlad;
  n.backbone.input_channels = static_cast<int>(convs.front().second->shape[1]);
  n.backbone.input_height = input_h;
  n.backbone.input_width = input_w;
  n.backbone.relu_after_last_conv = false;
  n.backbone.pool_after_last_block = false;
  for (std::size_t i = 0; i < convs.size(); ++i) {
    const int channels = static_cast<int>(convs[i].second->shape[0]);
    // In 64 bits: the indices are any int the names hold (fuzz_onnx found INT_MAX - INT_MIN).
    const std::int64_t step = i == 0 ? 0 : std::int64_t{convs[i].first} - convs[i - 1].first;
    const bool new_block = i == 0 || step == 3;
    if (!new_block && step != 2) {
      return make_error("{}: encoder.{} follows encoder.{}: expected VGG's conv-ReLU(-pool) module order", label,
                        convs[i].first, convs[i - 1].first);
    }
    if (new_block) {
      n.backbone.blocks.push_back({1, channels});
    } else if (channels != n.backbone.blocks.back().channels) {
      return make_error("{}: encoder.{}.weight has {} output channels, its block has {}", label, convs[i].first,
                        channels, n.backbone.blocks.back().channels);
    } else {
      ++n.backbone.blocks.back().convs;
    }
  }
  auto head = infer_netvlad_head(inits, label);
  if (!head) return head.error();
  n.head = *head;
  if (auto s = validate(n); !s) return make_error("{}: the inferred network is not valid: {}", label, s.message());
  return n;
}

// --- MobileNetV2 graphs -----------------------------------------------------------------------
//
// A MobileNetV2 file (torchvision's mobilenet_v2 through torch.onnx.export in eval mode, our own
// export without its metadata) names its tensors arbitrarily ("onnx::Conv_538"), so its backbone is
// read from the graph itself: the Conv, Relu / Clip(0, 6), Add (and an unfused
// BatchNormalization) nodes from the input on, up to the first node of another kind (the head).

// A conv or add as the walk found it; `layer` holds op, input, residual, kernel, stride, pad,
// groups and activation, the channels are the weight's.
struct WalkedLayer {
  BackboneLayer layer;
  std::string node;       // the ONNX node, for messages
  std::string output;     // the tensor its value is now (after a folded BatchNormalization / activation)
  bool consumed = false;  // read by a later conv or add: nothing may be fused into it any more
  int in_channels = 0;
  int out_channels = 0;
  std::vector<float> weight;  // [O, I / groups, k, k], batch norm folded
  std::vector<float> bias;    // [O]
};

struct WalkedBackbone {
  std::string input;        // the graph input's name
  TensorShape input_shape;  // {channels, height, width}; 0 where the graph does not fix it
  std::vector<WalkedLayer> layers;
};

std::string node_label(const ::onnx::NodeProto& node) {
  const std::string& name = node.name().empty() && node.output_size() > 0 ? node.output(0) : node.name();
  return fmt::format("node \"{}\" ({})", name, node.op_type());
}

const ::onnx::AttributeProto* attribute(const ::onnx::NodeProto& node, std::string_view name) {
  for (const ::onnx::AttributeProto& a : node.attribute()) {
    if (a.name() == name) return &a;
  }
  return nullptr;
}

std::vector<std::int64_t> ints_or(const ::onnx::NodeProto& node, std::string_view name,
                                  std::vector<std::int64_t> otherwise) {
  const ::onnx::AttributeProto* a = attribute(node, name);
  if (a == nullptr) return otherwise;
  return {a->ints().begin(), a->ints().end()};
}

class BackboneWalk {
 public:
  BackboneWalk(const ::onnx::ModelProto& model, const std::string& label) : model_(model), label_(label) {}

  platform::Result<WalkedBackbone> run() {
    const ::onnx::GraphProto& graph = model_.graph();
    for (const ::onnx::TensorProto& t : graph.initializer()) {
      if (t.data_type() == ::onnx::TensorProto::FLOAT) constants_[t.name()] = &t;
    }
    for (const ::onnx::NodeProto& node : graph.node()) {
      const ::onnx::AttributeProto* value = attribute(node, "value");
      if (node.op_type() == "Constant" && value != nullptr && value->has_t() && node.output_size() == 1 &&
          value->t().data_type() == ::onnx::TensorProto::FLOAT) {
        constants_[node.output(0)] = &value->t();
      }
    }
    // Before IR version 4 the initializers are listed among the inputs too.
    for (const ::onnx::ValueInfoProto& v : graph.input()) {
      if (constants_.contains(v.name())) continue;
      result_.input = v.name();
      const auto& shape = v.type().tensor_type().shape();
      if (shape.dim_size() == 4) {
        result_.input_shape = {static_cast<int>(shape.dim(1).dim_value()),
                               static_cast<int>(shape.dim(2).dim_value()),
                               static_cast<int>(shape.dim(3).dim_value())};
      }
      break;
    }
    if (result_.input.empty()) return make_error("{}: the graph has no input", label_);
    producer_[result_.input] = -1;
    for (const ::onnx::NodeProto& node : graph.node()) {
      const std::string& op = node.op_type();
      if (op == "Constant") continue;
      // Every node of the walk names its output (node.output(0) of a node without one read past
      // the protobuf array: fuzz_onnx).
      if (node.output_size() != 1 &&
          (op == "Conv" || op == "BatchNormalization" || op == "Relu" || op == "Clip" || op == "Add")) {
        return make_error("{}: {}: expected one output, found {}", label_, node_label(node),
                          node.output_size());
      }
      platform::Status s;
      if (op == "Conv") {
        // pytorch-NetVlad's assignment and WPCA are 1x1 convs too, but of the head.
        if (node.input_size() >= 2 &&
            (node.input(1) == "pool.conv.weight" || node.input(1) == "WPCA.0.weight"))
          break;
        s = conv(node);
      } else if (op == "BatchNormalization") {
        s = batch_norm(node);
      } else if (op == "Relu" || op == "Clip") {
        s = activation(node);
      } else if (op == "Add") {
        s = add(node);
      } else {
        break;  // the head
      }
      if (!s) return s.error();
    }
    if (result_.layers.empty())
      return make_error("{}: no Conv node reads the graph input \"{}\"", label_, result_.input);
    return std::move(result_);
  }

 private:
  // The layer (or -1, the graph input) whose current value input `input` of `node` reads.
  platform::Result<int> source(const ::onnx::NodeProto& node, int input) {
    const auto it = node.input_size() > input ? producer_.find(node.input(input)) : producer_.end();
    if (it == producer_.end()) {
      return make_error(
          "{}: {} reads \"{}\": expected the graph input or the output of an earlier Conv, "
          "activation or Add",
          label_, node_label(node), node.input_size() > input ? node.input(input) : "");
    }
    // An earlier name of a value something was fused into since (a conv's output before its ReLU6).
    if (it->second >= 0 && result_.layers[static_cast<std::size_t>(it->second)].output != it->first) {
      return make_error(
          "{}: {} reads \"{}\", which {} has since folded into \"{}\": expected one reader per value", label_,
          node_label(node), it->first, result_.layers[static_cast<std::size_t>(it->second)].node,
          result_.layers[static_cast<std::size_t>(it->second)].output);
    }
    return it->second;
  }

  platform::Result<Initializer> constant(const ::onnx::NodeProto& node, int input, std::string_view what) {
    const auto it = node.input_size() > input ? constants_.find(node.input(input)) : constants_.end();
    if (it == constants_.end()) {
      return make_error("{}: {}: expected its {} (input {}) to be a float initializer or Constant", label_,
                        node_label(node), what, input);
    }
    return read_tensor(*it->second, "initializer", label_);
  }

  // A conv layer whose current value `node` reads and into which it may fold (nobody has read it).
  platform::Result<WalkedLayer*> fusable(const ::onnx::NodeProto& node, std::string_view expected) {
    auto from = source(node, 0);
    if (!from) return from.error();
    WalkedLayer* l = *from < 0 ? nullptr : &result_.layers[static_cast<std::size_t>(*from)];
    if (l == nullptr || l->layer.op != LayerOp::kConv || l->consumed ||
        l->layer.activation != Activation::kNone) {
      return make_error("{}: {}: expected {}", label_, node_label(node), expected);
    }
    return l;
  }

  platform::Status conv(const ::onnx::NodeProto& node) {
    auto from = source(node, 0);
    if (!from) return from.error();
    auto weight = constant(node, 1, "weight");
    if (!weight) return weight.error();
    const std::vector<std::int64_t>& ws = weight->shape;
    if (ws.size() != 4 || ws[2] != ws[3]) {
      return make_error("{}: {}: expected a square 2-d kernel [O, I / group, k, k]", label_,
                        node_label(node));
    }
    WalkedLayer w;
    w.node = node_label(node);
    w.output = node.output(0);
    BackboneLayer& l = w.layer;
    l.op = LayerOp::kConv;
    l.input = *from;
    l.kernel = static_cast<int>(ws[2]);
    const std::vector<std::int64_t> strides = ints_or(node, "strides", {1, 1});
    const std::vector<std::int64_t> pads = ints_or(node, "pads", {0, 0, 0, 0});
    const std::vector<std::int64_t> dilations = ints_or(node, "dilations", {1, 1});
    const std::vector<std::int64_t> kernel = ints_or(node, "kernel_shape", {ws[2], ws[3]});
    const ::onnx::AttributeProto* group = attribute(node, "group");
    const ::onnx::AttributeProto* auto_pad = attribute(node, "auto_pad");
    if (strides.size() != 2 || strides[0] != strides[1] || pads.size() != 4 ||
        dilations != std::vector<std::int64_t>{1, 1} || kernel != std::vector<std::int64_t>{ws[2], ws[3]} ||
        (auto_pad != nullptr && auto_pad->s() != "NOTSET")) {
      return make_error(
          "{}: {}: expected equal strides, explicit pads [top, left, bottom, right], no dilation "
          "and kernel_shape matching the weight",
          label_, w.node);
    }
    l.stride = static_cast<int>(strides[0]);
    l.pad = {static_cast<int>(pads[0]), static_cast<int>(pads[1]), static_cast<int>(pads[2]),
             static_cast<int>(pads[3])};
    l.groups = group == nullptr ? 1 : static_cast<int>(group->i());
    w.out_channels = static_cast<int>(ws[0]);
    w.in_channels = static_cast<int>(ws[1]) * l.groups;
    const int have = *from < 0 ? result_.input_shape.channels
                               : result_.layers[static_cast<std::size_t>(*from)].out_channels;
    if (l.groups < 1 || w.out_channels % l.groups != 0 || (have > 0 && have != w.in_channels)) {
      return make_error("{}: {}: weight [{}, {}, {}, {}] with group {} does not fit its {}-channel input",
                        label_, w.node, ws[0], ws[1], ws[2], ws[3], l.groups, have);
    }
    w.weight = std::move(weight->values);
    if (node.input_size() >= 3 && !node.input(2).empty()) {
      auto bias = constant(node, 2, "bias");
      if (!bias) return bias.error();
      if (bias->shape != std::vector<std::int64_t>{ws[0]}) {
        return make_error("{}: {}: expected a bias of shape [{}]", label_, w.node, ws[0]);
      }
      w.bias = std::move(bias->values);
    } else {
      w.bias.assign(static_cast<std::size_t>(ws[0]), 0.0F);
    }
    return push(std::move(w), {*from});
  }

  // y = scale (x - mean) / sqrt(var + epsilon) + B, folded into the conv before it:
  // W' = W s, b' = (b - mean) s + B with s = scale / sqrt(var + epsilon), per output channel.
  platform::Status batch_norm(const ::onnx::NodeProto& node) {
    auto l = fusable(node, "BatchNormalization directly after a Conv (before its activation)");
    if (!l) return l.error();
    WalkedLayer& conv = **l;
    const ::onnx::AttributeProto* eps = attribute(node, "epsilon");
    const double epsilon = eps == nullptr ? 1e-5 : eps->f();
    std::vector<std::vector<float>> params;
    for (int i = 1; i <= 4; ++i) {
      static constexpr std::string_view kWhat[] = {"", "scale", "B", "input_mean", "input_var"};
      auto p = constant(node, i, kWhat[i]);
      if (!p) return p.error();
      if (p->values.size() != static_cast<std::size_t>(conv.out_channels)) {
        return make_error("{}: {}: expected {} with {} values (the Conv's output channels), found {}", label_,
                          node_label(node), kWhat[i], conv.out_channels, p->values.size());
      }
      params.push_back(std::move(p->values));
    }
    const std::size_t per_channel = conv.weight.size() / static_cast<std::size_t>(conv.out_channels);
    for (std::size_t o = 0; o < static_cast<std::size_t>(conv.out_channels); ++o) {
      const double s = params[0][o] / std::sqrt(static_cast<double>(params[3][o]) + epsilon);
      for (std::size_t i = 0; i < per_channel; ++i) {
        float& v = conv.weight[o * per_channel + i];
        v = static_cast<float>(v * s);
      }
      conv.bias[o] = static_cast<float>((conv.bias[o] - params[2][o]) * s + params[1][o]);
    }
    return alias(conv, node);
  }

  platform::Status activation(const ::onnx::NodeProto& node) {
    auto l = fusable(node, "an activation directly after a Conv (MobileNetV2 has ReLU6 only there)");
    if (!l) return l.error();
    WalkedLayer& conv = **l;
    if (node.op_type() == "Relu") {
      conv.layer.activation = Activation::kRelu;
      return alias(conv, node);
    }
    // Clip's bounds are attributes before opset 11 (and in ExportOptions::opencv_4_6_clip files),
    // optional inputs from it on.
    float lo = -std::numeric_limits<float>::infinity();
    float hi = std::numeric_limits<float>::infinity();
    if (const ::onnx::AttributeProto* a = attribute(node, "min")) lo = a->f();
    if (const ::onnx::AttributeProto* a = attribute(node, "max")) hi = a->f();
    for (int i = 1; i <= 2; ++i) {
      if (node.input_size() <= i || node.input(i).empty()) continue;
      auto bound = constant(node, i, i == 1 ? "min" : "max");
      if (!bound) return bound.error();
      if (bound->values.size() != 1) {
        return make_error("{}: {}: expected a scalar {}", label_, node_label(node), i == 1 ? "min" : "max");
      }
      (i == 1 ? lo : hi) = bound->values[0];
    }
    if (lo != 0.0F || hi != 6.0F) {
      return make_error("{}: {}: expected Clip(0, 6), i.e. ReLU6, found Clip({}, {})", label_,
                        node_label(node), lo, hi);
    }
    conv.layer.activation = Activation::kRelu6;
    return alias(conv, node);
  }

  platform::Status add(const ::onnx::NodeProto& node) {
    auto a = source(node, 0);
    if (!a) return a.error();
    auto b = source(node, 1);
    if (!b) return b.error();
    const auto channels = [&](int i) {
      return i < 0 ? result_.input_shape.channels : result_.layers[static_cast<std::size_t>(i)].out_channels;
    };
    if (*a == *b || channels(*a) != channels(*b)) {
      return make_error("{}: {}: expected the sum of two different tensors with the same channels", label_,
                        node_label(node));
    }
    WalkedLayer w;
    w.node = node_label(node);
    w.output = node.output(0);
    w.layer.op = LayerOp::kAdd;
    // The main path is the later operand (torchvision writes x + conv(x), Keras conv(x) + x).
    w.layer.input = std::max(*a, *b);
    w.layer.residual = std::min(*a, *b);
    w.layer.kernel = 1;
    w.in_channels = w.out_channels = channels(*a);
    return push(std::move(w), {*a, *b});
  }

  platform::Status push(WalkedLayer w, std::initializer_list<int> reads) {
    for (const int r : reads) {
      if (r >= 0) result_.layers[static_cast<std::size_t>(r)].consumed = true;
    }
    producer_[w.output] = static_cast<int>(result_.layers.size());
    result_.layers.push_back(std::move(w));
    return {};
  }

  platform::Status alias(WalkedLayer& l, const ::onnx::NodeProto& node) {
    l.output = node.output(0);
    producer_[l.output] = producer_.at(node.input(0));
    return {};
  }

  const ::onnx::ModelProto& model_;
  const std::string& label_;
  std::map<std::string, const ::onnx::TensorProto*> constants_;
  std::map<std::string, int> producer_;
  WalkedBackbone result_;
};

bool has_grouped_conv(const ::onnx::GraphProto& graph) {
  for (const ::onnx::NodeProto& node : graph.node()) {
    const ::onnx::AttributeProto* group = attribute(node, "group");
    if (node.op_type() == "Conv" && group != nullptr && group->i() > 1) return true;
  }
  return false;
}

// A layer for messages; layers are counted from 0 in execution order, "the input" being -1.
std::string describe(const BackboneLayer& l, int in_channels, int out_channels) {
  const auto layer = [](int i) { return i < 0 ? std::string("the input") : fmt::format("layer {}", i); };
  if (l.op == LayerOp::kAdd) return fmt::format("an Add of {} and {}", layer(l.input), layer(l.residual));
  if (l.op == LayerOp::kMaxPool) return fmt::format("a {}x{} MaxPool", l.kernel, l.kernel);
  return fmt::format(
      "a {}x{} Conv {} -> {} channels, stride {}, pads [{}, {}, {}, {}], group {}, {}, reading {}", l.kernel,
      l.kernel, in_channels, out_channels, l.stride, l.pad.top, l.pad.left, l.pad.bottom, l.pad.right,
      l.groups, to_string(l.activation), layer(l.input));
}

bool same_layer(const BackboneLayer& want, const WalkedLayer& got) {
  const BackboneLayer& g = got.layer;
  if (want.op != g.op || want.input != g.input) return false;
  if (want.op == LayerOp::kAdd) return want.residual == g.residual && want.out.channels == got.out_channels;
  return want.kernel == g.kernel && want.stride == g.stride && want.pad == g.pad && want.groups == g.groups &&
         want.activation == g.activation && want.in.channels == got.in_channels &&
         want.out.channels == got.out_channels;
}

// The first walked layer that differs from `graph`; the shorter length when all agree.
std::size_t first_difference(const BackboneGraph& graph, const WalkedBackbone& walk) {
  const std::size_t n = std::min(graph.layers.size(), walk.layers.size());
  for (std::size_t i = 0; i < n; ++i) {
    if (!same_layer(graph.layers[i], walk.layers[i])) return i;
  }
  return n;
}

bool matches(const BackboneGraph& graph, const WalkedBackbone& walk, bool prefix) {
  const std::size_t d = first_difference(graph, walk);
  return d == graph.layers.size() && (prefix || walk.layers.size() == graph.layers.size());
}

// What differs between `graph` (`what` names it) and the walk, for an error message.
std::string difference(const BackboneGraph& graph, const WalkedBackbone& walk, const std::string& what) {
  const std::size_t d = first_difference(graph, walk);
  if (d < graph.layers.size() && d < walk.layers.size()) {
    const BackboneLayer& want = graph.layers[d];
    const WalkedLayer& got = walk.layers[d];
    return fmt::format("{}: expected {} ({} {}), found {}", got.node,
                       describe(want, want.in.channels, want.out.channels), what, want.name,
                       describe(got.layer, got.in_channels, got.out_channels));
  }
  if (d < graph.layers.size()) {
    return fmt::format("the backbone ends after {}, expected {} more layers ({} {} next)",
                       walk.layers.back().node, graph.layers.size() - d, what, graph.layers[d].name);
  }
  return fmt::format("{}: not expected after {} {}", walk.layers[d].node, what, graph.layers.back().name);
}

// The BackboneSpec of a walked MobileNetV2: depth from the depthwise convs, final_conv from a 1x1
// conv after the last block, width from the stem's channels (32 x width, rounded to 8) checked by
// lowering the spec and comparing every layer; padding symmetric (torchvision) or tf_same (Keras:
// bottom/right only on even sizes), whichever the strided convs' pads are.
platform::Result<BackboneSpec> infer_mobilenetv2(const WalkedBackbone& walk, const std::string& label) {
  const WalkedLayer& stem = walk.layers.front();
  if (stem.layer.op != LayerOp::kConv || stem.layer.input != -1 || stem.layer.kernel != 3 ||
      stem.layer.stride != 2 || stem.layer.groups != 1 || stem.layer.activation != Activation::kRelu6) {
    return make_error(
        "{}: {}: expected MobileNetV2's stem, a 3x3 stride-2 Conv with ReLU6 (Clip(0, 6)) reading "
        "the input, found {}",
        label, stem.node, describe(stem.layer, stem.in_channels, stem.out_channels));
  }
  const TensorShape& in = walk.input_shape;
  if (in.height <= 0 || in.width <= 0) {
    return make_error("{}: input \"{}\": expected a fixed [1, C, H, W] shape (or --input-size)", label,
                      walk.input);
  }
  int depth = 0;
  for (const WalkedLayer& l : walk.layers) {
    if (l.layer.groups > 1 && l.layer.groups == l.in_channels && l.out_channels == l.in_channels) ++depth;
  }
  if (depth < 1 || depth > kMobileNetV2Blocks) {
    return make_error("{}: found {} depthwise Conv nodes: expected MobileNetV2's 1..{} blocks", label, depth,
                      kMobileNetV2Blocks);
  }
  std::vector<double> widths = {stem.out_channels / 32.0, 0.35, 0.5, 0.75, 1.0, 1.3, 1.4};
  for (int i = 2; i <= 80; ++i) widths.push_back(i * 0.05);
  BackboneSpec spec;
  spec.family = "mobilenetv2";
  spec.input_channels = stem.in_channels;
  spec.input_height = in.height;
  spec.input_width = in.width;
  spec.depth = depth;
  spec.final_conv = depth == kMobileNetV2Blocks && walk.layers.back().layer.kernel == 1 &&
                    walk.layers.back().layer.activation == Activation::kRelu6 &&
                    walk.layers.back().layer.groups == 1;
  std::optional<BackboneSpec> closest;
  std::size_t closest_agree = 0;
  for (const StridedPadding padding : {StridedPadding::kSymmetric, StridedPadding::kTfSame}) {
    for (const double width : widths) {
      if (!(width >= 0.1 && width <= 4.0)) continue;
      spec.padding = padding;
      spec.width_multiplier = width;
      const BackboneGraph graph = lower(spec);
      if (matches(graph, walk, false)) return spec;
      const std::size_t agree = first_difference(graph, walk);
      if (!closest || agree > closest_agree) {
        closest = spec;
        closest_agree = agree;
      }
    }
  }
  return make_error("{}: not a MobileNetV2 backbone: {}", label,
                    difference(lower(*closest), walk,
                               fmt::format("MobileNetV2 width {} with {} padding,", closest->width_multiplier,
                                           to_string(closest->padding))));
}

}  // namespace

platform::Result<ImportedModel> import_onnx(const std::string& bytes, const ImportOptions& options,
                                            const std::string& label) {
  ::onnx::ModelProto model;
  if (!model.ParseFromString(bytes)) return make_error("{}: not an ONNX model (protobuf parse failed)", label);
  auto inits = read_initializers(model.graph(), label);
  if (!inits) return inits.error();

  ImportedModel result;
  std::map<std::string, std::string> props;
  for (const auto& p : model.metadata_props()) props[p.key()] = p.value();
  TorchLayout layout = options.layout;
  // A MobileNetV2 graph's backbone weights, by our names (read from the graph, not by name).
  std::optional<Weights> walked_weights;
  if (props.contains(std::string(kFormatKey))) {
    // Our own export: the metadata says exactly which network this is.
    auto metadata = metadata_from_strings(props, label);
    if (!metadata) return metadata.error();
    result.metadata = std::move(*metadata);
    layout = layout_for(result.metadata.network);
  } else if (has_grouped_conv(model.graph())) {
    // Depthwise convs: a MobileNetV2. Walk its graph; the head is the network given or the
    // pytorch-NetVlad NetVLAD head the file holds.
    auto walk = BackboneWalk(model, label).run();
    if (!walk) return walk.error();
    if (options.input_size > 0) walk->input_shape.height = walk->input_shape.width = options.input_size;
    NetworkDescription network;
    if (options.network) {
      network = *options.network;
      if (!network.backbone.is_mobilenetv2()) {
        return make_error(
            "{}: the graph is a MobileNetV2 (grouped Conv nodes), the network given has a \"{}\" "
            "backbone",
            label, network.backbone.family);
      }
      // The given backbone may keep fewer blocks than the file has: a prefix of its layers. The
      // padding style belongs to the weights (torchvision's symmetric, Keras' bottom/right), so
      // the file's wins over the preset's.
      const BackboneGraph graph = lower(network.backbone);
      if (!matches(graph, *walk, true)) {
        BackboneSpec other = network.backbone;
        other.padding =
            other.padding == StridedPadding::kTfSame ? StridedPadding::kSymmetric : StridedPadding::kTfSame;
        const BackboneGraph other_graph = lower(other);
        if (!matches(other_graph, *walk, true)) {
          // Say where the closer of the two stops agreeing.
          const bool closer = first_difference(other_graph, *walk) > first_difference(graph, *walk);
          return make_error(
              "{}: {}", label,
              difference(closer ? other_graph : graph, *walk,
                         fmt::format("the backbone of {} with {} padding,", network.name,
                                     to_string(closer ? other.padding : network.backbone.padding))));
        }
        network.backbone = other;
      }
    } else {
      auto spec = infer_mobilenetv2(*walk, label);
      if (!spec) return spec.error();
      if (!inits->contains("pool.centroids")) {
        return make_error(
            "{}: a MobileNetV2 graph ({} blocks) without a NetVLAD head (initializer "
            "\"pool.centroids\"): name the network its backbone initialises",
            label, spec->depth);
      }
      auto head = infer_netvlad_head(*inits, label);
      if (!head) return head.error();
      network.name = "netvlad-imported";
      network.head_kind = HeadKind::kNetvlad;
      network.backbone = *spec;
      network.head = *head;
      layout = TorchLayout::kPytorchNetvlad;
      if (auto s = validate(network); !s) {
        return make_error("{}: the inferred network is not valid: {}", label, s.message());
      }
    }
    const BackboneGraph graph = lower(network.backbone);
    walked_weights.emplace();
    for (std::size_t i = 0; i < graph.layers.size(); ++i) {
      if (graph.layers[i].op != LayerOp::kConv) continue;
      (*walked_weights)[graph.layers[i].name + ".weight"] = walk->layers[i].weight;
      (*walked_weights)[graph.layers[i].name + ".bias"] = walk->layers[i].bias;
    }
    result.metadata = default_metadata(network);
    result.metadata.provenance.extra["imported_from"] = label;
  } else {
    int h = options.input_size > 0 ? options.input_size : 224;
    int w = h;
    if (model.graph().input_size() > 0 && options.input_size == 0) {
      const auto& shape = model.graph().input(0).type().tensor_type().shape();
      if (shape.dim_size() == 4 && shape.dim(2).dim_value() > 0 && shape.dim(3).dim_value() > 0) {
        h = static_cast<int>(shape.dim(2).dim_value());
        w = static_cast<int>(shape.dim(3).dim_value());
      }
    }
    NetworkDescription network;
    if (options.network) {
      network = *options.network;
    } else if (layout == TorchLayout::kPytorchNetvlad) {
      auto inferred = infer_netvlad(*inits, h, w, label);
      if (!inferred) return inferred.error();
      network = std::move(*inferred);
    } else {
      return make_error("{}: the torchvision layout initialises a given network's backbone; name one", label);
    }
    result.metadata = default_metadata(network);
    result.metadata.provenance.extra["imported_from"] = label;
  }
  const NetworkDescription& network = result.metadata.network;
  // Random weights only when a tensor is missing: made up front, a 600-byte file whose metadata
  // names VGG16 took seconds and hundreds of MB before failing on its first initializer (fuzz_onnx).
  std::optional<Weights> random;
  const auto random_weight = [&](const std::string& name) -> const std::vector<float>& {
    if (!random) random = random_weights(network, {options.seed, false});
    return random->at(name);
  };
  for (const TorchName& t : torch_names(network, layout)) {
    if (walked_weights && t.retrace_name.starts_with("backbone.")) {
      result.weights[t.retrace_name] = walked_weights->at(t.retrace_name);
      continue;
    }
    const auto it = inits->find(t.torch_name);
    if (it == inits->end()) {
      // vladv1 checkpoints have no assignment bias; torchvision files have no NetVLAD / regressor,
      // nor has a MobileNetV2 graph the head of the network it initialises.
      const bool optional = t.retrace_name == "netvlad.assign.bias" || layout == TorchLayout::kTorchvision ||
                            (walked_weights && options.network);
      if (!optional || t.retrace_name.starts_with("backbone.")) {
        return make_error("{}: initializer \"{}\" (for {}) missing", label, t.torch_name, t.retrace_name);
      }
      result.weights[t.retrace_name] = t.retrace_name == "netvlad.assign.bias"
                                           ? std::vector<float>(random_weight(t.retrace_name).size(), 0.0F)
                                           : random_weight(t.retrace_name);
      result.initialised_randomly.push_back(t.retrace_name);
      continue;
    }
    if (it->second.shape != t.torch_shape) {
      std::string want;
      std::string got;
      for (const std::int64_t d : t.torch_shape) want += fmt::format("{}{}", want.empty() ? "" : ",", d);
      for (const std::int64_t d : it->second.shape) got += fmt::format("{}{}", got.empty() ? "" : ",", d);
      return make_error("{}: initializer \"{}\": expected shape [{}], found [{}]", label, t.torch_name, want, got);
    }
    result.weights[t.retrace_name] = it->second.values;
  }
  return result;
}

platform::Result<ImportedModel> import_onnx_file(const std::string& path, const ImportOptions& options) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return make_error("{}: cannot open", path);
  std::ostringstream bytes;
  bytes << in.rdbuf();
  return import_onnx(bytes.str(), options, path);
}

}  // namespace retrace::models::onnx
