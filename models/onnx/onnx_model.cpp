#include "models/onnx/onnx_model.h"

#include <algorithm>
#include <cstring>
#include <fstream>
#include <initializer_list>
#include <sstream>

#include <fmt/format.h>
#include <onnx/onnx_pb.h>

#include "models/random_model.h"
#include "platform/file_io.h"

namespace retrace::models::onnx {

namespace {

using platform::make_error;
using Weights = std::map<std::string, std::vector<float>>;

// Initializer names: PyTorch's, so pytorch-NetVlad and torchvision tooling recognise them.
TorchLayout layout_for(const NetworkDescription& network) {
  return network.netvlad() != nullptr ? TorchLayout::pytorch_netvlad : TorchLayout::torchvision;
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
    if (std::find(shapes_.begin(), shapes_.end(), name) != shapes_.end()) return name;
    shapes_.push_back(name);
    ::onnx::TensorProto* t = graph_->add_initializer();
    t->set_name(name);
    t->set_data_type(::onnx::TensorProto::INT64);
    t->add_dims(static_cast<std::int64_t>(values.size()));
    for (const std::int64_t v : values) t->add_int64_data(v);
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
  std::vector<std::string> shapes_;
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

std::string add_backbone(GraphBuilder& g, const NetworkDescription& network, const Names& names, std::string x) {
  const BackboneSpec& bb = network.backbone;
  const std::vector<std::string> convs = conv_layer_names(bb);
  std::size_t conv = 0;
  for (std::size_t b = 0; b < bb.blocks.size(); ++b) {
    const bool last_block = b + 1 == bb.blocks.size();
    for (int i = 0; i < bb.blocks[b].convs; ++i, ++conv) {
      const std::string p = "backbone." + convs[conv];
      x = g.node("Conv", {x, names.torch.at(p + ".weight"), names.torch.at(p + ".bias")},
                 {GraphBuilder::ints("kernel_shape", {3, 3}), GraphBuilder::ints("pads", {1, 1, 1, 1}),
                  GraphBuilder::ints("strides", {1, 1})});
      if (!(last_block && i + 1 == bb.blocks[b].convs) || bb.relu_after_last_conv) x = g.node("Relu", {x});
    }
    if (!last_block || bb.pool_after_last_block) {
      x = g.node("MaxPool", {x}, {GraphBuilder::ints("kernel_shape", {2, 2}), GraphBuilder::ints("strides", {2, 2})});
    }
  }
  return x;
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
  const std::int64_t n = std::int64_t{network.backbone.output_height()} * network.backbone.output_width();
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
  const std::string v = how == Vectorisation::global_average ? g.node("GlobalAveragePool", {x}) : x;
  return g.node("Flatten", {v}, {GraphBuilder::one("axis", 1)});
}

std::string add_dense(GraphBuilder& g, const std::vector<DenseLayer>& layers, std::string_view prefix,
                      const Names& names, std::string x) {
  for (std::size_t i = 0; i < layers.size(); ++i) {
    const std::string p = fmt::format("{}.fc{}", prefix, i + 1);
    x = g.node("Gemm", {x, names.torch.at(p + ".weight"), names.torch.at(p + ".bias")}, {GraphBuilder::one("transB", 1)});
    if (layers[i].activation == Activation::relu) x = g.node("Relu", {x});
    if (layers[i].activation == Activation::leaky_relu) {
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
  if (metadata.quantisation != "{}" && !metadata.quantisation.empty()) {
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
  const bool backbone = pose == nullptr || options.pose_part != PosePart::head;
  const bool head = pose == nullptr || options.pose_part != PosePart::branch;
  const Names names = add_initializers(g, network, weights, backbone, head);

  std::string out;
  std::string out_name = "descriptor";
  std::int64_t out_size = network.output_size();
  if (pose == nullptr) {
    g.value(true, "input", input_shape(bb));
    out = add_backbone(g, network, names, "input");
    if (network.netvlad() != nullptr) {
      out = add_netvlad(g, network, names, out);
    } else {
      out = add_dense(g, network.fc()->layers, "fc", names, vectorise(g, network.fc()->vectorisation, out));
      if (network.head_kind == HeadKind::fcnorm) out = l2(g, out, 1);
    }
  } else if (options.pose_part == PosePart::branch) {
    g.value(true, "image", input_shape(bb));
    out = vectorise(g, pose->vectorisation, add_backbone(g, network, names, "image"));
    out_name = "branch";
    out_size = network.branch_vector_size();
  } else {
    std::string a = "branch_a";
    std::string b = "branch_b";
    if (options.pose_part == PosePart::both) {
      g.value(true, "image_a", input_shape(bb));
      g.value(true, "image_b", input_shape(bb));
      a = vectorise(g, pose->vectorisation, add_backbone(g, network, names, "image_a"));
      b = vectorise(g, pose->vectorisation, add_backbone(g, network, names, "image_b"));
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

platform::Result<std::map<std::string, Initializer>> read_initializers(const ::onnx::GraphProto& graph,
                                                                       const std::string& label) {
  std::map<std::string, Initializer> out;
  for (const ::onnx::TensorProto& t : graph.initializer()) {
    if (t.data_type() != ::onnx::TensorProto::FLOAT) continue;  // shapes and other constants
    Initializer init;
    std::int64_t n = 1;
    for (const std::int64_t d : t.dims()) {
      if (d < 0 || d > (std::int64_t{1} << 34)) return make_error("{}: initializer \"{}\": dimension {} out of range", label, t.name(), d);
      init.shape.push_back(d);
      n *= d;
      if (n > (std::int64_t{1} << 34)) return make_error("{}: initializer \"{}\" is too large", label, t.name());
    }
    if (t.has_data_location() && t.data_location() == ::onnx::TensorProto::EXTERNAL) {
      return make_error("{}: initializer \"{}\" uses external data, which is not supported", label, t.name());
    }
    if (!t.raw_data().empty()) {
      if (t.raw_data().size() != static_cast<std::size_t>(n) * sizeof(float)) {
        return make_error("{}: initializer \"{}\": expected {} bytes of raw data for shape, found {}", label,
                          t.name(), n * 4, t.raw_data().size());
      }
      init.values.resize(static_cast<std::size_t>(n));
      std::memcpy(init.values.data(), t.raw_data().data(), t.raw_data().size());
    } else {
      if (t.float_data_size() != n) {
        return make_error("{}: initializer \"{}\": expected {} floats, found {}", label, t.name(), n,
                          t.float_data_size());
      }
      init.values.assign(t.float_data().begin(), t.float_data().end());
    }
    out.emplace(t.name(), std::move(init));
  }
  return out;
}

// pytorch-NetVlad's encoder is torchvision's VGG features cut before the last ReLU and pool; the
// module indices give the blocks back (conv, relu = +2 within a block; a pool adds one more).
platform::Result<NetworkDescription> infer_netvlad(const std::map<std::string, Initializer>& inits,
                                                   int input_h, int input_w, const std::string& label) {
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
  n.head_kind = HeadKind::netvlad;
  n.backbone.input_channels = static_cast<int>(convs.front().second->shape[1]);
  n.backbone.input_height = input_h;
  n.backbone.input_width = input_w;
  n.backbone.relu_after_last_conv = false;
  n.backbone.pool_after_last_block = false;
  for (std::size_t i = 0; i < convs.size(); ++i) {
    const int channels = static_cast<int>(convs[i].second->shape[0]);
    const bool new_block = i == 0 || convs[i].first - convs[i - 1].first == 3;
    if (!new_block && convs[i].first - convs[i - 1].first != 2) {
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
  n.head = h;
  if (auto s = validate(n); !s) return make_error("{}: the inferred network is not valid: {}", label, s.message());
  return n;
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
  if (props.contains(std::string(kFormatKey))) {
    // Our own export: the metadata says exactly which network this is.
    auto metadata = metadata_from_strings(props, label);
    if (!metadata) return metadata.error();
    result.metadata = std::move(*metadata);
    layout = layout_for(result.metadata.network);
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
    } else if (layout == TorchLayout::pytorch_netvlad) {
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
  const Weights random = random_weights(network, {options.seed, false});
  for (const TorchName& t : torch_names(network, layout)) {
    const auto it = inits->find(t.torch_name);
    if (it == inits->end()) {
      // vladv1 checkpoints have no assignment bias; torchvision files have no NetVLAD / regressor.
      const bool optional = t.retrace_name == "netvlad.assign.bias" || layout == TorchLayout::torchvision;
      if (!optional || t.retrace_name.starts_with("backbone.")) {
        return make_error("{}: initializer \"{}\" (for {}) missing", label, t.torch_name, t.retrace_name);
      }
      result.weights[t.retrace_name] =
          t.retrace_name == "netvlad.assign.bias" ? std::vector<float>(random.at(t.retrace_name).size(), 0.0F)
                                                  : random.at(t.retrace_name);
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
