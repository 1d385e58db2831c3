// The TF.js layers import (models/tfjs/tfjs_model.h) on a small Keras MobileNetV2 written here in
// the format tfjs-converter writes: the imported backbone, run by the fp32 reference engine, must
// compute what Keras computes (a loop evaluation of Keras' layers below: HWIO kernels, batch norm
// after each conv, ReLU6, shortcut adds), with float32 and uint8-quantized weights.
#include "models/tfjs/tfjs_model.h"

#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <random>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "models/backbone_graph.h"
#include "models/random_model.h"
#include "models/reference/reference_engine.h"
#include "tests/models/naive.h"
#include "tests/models/tiny_networks.h"
#include "tests/support/test_support.h"

namespace retrace::models::tfjs {
namespace {

using nlohmann::json;

// Keras' name of a Retrace conv layer (what the importer maps), for writing the test file.
std::string keras_conv(const std::string& layer) {
  std::string n = layer.substr(9);
  if (n == "conv1") return "Conv1";
  if (n.starts_with("block_0_")) return "expanded_conv_" + n.substr(8);
  return n;
}
std::string keras_bn(const std::string& layer) {
  const std::string c = keras_conv(layer);
  return c == "Conv1" ? "bn_Conv1" : c + "_BN";
}

struct KerasLayerWeights {
  std::vector<float> kernel;  // HWIO, or [kh, kw, C, 1] for a depthwise conv
  std::vector<float> gamma, beta, mean, variance;
};

// A Keras MobileNetV2 of `spec` with random weights, as model.json + one weight file in `dir`.
class KerasModel {
 public:
  KerasModel(const BackboneSpec& spec, std::uint64_t seed, bool quantize_kernels) : graph_(lower(spec)) {
    std::mt19937_64 rng(seed);
    std::uniform_real_distribution<float> u(-0.5F, 0.5F);
    std::uniform_real_distribution<float> positive(0.5F, 1.5F);
    for (const BackboneLayer& l : graph_.layers) {
      if (l.op != LayerOp::kConv) continue;
      KerasLayerWeights w;
      w.kernel.resize(static_cast<std::size_t>(l.out.channels) * l.patch());
      for (float& v : w.kernel) v = u(rng);
      if (quantize_kernels) {  // values on the uint8 grid, so dequantization is exact
        for (float& v : w.kernel) v = kMin + kScale * std::round((v - kMin) / kScale);
      }
      for (auto* p : {&w.gamma, &w.beta, &w.mean, &w.variance})
        p->resize(static_cast<std::size_t>(l.out.channels));
      for (int c = 0; c < l.out.channels; ++c) {
        w.gamma[c] = positive(rng);
        w.beta[c] = u(rng);
        w.mean[c] = u(rng);
        w.variance[c] = positive(rng);
      }
      weights_[l.name] = std::move(w);
    }
    quantize_ = quantize_kernels;
  }

