// ONNX export runs in another runtime (OpenCV DNN) with the reference engine's results, and
// export -> import gives the same model back; a file with only pytorch-NetVlad names (no Retrace
// metadata) imports to a network inferred from its shapes, a MobileNetV2 graph to one inferred
// from its nodes (batch norm folded), and other graphs are refused naming the node.
#include "models/onnx/onnx_model.h"

#include <chrono>
#include <cmath>
#include <iostream>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <onnx/onnx_pb.h>
#include <opencv2/dnn.hpp>

#include "models/random_model.h"
#include "models/reference/reference_engine.h"
#include "tests/models/naive.h"
#include "tests/models/parity.h"
#include "tests/models/tiny_networks.h"
#include "tests/support/test_support.h"

namespace retrace::models::onnx {
namespace {

using ::testing::HasSubstr;
using Weights = std::map<std::string, std::vector<float>>;

constexpr double kTolerance = 1e-4;

using testing::preset;
using testing::random_input;

NetworkDescription tiny(const std::string& label) {
  for (const testing::NamedNetwork& n : testing::tiny_networks_of_every_kind()) {
    if (n.label == label) return n.network;
  }
  ADD_FAILURE() << "no tiny network " << label;
  return {};
}

// FC heads on the tiny MobileNetV2: its whole feature map reaches the output, so OpenCV's
// descriptor checks every backbone node.
NetworkDescription tiny_mobilenet_fc() {
  NetworkDescription n = testing::tiny_fc(false);
  n.name = "tiny-mobilenet-fc";
  n.backbone = testing::tiny_mobilenet_backbone();
  return n;
}

// The export without Retrace metadata, as another exporter would write it.
std::string strip_metadata(const std::string& bytes) {
  ::onnx::ModelProto proto;
  EXPECT_TRUE(proto.ParseFromString(bytes));
  proto.clear_metadata_props();
  std::string stripped;
  EXPECT_TRUE(proto.SerializeToString(&stripped));
  return stripped;
}

cv::Mat blob(const FeatureMap& m) {
  const int dims[] = {1, m.channels, m.height, m.width};
  cv::Mat b(4, dims, CV_32F);
  std::copy(m.data.begin(), m.data.end(), b.ptr<float>());
  return b;
}

// OpenCV 4.6's importer takes Clip only in its opset-6 form, min and max as attributes; it refuses
// the bound inputs opset 11 introduced ("expected node_proto.input_size() == 1", pinned by
// OpenCvClipOpenProblem). Exports for OpenCV write that form; every other node is as always.
ExportOptions for_opencv(PosePart part = PosePart::kBoth) {
  ExportOptions options;
  options.pose_part = part;
  options.opencv_4_6_clip = true;
  return options;
}

std::vector<float> run_opencv(const std::string& bytes, const std::vector<std::pair<std::string, cv::Mat>>& inputs) {
  cv::dnn::Net net = cv::dnn::readNetFromONNX(bytes.data(), bytes.size());
  for (const auto& [name, value] : inputs) net.setInput(value, name);
  const cv::Mat out = net.forward();
  return {out.ptr<float>(), out.ptr<float>() + out.total()};
}

TEST(OnnxModelTest, OpenCvRunsTheExportWithTheReferenceResults) {
  auto rng = retrace::testing::seeded_rng(501);
  for (const NetworkDescription& n :
       {testing::tiny_netvlad(5), testing::tiny_netvlad(0), testing::tiny_fc(false), testing::tiny_fc(true),
        testing::tiny_pose(Vectorisation::kFlatten), testing::tiny_pose(Vectorisation::kGlobalAverage),
        preset("netvlad:vgg16-w1/4@112"), tiny_mobilenet_fc(), tiny("tiny-mobilenet-pose")}) {
    SCOPED_TRACE(n.name);
    const Weights w = random_weights(n, {rng(), true});
    auto reference = reference::ReferenceEngine::create(n, w);
    ASSERT_TRUE(reference) << reference.message();
    auto bytes = export_onnx(default_metadata(n), w, for_opencv());
    ASSERT_TRUE(bytes) << bytes.message();
    const FeatureMap a = random_input(rng, n);
    if (n.head_kind != HeadKind::kPoseRegressor) {
      auto want = reference->encode(a);
      ASSERT_TRUE(want);
      if (n.netvlad() != nullptr) continue;  // see OpenCvNetVladOpenProblem below
      EXPECT_LE(testing::relative_max_error(run_opencv(*bytes, {{"input", blob(a)}}), *want), kTolerance);
      continue;
    }
    const FeatureMap b = random_input(rng, n);
    auto want = reference->regress_images(a, b);
    ASSERT_TRUE(want);
    EXPECT_LE(testing::relative_max_error(run_opencv(*bytes, {{"image_a", blob(a)}, {"image_b", blob(b)}}), *want),
              kTolerance);
    auto branch = export_onnx(default_metadata(n), w, for_opencv(PosePart::kBranch));
    ASSERT_TRUE(branch) << branch.message();
    auto want_branch = reference->branch_vector(a);
    ASSERT_TRUE(want_branch);
    EXPECT_LE(testing::relative_max_error(run_opencv(*branch, {{"image", blob(a)}}), *want_branch), kTolerance);
  }
}

// OpenCV 4.6 loads and runs the NetVLAD export, but its descriptor differs from the reference's
// (relative max error 0.3..0.9 on the tiny and w1/4 networks), while the fc / fcnorm / regressor
// graphs, which share the conv, pool, ReduceL2 + Div and Gemm nodes, agree within 1e-4. Not yet
// narrowed down to one node (suspects: ReduceL2 over axis 1 of a 4-d tensor, the 3-d MatMul of
// two computed operands). This pins that behaviour down: OpenCV takes the graph and answers with a
// descriptor of the right length, and that descriptor is wrong. If any of it changes (OpenCV
// refuses the graph, or agrees with the reference after an upgrade or an exporter change), the
// test fails and says what to do.
TEST(OnnxModelTest, OpenCvNetVladOpenProblem) {
  auto rng = retrace::testing::seeded_rng(504);
  const NetworkDescription n = testing::tiny_netvlad(5);
  const Weights w = random_weights(n, {rng(), true});
  auto reference = reference::ReferenceEngine::create(n, w);
  ASSERT_TRUE(reference) << reference.message();
  auto bytes = export_onnx(default_metadata(n), w);
  ASSERT_TRUE(bytes) << bytes.message();
  const FeatureMap a = random_input(rng, n);
  auto want = reference->encode(a);
  ASSERT_TRUE(want) << want.message();
  std::vector<float> got;
  try {
    got = run_opencv(*bytes, {{"input", blob(a)}});
  } catch (const cv::Exception& e) {
    FAIL() << "OpenCV DNN no longer runs the NetVLAD export: " << e.what();
  }
  ASSERT_EQ(got.size(), want->size()) << "OpenCV DNN's NetVLAD output has another length";
  for (float x : got) ASSERT_TRUE(std::isfinite(x));
  const double error = testing::relative_max_error(got, *want);
  // Far above rounding: a wrong result, not a tolerance question.
  EXPECT_GT(error, 100 * kTolerance)
      << "OpenCV DNN's NetVLAD result now agrees with the reference (relative max error " << error
      << "): run NetVLAD in OpenCvRunsTheExportWithTheReferenceResults and delete this test";
  std::cout << "OpenCV DNN's NetVLAD descriptor is off by " << error << " (open problem)\n";
}

// The export's ReLU6 is opset 13's Clip(x, min, max), the form torch.onnx writes too; OpenCV 4.6
// refuses it (see for_opencv). If OpenCV reads it (an upgrade), the test fails and says what to do.
TEST(OnnxModelTest, OpenCvClipOpenProblem) {
  const NetworkDescription n = tiny_mobilenet_fc();
  auto bytes = export_onnx(default_metadata(n), random_weights(n, {18, true}));
  ASSERT_TRUE(bytes) << bytes.message();
  bool refused = false;
  try {
    cv::dnn::Net net = cv::dnn::readNetFromONNX(bytes->data(), bytes->size());
  } catch (const cv::Exception& e) {
    refused = std::string(e.what()).find("Clip") != std::string::npos;
  }
  EXPECT_TRUE(refused)
      << "OpenCV DNN now reads Clip with bound inputs: drop with_attribute_clips() and this test";
}

TEST(OnnxModelTest, ExportThenImportGivesTheSameModel) {
  retrace::testing::ScratchDir dir("onnx_round_trip");
  for (const NetworkDescription& n : {testing::tiny_netvlad(5), testing::tiny_fc(true), testing::tiny_pose(),
                                      tiny("tiny-mobilenet-netvlad"), tiny("tiny-mobilenet-pose")}) {
    SCOPED_TRACE(n.name);
    const Weights w = random_weights(n, {11, true});
    ASSERT_TRUE(write_model_file(dir.file("m.safetensors"), default_metadata(n), to_tensor_data(n, w)));
    auto model = ModelFile::open(dir.file("m.safetensors"));
    ASSERT_TRUE(model) << model.message();
    ASSERT_TRUE(export_onnx_file(*model, dir.file("m.onnx")));
    auto imported = import_onnx_file(dir.file("m.onnx"));
    ASSERT_TRUE(imported) << imported.message();
    EXPECT_EQ(to_json(imported->metadata.network), to_json(n));
    EXPECT_EQ(imported->metadata.preprocessing, model->metadata().preprocessing);
    EXPECT_TRUE(imported->initialised_randomly.empty());
    EXPECT_EQ(imported->weights, w);  // bit-exact: raw float data both ways
  }
}

// Without the metadata a MobileNetV2 file is read from its graph: the walk gives the description
// back (width 0.35 from the stem and every layer's channels, TensorFlow padding from the strided
// convs on even sizes, depth from the depthwise convs) and the weights by our names.
TEST(OnnxModelTest, AMobileNetV2GraphImportsToTheSameNetworkWithoutMetadata) {
  NetworkDescription symmetric = tiny("tiny-mobilenet-netvlad");  // torchvision's padding
  symmetric.backbone.padding = StridedPadding::kSymmetric;
  for (const std::string label : {"tiny-mobilenet-netvlad", "tiny-mobilenet-pose", "symmetric"}) {
    SCOPED_TRACE(label);
    const NetworkDescription n = label == "symmetric" ? symmetric : tiny(label);
    const Weights w = random_weights(n, {14, true});
    auto bytes = export_onnx(default_metadata(n), w);
    ASSERT_TRUE(bytes) << bytes.message();
    const std::string stripped = strip_metadata(*bytes);
    ImportOptions options;
    if (n.pose_regressor() != nullptr) {
      // No NetVLAD head in the file: the network its backbone initialises must be named.
      EXPECT_THAT(import_onnx(stripped, {}, "pose.onnx").message(), HasSubstr("\"pool.centroids\""));
      options.network = n;
    }
    auto imported = import_onnx(stripped, options, "mobilenet.onnx");
    ASSERT_TRUE(imported) << imported.message();
    NetworkDescription got = imported->metadata.network;
    got.name = n.name;
    EXPECT_EQ(to_json(got), to_json(n));
    EXPECT_EQ(imported->weights, w);
    auto original = reference::ReferenceEngine::create(n, w);
    auto back = reference::ReferenceEngine::create(got, imported->weights);
    ASSERT_TRUE(original && back) << back.message();
    auto rng = retrace::testing::seeded_rng(505);
    const FeatureMap a = random_input(rng, n);
    EXPECT_EQ(original->backbone(a)->data, back->backbone(a)->data);
    if (n.netvlad() != nullptr) {
      EXPECT_EQ(*original->encode(a), *back->encode(a));
    }
    // The OpenCV 4.6 form (Clip bounds as attributes) reads the same.
    auto for_cv = export_onnx(default_metadata(n), w, for_opencv());
    ASSERT_TRUE(for_cv) << for_cv.message();
    auto cv_imported = import_onnx(strip_metadata(*for_cv), options, "mobilenet-opencv.onnx");
    ASSERT_TRUE(cv_imported) << cv_imported.message();
    EXPECT_EQ(cv_imported->weights, w);
  }
}

// A network given for a MobileNetV2 file may keep fewer blocks; the padding style is the file's.
TEST(OnnxModelTest, AGivenNetworkTakesTheFirstBlocksAndTheFilesPadding) {
  const NetworkDescription n = tiny("tiny-mobilenet-netvlad");
  const Weights w = random_weights(n, {17, true});
  auto bytes = export_onnx(default_metadata(n), w);
  ASSERT_TRUE(bytes) << bytes.message();
  ImportOptions options;
  options.network = tiny("tiny-mobilenet-pose");
  options.network->backbone.depth = 2;
  options.network->backbone.padding = StridedPadding::kSymmetric;
  auto imported = import_onnx(strip_metadata(*bytes), options, "mobilenet.onnx");
  ASSERT_TRUE(imported) << imported.message();
  const BackboneSpec& got = imported->metadata.network.backbone;
  EXPECT_EQ(got.depth, 2);
  EXPECT_EQ(got.padding, StridedPadding::kTfSame);
  for (const BackboneLayer& l : lower(got).layers) {
    if (l.op == LayerOp::kConv) {
      EXPECT_EQ(imported->weights.at(l.name + ".weight"), w.at(l.name + ".weight")) << l.name;
    }
  }
  EXPECT_THAT(imported->initialised_randomly, ::testing::Contains("regressor.fc1.weight"));
  // More blocks than the file has are refused, naming the last node found.
  options.network->backbone.depth = 4;
  EXPECT_THAT(import_onnx(strip_metadata(*bytes), options, "mobilenet.onnx").message(),
              HasSubstr("the backbone ends after node"));
}

// torch.onnx.export without constant folding keeps BatchNormalization after a Conv; the import
// folds it into the conv's weight and bias.
TEST(OnnxModelTest, ABatchNormalizationAfterAConvIsFoldedOnImport) {
  const NetworkDescription n = tiny("tiny-mobilenet-netvlad");
  const Weights w = random_weights(n, {15, true});
  auto bytes = export_onnx(default_metadata(n), w);
  ASSERT_TRUE(bytes) << bytes.message();
  ::onnx::ModelProto proto;
  ASSERT_TRUE(proto.ParseFromString(*bytes));
  proto.clear_metadata_props();
  ::onnx::GraphProto* graph = proto.mutable_graph();
  ASSERT_EQ(graph->node(0).op_type(), "Conv");  // the stem
  const int channels = lower(n.backbone).layers.front().out.channels;
  auto rng = retrace::testing::seeded_rng(506);
  std::uniform_real_distribution<float> u(0.5F, 2.0F);
  std::map<std::string, std::vector<float>> bn;
  for (const char* name : {"bn.scale", "bn.B", "bn.mean", "bn.var"}) {
    std::vector<float>& v = bn[name];
    for (int c = 0; c < channels; ++c) v.push_back(std::string(name) == "bn.var" ? u(rng) : u(rng) - 1.25F);
    ::onnx::TensorProto* t = graph->add_initializer();
    t->set_name(name);
    t->set_data_type(::onnx::TensorProto::FLOAT);
    t->add_dims(channels);
    for (const float x : v) t->add_float_data(x);
  }
  constexpr float kEpsilon = 1e-3F;  // Keras' default, not ONNX's 1e-5: the attribute is read
  const std::string conv_out = graph->node(0).output(0);
  graph->mutable_node(0)->set_output(0, "stem_before_bn");
  ::onnx::NodeProto* node = graph->add_node();
  node->set_op_type("BatchNormalization");
  node->set_name("stem_bn");
  for (const char* in : {"stem_before_bn", "bn.scale", "bn.B", "bn.mean", "bn.var"}) node->add_input(in);
  node->add_output(conv_out);
  ::onnx::AttributeProto* eps = node->add_attribute();
  eps->set_name("epsilon");
  eps->set_type(::onnx::AttributeProto::FLOAT);
  eps->set_f(kEpsilon);
  for (int i = graph->node_size() - 1; i > 1; --i) graph->mutable_node()->SwapElements(i, i - 1);
  std::string with_bn;
  ASSERT_TRUE(proto.SerializeToString(&with_bn));

  auto imported = import_onnx(with_bn, {}, "bn.onnx");
  ASSERT_TRUE(imported) << imported.message();
  NetworkDescription got_network = imported->metadata.network;
  got_network.name = n.name;
  EXPECT_EQ(to_json(got_network), to_json(n));
  for (const auto& [name, values] : w) {
    if (!name.starts_with("backbone.conv1.")) {
      EXPECT_EQ(imported->weights.at(name), values) << name;
    }
  }
  // The unfolded maths: conv without activation, then batch norm, then ReLU6.
  const FeatureMap input = random_input(rng, n);
  BackboneLayer stem = lower(n.backbone).layers.front();
  stem.activation = Activation::kNone;
  FeatureMap want = naive::conv2d(input, w.at("backbone.conv1.weight"), w.at("backbone.conv1.bias"), stem);
  for (int c = 0; c < want.channels; ++c) {
    const std::size_t i = static_cast<std::size_t>(c);
    const double s = bn["bn.scale"][i] / std::sqrt(static_cast<double>(bn["bn.var"][i]) + kEpsilon);
    for (int y = 0; y < want.height; ++y) {
      for (int x = 0; x < want.width; ++x) {
        const double v = (want.at(c, y, x) - bn["bn.mean"][i]) * s + bn["bn.B"][i];
        want.at(c, y, x) = static_cast<float>(std::clamp(v, 0.0, 6.0));
      }
    }
  }
  auto engine = reference::ReferenceEngine::create(imported->metadata.network, imported->weights);
  ASSERT_TRUE(engine) << engine.message();
  Intermediates got;
  ASSERT_TRUE(engine->backbone(input, &got));
  const FeatureMap& folded = got.at("backbone.conv1");
  ASSERT_EQ(folded.data.size(), want.data.size());
  double error = 0.0;
  for (std::size_t i = 0; i < want.data.size(); ++i)
    error = std::max(error, std::abs(double{folded.data[i]} - want.data[i]));
  EXPECT_LE(error, 1e-5);
}

// Nodes that are not MobileNetV2's are refused by name, saying what was expected there.
TEST(OnnxModelTest, OtherGraphsAreRefusedNamingTheNode) {
  const NetworkDescription n = tiny("tiny-mobilenet-netvlad");
  const Weights w = random_weights(n, {16, true});
  auto bytes = export_onnx(default_metadata(n), w);
  ASSERT_TRUE(bytes) << bytes.message();
  ::onnx::ModelProto proto;
  ASSERT_TRUE(proto.ParseFromString(*bytes));
  proto.clear_metadata_props();
  const auto refused = [](const ::onnx::ModelProto& p) {
    std::string s;
    EXPECT_TRUE(p.SerializeToString(&s));
    return import_onnx(s, {}, "other.onnx").message();
  };
  {
    // A clip to 4 is not ReLU6.
    ::onnx::ModelProto p = proto;
    ::onnx::TensorProto* four = p.mutable_graph()->add_initializer();
    four->set_name("four");
    four->set_data_type(::onnx::TensorProto::FLOAT);
    four->add_float_data(4.0F);
    for (auto& node : *p.mutable_graph()->mutable_node()) {
      if (node.op_type() == "Clip") {
        node.set_input(2, "four");
        const std::string message = refused(p);
        EXPECT_THAT(message, HasSubstr(node.name()));
        EXPECT_THAT(message, HasSubstr("expected Clip(0, 6)"));
        break;
      }
    }
  }
  {
    // Symmetric padding on the even 20x18 input, then TensorFlow's on the later convs: neither style.
    ::onnx::ModelProto p = proto;
    ::onnx::NodeProto* stem = p.mutable_graph()->mutable_node(0);
    for (auto& a : *stem->mutable_attribute()) {
      if (a.name() != "pads") continue;
      for (int i = 0; i < 4; ++i) a.set_ints(i, 1);
    }
    const std::string message = refused(p);
    EXPECT_THAT(message, HasSubstr("not a MobileNetV2 backbone"));
    EXPECT_THAT(message, HasSubstr("expected a 3x3 Conv"));
  }
  {
    // A depthwise conv reading the network input directly.
    ::onnx::ModelProto p = proto;
    for (auto& node : *p.mutable_graph()->mutable_node()) {
      if (node.op_type() == "Conv" && node.name() != p.graph().node(0).name()) {
        node.set_input(0, "nowhere");
        EXPECT_THAT(refused(p),
                    HasSubstr("reads \"nowhere\": expected the graph input or the output of an earlier"));
        break;
      }
    }
  }
}

// A pytorch-NetVlad checkpoint as torch.onnx.export would write it: initializers only, its names.
TEST(OnnxModelTest, ImportsThePytorchNetVladLayoutWithoutMetadata) {
  const NetworkDescription n = preset("netvlad:vgg16-w1/8@64");
  const Weights w = random_weights(n, {12, true});
  auto bytes = export_onnx(default_metadata(n), w);
  ASSERT_TRUE(bytes);
  ::onnx::ModelProto proto;
  ASSERT_TRUE(proto.ParseFromString(*bytes));
  proto.clear_metadata_props();
  std::string stripped;
  ASSERT_TRUE(proto.SerializeToString(&stripped));
  auto imported = import_onnx(stripped, {}, "netvlad.onnx");
  ASSERT_TRUE(imported) << imported.message();
  const NetworkDescription& got = imported->metadata.network;
  EXPECT_EQ(got.backbone.input_height, 64);
  ASSERT_EQ(got.backbone.blocks.size(), n.backbone.blocks.size());
  for (std::size_t b = 0; b < n.backbone.blocks.size(); ++b) {
    EXPECT_EQ(got.backbone.blocks[b].convs, n.backbone.blocks[b].convs);
    EXPECT_EQ(got.backbone.blocks[b].channels, n.backbone.blocks[b].channels);
  }
  EXPECT_EQ(got.netvlad()->clusters, n.netvlad()->clusters);
  EXPECT_EQ(got.netvlad()->output_dim, n.netvlad()->output_dim);
  EXPECT_EQ(imported->weights, w);

  // Same outputs as the original through the reference engine.
  auto original = reference::ReferenceEngine::create(n, w);
  auto back = reference::ReferenceEngine::create(got, imported->weights);
  ASSERT_TRUE(original && back) << back.message();
  auto rng = retrace::testing::seeded_rng(503);
  const FeatureMap input = random_input(rng, n);
  EXPECT_EQ(*original->encode(input), *back->encode(input));

  // A missing centroid tensor is refused by name.
  for (int i = 0; i < proto.graph().initializer_size(); ++i) {
    if (proto.graph().initializer(i).name() == "pool.centroids") {
      proto.mutable_graph()->mutable_initializer()->DeleteSubrange(i, 1);
      break;
    }
  }
  ASSERT_TRUE(proto.SerializeToString(&stripped));
  EXPECT_THAT(import_onnx(stripped, {}, "netvlad.onnx").message(), HasSubstr("\"pool.centroids\""));
}

TEST(OnnxModelTest, TorchvisionBackboneInitialisesAGivenNetwork) {
  const NetworkDescription fc = testing::tiny_fc(false);
  const Weights w = random_weights(fc, {13, true});
  auto bytes = export_onnx(default_metadata(fc), w);  // fc uses torchvision names: features.N
  ASSERT_TRUE(bytes);
  ::onnx::ModelProto proto;
  ASSERT_TRUE(proto.ParseFromString(*bytes));
  proto.clear_metadata_props();
  std::string stripped;
  ASSERT_TRUE(proto.SerializeToString(&stripped));
  ImportOptions options;
  options.layout = TorchLayout::kTorchvision;
  options.network = testing::tiny_pose();  // same backbone, a head the file does not have
  auto imported = import_onnx(stripped, options, "vgg.onnx");
  ASSERT_TRUE(imported) << imported.message();
  EXPECT_EQ(imported->weights.at("backbone.conv2_2.weight"), w.at("backbone.conv2_2.weight"));
  EXPECT_THAT(imported->initialised_randomly, ::testing::Contains("regressor.fc1.weight"));
  EXPECT_THAT(import_onnx("not protobuf at all", {}, "bad.onnx").message(), HasSubstr("bad.onnx"));
}

// Inputs tests/fuzz/fuzz_onnx found (docs/fuzzing.md). Each was undefined behaviour (signed
// overflow, which the asan preset turns into a failure) or a slow allocation before the fix.
// A float initializer of `dims` holding `values` ones (fewer than the shape needs, for shapes too
// large to hold).
void float_initializer(::onnx::ModelProto& proto, const std::string& name,
                       std::initializer_list<std::int64_t> dims, int values) {
  ::onnx::TensorProto* t = proto.mutable_graph()->add_initializer();
  t->set_name(name);
  t->set_data_type(::onnx::TensorProto::FLOAT);
  for (const std::int64_t d : dims) t->add_dims(d);
  for (int i = 0; i < values; ++i) t->add_float_data(1.0F);
}

TEST(OnnxModelTest, FuzzedNodeWithoutAnOutputIsRefused) {
  // fuzz_onnx flipped a bit of a MobileNetV2 graph's Add node, turning its output into an unknown
  // field: the walk read node.output(0) of an empty list (UBSan: a null protobuf array).
  const NetworkDescription n = tiny("tiny-mobilenet-netvlad");
  auto bytes = export_onnx(default_metadata(n), random_weights(n, {17, true}));
  ASSERT_TRUE(bytes) << bytes.message();
  ::onnx::ModelProto proto;
  ASSERT_TRUE(proto.ParseFromString(*bytes));
  proto.clear_metadata_props();
  for (const std::string op : {"Add", "Conv", "Clip"}) {
    SCOPED_TRACE(op);
    ::onnx::ModelProto changed = proto;
    ::onnx::NodeProto* node = nullptr;
    for (auto& candidate : *changed.mutable_graph()->mutable_node()) {
      if (candidate.op_type() == op) {
        node = &candidate;
        break;
      }
    }
    ASSERT_NE(node, nullptr);
    node->clear_output();
    node->clear_name();  // the message then names the node by its op alone
    EXPECT_THAT(import_onnx(changed.SerializeAsString(), {}, "no-output.onnx").message(),
                HasSubstr("expected one output, found 0"));
  }
}

TEST(OnnxModelTest, FuzzedDimensionsWhoseProductOverflowsAreRefused) {
  ::onnx::ModelProto proto;
  float_initializer(proto, "a", {std::int64_t{1} << 34, std::int64_t{1} << 34}, 0);
  EXPECT_THAT(import_onnx(proto.SerializeAsString(), {}, "huge.onnx").message(),
              HasSubstr("\"a\" is too large"));
}

TEST(OnnxModelTest, FuzzedEncoderIndicesFarApartAreRefused) {
  ::onnx::ModelProto proto;
  float_initializer(proto, "encoder.-2147483648.weight", {1, 1, 3, 3}, 9);
  float_initializer(proto, "encoder.2147483647.weight", {1, 1, 3, 3}, 9);
  float_initializer(proto, "pool.centroids", {1, 1}, 1);
  EXPECT_THAT(import_onnx(proto.SerializeAsString(), {}, "indices.onnx").message(),
              HasSubstr("encoder.2147483647 follows encoder.-2147483648"));
}

TEST(OnnxModelTest, FuzzedMetadataNamingVgg16WithoutWeightsFailsOnTheFirstInitializer) {
  // 600 bytes of metadata: the import drew VGG16's random weights (seconds, hundreds of MB) before
  // it looked for the first initializer; now only a missing optional tensor draws them.
  auto network = network_preset("netvlad:vgg16");
  ASSERT_TRUE(network) << network.message();
  ::onnx::ModelProto proto;
  for (const auto& [key, value] : metadata_to_strings(default_metadata(*network))) {
    auto* p = proto.add_metadata_props();
    p->set_key(key);
    p->set_value(value);
  }
  const auto start = std::chrono::steady_clock::now();
  EXPECT_THAT(import_onnx(proto.SerializeAsString(), {}, "vgg16.onnx").message(),
              HasSubstr("initializer \"encoder.0.weight\" (for backbone.conv1_1.weight) missing"));
  // Before the fix: 5.8 s and 680 MB in an ASan build (the `asan` preset), 2 ms after. The bound is
  // loose so that a loaded machine never fails it; in a release build the old path may pass it.
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(), 1.0);
}

}  // namespace
}  // namespace retrace::models::onnx
