// ONNX export runs in another runtime (OpenCV DNN) with the reference engine's results, and
// export -> import gives the same model back; a file with only pytorch-NetVlad names (no Retrace
// metadata) imports to a network inferred from its shapes.
#include "models/onnx/onnx_model.h"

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

cv::Mat blob(const FeatureMap& m) {
  const int dims[] = {1, m.channels, m.height, m.width};
  cv::Mat b(4, dims, CV_32F);
  std::copy(m.data.begin(), m.data.end(), b.ptr<float>());
  return b;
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
        testing::tiny_pose(Vectorisation::flatten), testing::tiny_pose(Vectorisation::global_average),
        preset("netvlad:vgg16-w1/4@112")}) {
    SCOPED_TRACE(n.name);
    const Weights w = random_weights(n, {rng(), true});
    auto reference = reference::ReferenceEngine::create(n, w);
    ASSERT_TRUE(reference) << reference.message();
    auto bytes = export_onnx(default_metadata(n), w);
    ASSERT_TRUE(bytes) << bytes.message();
    const FeatureMap a = random_input(rng, n);
    if (n.head_kind != HeadKind::pose_regressor) {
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
    auto branch = export_onnx(default_metadata(n), w, {PosePart::branch});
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

TEST(OnnxModelTest, ExportThenImportGivesTheSameModel) {
  retrace::testing::ScratchDir dir("onnx_round_trip");
  for (const NetworkDescription& n : {testing::tiny_netvlad(5), testing::tiny_fc(true), testing::tiny_pose()}) {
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
  options.layout = TorchLayout::torchvision;
  options.network = testing::tiny_pose();  // same backbone, a head the file does not have
  auto imported = import_onnx(stripped, options, "vgg.onnx");
  ASSERT_TRUE(imported) << imported.message();
  EXPECT_EQ(imported->weights.at("backbone.conv2_2.weight"), w.at("backbone.conv2_2.weight"));
  EXPECT_THAT(imported->initialised_randomly, ::testing::Contains("regressor.fc1.weight"));
  EXPECT_THAT(import_onnx("not protobuf at all", {}, "bad.onnx").message(), HasSubstr("bad.onnx"));
}

}  // namespace
}  // namespace retrace::models::onnx