  void write(const std::filesystem::path& dir) const {
    json layers = json::array();
    json manifest = json::array();
    std::vector<std::byte> bytes;
    const auto add_weight = [&](const std::string& name, std::vector<std::int64_t> shape,
                                const std::vector<float>& values, bool quantize) {
      json w = {{"name", name}, {"shape", shape}, {"dtype", "float32"}};
      if (quantize) {
        w["quantization"] = {{"min", kMin}, {"scale", kScale}, {"dtype", "uint8"}};
        for (const float v : values)
          bytes.push_back(static_cast<std::byte>(std::lround((v - kMin) / kScale)));
      } else {
        const auto* p = reinterpret_cast<const std::byte*>(values.data());
        bytes.insert(bytes.end(), p, p + values.size() * sizeof(float));
      }
      manifest.push_back(std::move(w));
    };
    layers.push_back({{"name", "input_1"}, {"class_name", "InputLayer"}, {"config", json::object()}});
    for (const BackboneLayer& l : graph_.layers) {
      if (l.op != LayerOp::kConv) continue;
      const KerasLayerWeights& w = weights_.at(l.name);
      const bool dw = l.depthwise();
      json config = {{"name", keras_conv(l.name)},
                     {"kernel_size", {l.kernel, l.kernel}},
                     {"strides", {l.stride, l.stride}},
                     {"use_bias", false}};
      if (!dw) config["filters"] = l.out.channels;
      layers.push_back({{"name", keras_conv(l.name)},
                        {"class_name", dw ? "DepthwiseConv2D" : "Conv2D"},
                        {"config", config}});
      layers.push_back({{"name", keras_bn(l.name)},
                        {"class_name", "BatchNormalization"},
                        {"config", {{"epsilon", kEpsilon}, {"center", true}, {"scale", true}}}});
      const std::int64_t k = l.kernel;
      add_weight(keras_conv(l.name) + (dw ? "/depthwise_kernel" : "/kernel"),
                 dw ? std::vector<std::int64_t>{k, k, l.in.channels, 1}
                    : std::vector<std::int64_t>{k, k, l.in.channels, l.out.channels},
                 w.kernel, quantize_);
      add_weight(keras_bn(l.name) + "/gamma", {l.out.channels}, w.gamma, false);
      add_weight(keras_bn(l.name) + "/beta", {l.out.channels}, w.beta, false);
      add_weight(keras_bn(l.name) + "/moving_mean", {l.out.channels}, w.mean, false);
      add_weight(keras_bn(l.name) + "/moving_variance", {l.out.channels}, w.variance, false);
    }
    const json root = {{"modelTopology",
                        {{"keras_version", "2.2.4"},
                         {"model_config", {{"class_name", "Model"}, {"config", {{"layers", layers}}}}}}},
                       {"weightsManifest", {{{"paths", {"group1-shard1of1.bin"}}, {"weights", manifest}}}}};
    std::ofstream(dir / "model.json") << root.dump();
    std::ofstream bin(dir / "group1-shard1of1.bin", std::ios::binary);
    bin.write(reinterpret_cast<const char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
  }

  // Keras' forward pass written as loops: conv in HWIO, then batch norm, then the activation.
  FeatureMap forward(const FeatureMap& input) const {
    std::vector<FeatureMap> out;
    const auto of = [&](int i) -> const FeatureMap& { return i < 0 ? input : out[i]; };
    for (const BackboneLayer& l : graph_.layers) {
      const FeatureMap& x = of(l.input);
      if (l.op == LayerOp::kAdd) {
        FeatureMap sum = x;
        for (std::size_t i = 0; i < sum.data.size(); ++i) sum.data[i] += of(l.residual).data[i];
        out.push_back(std::move(sum));
        continue;
      }
      const KerasLayerWeights& w = weights_.at(l.name);
      const bool dw = l.depthwise();
      const int in = l.in.channels / l.groups;
      FeatureMap y(l.out.channels, l.out.height, l.out.width);
      for (int o = 0; o < l.out.channels; ++o) {
        for (int oy = 0; oy < l.out.height; ++oy) {
          for (int ox = 0; ox < l.out.width; ++ox) {
            double s = 0.0;
            for (int i = 0; i < in; ++i) {
              for (int ky = 0; ky < l.kernel; ++ky) {
                for (int kx = 0; kx < l.kernel; ++kx) {
                  const int sy = oy * l.stride + ky - l.pad.top;
                  const int sx = ox * l.stride + kx - l.pad.left;
                  if (sy < 0 || sy >= x.height || sx < 0 || sx >= x.width) continue;
                  const std::size_t k =
                      dw ? (static_cast<std::size_t>(ky) * l.kernel + kx) * l.in.channels + o
                         : ((static_cast<std::size_t>(ky) * l.kernel + kx) * in + i) * l.out.channels + o;
                  s += static_cast<double>(w.kernel[k]) * x.at(dw ? o : i, sy, sx);
                }
              }
            }
            s = w.gamma[o] * (s - w.mean[o]) / std::sqrt(w.variance[o] + kEpsilon) + w.beta[o];
            if (l.activation == Activation::kRelu6) s = std::min(std::max(s, 0.0), 6.0);
            y.at(o, oy, ox) = static_cast<float>(s);
          }
        }
      }
      out.push_back(std::move(y));
    }
    return out.back();
  }

 private:
  static constexpr float kMin = -0.5F;
  static constexpr float kScale = 1.0F / 255.0F;
  static constexpr double kEpsilon = 1e-3;
  BackboneGraph graph_;
  std::map<std::string, KerasLayerWeights> weights_;
  bool quantize_ = false;
};

class TfjsImport : public ::testing::Test {
 protected:
  void SetUp() override { network_ = models::testing::tiny_mobilenet_netvlad(); }
  // The imported backbone's output (fp32 reference engine) against Keras' on a random input.
  void expect_keras_outputs(const KerasModel& keras) {
    keras.write(dir_);
    auto imported = import_mobilenetv2((dir_ / "model.json").string(), network_.backbone);
    ASSERT_TRUE(imported) << imported.message();
    auto weights = random_weights(network_, {3, false});
    for (auto& [name, v] : imported->weights) weights[name] = v;
    auto engine = reference::ReferenceEngine::create(network_, weights);
    ASSERT_TRUE(engine) << engine.message();
    std::mt19937_64 rng = retrace::testing::seeded_rng(61);
    const BackboneSpec& bb = network_.backbone;
    const FeatureMap input = naive::random_map(rng, bb.input_channels, bb.input_height, bb.input_width);
    auto got = engine->backbone(input);
    ASSERT_TRUE(got) << got.message();
    const FeatureMap want = keras.forward(input);
    ASSERT_EQ(got->data.size(), want.data.size());
    EXPECT_LT(naive::max_relative_error(got->data, std::vector<double>(want.data.begin(), want.data.end())),
              1e-4);
  }

  retrace::testing::ScratchDir scratch_{"tfjs_import"};
  const std::filesystem::path& dir_ = scratch_.path();
  NetworkDescription network_;
};

TEST_F(TfjsImport, FoldedBatchNormComputesWhatKerasComputes) {
  expect_keras_outputs(KerasModel(network_.backbone, 5, false));
}

TEST_F(TfjsImport, Uint8QuantizedWeightsAreDequantized) {
  expect_keras_outputs(KerasModel(network_.backbone, 6, true));
}

TEST_F(TfjsImport, ErrorsNameTheLayerOrWeight) {
  KerasModel(network_.backbone, 7, false).write(dir_);
  const std::string path = (dir_ / "model.json").string();
  BackboneSpec deeper = network_.backbone;
  deeper.depth = 5;  // the file has blocks 0-2 only
  auto missing = import_mobilenetv2(path, deeper);
  ASSERT_FALSE(missing);
  EXPECT_NE(missing.message().find("\"block_3_expand\""), std::string::npos) << missing.message();
  BackboneSpec wider = network_.backbone;
  wider.width_multiplier = 1.0;
  auto width = import_mobilenetv2(path, wider);
  ASSERT_FALSE(width);
  EXPECT_NE(width.message().find("filters"), std::string::npos) << width.message();
  BackboneSpec torch_padding = network_.backbone;
  torch_padding.padding = StridedPadding::kSymmetric;
  EXPECT_FALSE(import_mobilenetv2(path, torch_padding));
  // A truncated weight file.
  std::filesystem::resize_file(dir_ / "group1-shard1of1.bin", 100);
  auto truncated = import_mobilenetv2(path, network_.backbone);
  ASSERT_FALSE(truncated);
  EXPECT_NE(truncated.message().find("the files hold 100"), std::string::npos) << truncated.message();
  // Not a model.json at all.
  std::ofstream(dir_ / "model.json") << "{\"format\": 1}";
  auto wrong = import_mobilenetv2(path, network_.backbone);
  ASSERT_FALSE(wrong);
  EXPECT_NE(wrong.message().find("modelTopology"), std::string::npos) << wrong.message();
}

// Inputs tests/fuzz/fuzz_tfjs found (docs/fuzzing.md): fields of another type than Keras writes,
// a layer without its config and a shape whose product wraps around. Each threw out of the import
// (json::value()'s type_error, the vector's length_error) or was undefined behaviour (a missing
// key read through a const json, a float too large for an int); each is now an error.
TEST_F(TfjsImport, FuzzedFieldsOfTheWrongTypeAreErrors) {
  KerasModel(network_.backbone, 8, true).write(dir_);
  const std::string path = (dir_ / "model.json").string();
  std::ifstream in(path);
  const json original = json::parse(in);
  const auto import_with = [&](const std::function<void(json&)>& change) {
    json changed = original;
    change(changed);
    std::ofstream(path) << changed.dump();
    return import_mobilenetv2(path, network_.backbone);
  };
  const auto conv1 = [](json& root) -> json& {  // layers[0] is the input layer
    return root["modelTopology"]["model_config"]["config"]["layers"][1];
  };
  const std::vector<std::pair<std::string, std::function<void(json&)>>> cases = {
      {"kernel with stride", [&](json& r) { conv1(r)["config"]["strides"] = "same"; }},
      {"kernel with stride",
       [&](json& r) {
         conv1(r)["config"]["kernel_size"] = {1e300, 3};
       }},
      {"filters", [&](json& r) { conv1(r)["config"]["filters"] = 1e300; }},
      {"use_bias", [&](json& r) { conv1(r)["config"]["use_bias"] = "no"; }},
      {"Conv1", [&](json& r) { conv1(r).erase("config"); }},
      {"Conv1", [&](json& r) { conv1(r)["class_name"] = 2; }},
      {"Conv1", [&](json& r) { conv1(r)["name"] = 1; }},
      {"scale and center",
       [&](json& r) { r["modelTopology"]["model_config"]["config"]["layers"][2]["config"]["scale"] = 1; }},
      {"dtype", [&](json& r) { r["weightsManifest"][0]["weights"][0]["dtype"] = 32; }},
      {"quantization.dtype",
       [&](json& r) { r["weightsManifest"][0]["weights"][0]["quantization"] = "uint8"; }},
      // A manifest naming a file outside the model's folder, or a device read without end.
      {"'/dev/zero': expected the name of a weight file in the model's folder",
       [&](json& r) { r["weightsManifest"][0]["paths"][0] = "/dev/zero"; }},
      {"'../w.bin': expected the name of a weight file",
       [&](json& r) { r["weightsManifest"][0]["paths"][0] = "../w.bin"; }},
      {"'missing.bin': expected the name of a weight file",
       [&](json& r) { r["weightsManifest"][0]["paths"][0] = "missing.bin"; }},
      // 3 * 2^62 values: times 4 bytes that is 0 modulo 2^64, which passed the size check.
      {"2^32",
       [&](json& r) {
         r["weightsManifest"][0]["weights"][0]["shape"] = {3, 1 << 24, 1 << 24, 1 << 14};
       }},
  };
  for (const auto& [expected, change] : cases) {
    auto imported = import_with(change);
    ASSERT_FALSE(imported) << expected;
    EXPECT_NE(imported.message().find(expected), std::string::npos) << imported.message();
  }
}

// The real pretrained model against TF.js itself: tools/setup/check-pretrained.sh fetches nsfwjs'
// MobileNetV2, runs it in TF.js on a fixed input and runs this test with RETRACE_TFJS_CHECK set to
// the folder of TF.js' layer outputs. Skipped without (CI has neither the weights nor node).
std::vector<float> read_floats(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::vector<float> v(std::filesystem::file_size(path) / sizeof(float));
  in.read(reinterpret_cast<char*>(v.data()), static_cast<std::streamsize>(v.size() * sizeof(float)));
  return v;
}

TEST(TfjsImportOfNsfwjs, LayerOutputsMatchTfjs) {
  const char* check = std::getenv("RETRACE_TFJS_CHECK");
  const char* model = std::getenv("RETRACE_TFJS_MODEL");
  if (check == nullptr || model == nullptr) GTEST_SKIP() << "RETRACE_TFJS_CHECK / RETRACE_TFJS_MODEL not set";
  const std::filesystem::path dir(check);
  auto network = network_preset("netvlad:mobilenetv2-b13");
  ASSERT_TRUE(network) << network.message();
  auto imported = import_mobilenetv2(model, network->backbone);
  ASSERT_TRUE(imported) << imported.message();
  auto weights = random_weights(*network, {1, false});
  for (auto& [name, v] : imported->weights) weights[name] = v;
  auto engine = reference::ReferenceEngine::create(*network, weights);
  ASSERT_TRUE(engine) << engine.message();
  FeatureMap input(3, 224, 224);
  input.data = read_floats(dir / "input.f32");
  ASSERT_EQ(input.data.size(), input.size());
  Intermediates inter;
  ASSERT_TRUE(engine->backbone(input, &inter));
  const std::pair<const char*, const char*> layers[] = {
      {"block_1_depthwise_relu", "backbone.block_1_depthwise"},
      {"block_2_add", "backbone.block_2_add"},
      {"block_10_project_BN", "backbone.block_10_project"},
      {"block_12_add", "backbone.block_12_add"}};
  for (const auto& [keras, ours] : layers) {
    const std::vector<float> want = read_floats(dir / (std::string(keras) + ".f32"));
    const FeatureMap& got = inter.at(ours);
    ASSERT_EQ(got.data.size(), want.size()) << ours;
    double worst = 0.0;
    double peak = 0.0;
    for (std::size_t i = 0; i < want.size(); ++i) {
      worst = std::max(worst, static_cast<double>(std::fabs(got.data[i] - want[i])));
      peak = std::max(peak, static_cast<double>(std::fabs(want[i])));
    }
    EXPECT_LT(worst, 1e-3 * peak) << ours << ": largest difference " << worst << " of a peak " << peak;
    std::printf("%s vs TF.js %s: largest difference %.3g of a peak %.3g\n", ours, keras, worst, peak);
  }
}

}  // namespace
}  // namespace retrace::models::tfjs
