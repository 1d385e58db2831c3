// `retrace quantize` end to end on the forest-small fixture: calibrate a small random place network
// and a pose regressor on the recording, write int8 model files that load, and measure them with
// --eval / --report (the numbers docs/benchmarks.md reports, here only checked for sanity).
#include <algorithm>
#include <cstdlib>
#include <fstream>
#include <string>

#include <fmt/format.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "models/engine.h"
#include "models/model_file.h"
#include "models/quantization.h"
#include "models/random_model.h"
#include "tests/support/test_support.h"

namespace retrace::models {
namespace {

nlohmann::json read_json(const std::string& path) {
  std::ifstream f(path);
  return nlohmann::json::parse(f, nullptr, false);
}

std::string quantize_command(const std::string& model, const std::string& out, const std::string& extra) {
  const std::string recording = retrace::testing::forest_small_dir();
  return fmt::format("'{}' quantize '{}' --calib '{}' --out '{}' --frames 12 --eval '{}' --every 10 {}",
                     retrace::testing::retrace_binary(), model, recording, out, recording, extra);
}

TEST(QuantizeCommand, PlaceNetworkOnForestSmall) {
  retrace::testing::ScratchDir dir("quantize_place");
  auto network = network_preset("netvlad:vgg16-w1/16@64");
  ASSERT_TRUE(network) << network.message();
  ASSERT_TRUE(write_random_model(dir.file("fp32.safetensors"), *network, {.seed = 4, .random_biases = true}));
  for (const std::string method : {"minmax", "percentile"}) {
    const std::string out = dir.file(method + ".safetensors");
    const std::string report = dir.file(method + ".json");
    // minmax also asks for 8-bit weights and no bias correction; percentile takes the defaults:
    // 7 bits, bias correction on.
    const int weight_bits = method == "minmax" ? 8 : kPortableWeightBits;
    const bool bias_correction = method != "minmax";
    std::string output;
    const int status = retrace::testing::run_command(
        quantize_command(dir.file("fp32.safetensors"), out,
                         "--method " + method + " --report '" + report + "'" +
                             (method == "minmax" ? " --weight-bits 8 --bias-correction off" : "")),
        &output);
    ASSERT_EQ(status, 0) << output;
    EXPECT_NE(output.find("descriptor cosine"), std::string::npos) << output;
    auto model = ModelFile::open(out);
    ASSERT_TRUE(model) << model.message();
    EXPECT_TRUE(model->metadata().is_int8());
    auto params = quantization_from_json(model->metadata().quantization, model->network());
    ASSERT_TRUE(params) << params.message();
    EXPECT_EQ(params->calibration.frames, 12);
    EXPECT_EQ(params->calibration.method, method);
    EXPECT_EQ(params->weight_bits, weight_bits);
    EXPECT_EQ(params->calibration.bias_correction, bias_correction);
    EXPECT_NE(output.find(fmt::format("weights: {} bits", weight_bits)), std::string::npos) << output;
    // Every stored weight lies within the declared bits, and the largest channel reaches them.
    auto w = model->read_i8("backbone.conv1_1.weight");
    ASSERT_TRUE(w) << w.message();
    int max_abs = 0;
    for (const std::int8_t v : *w) max_abs = std::max(max_abs, std::abs(static_cast<int>(v)));
    EXPECT_EQ(max_abs, weight_max(weight_bits));
    auto engine = make_engine(*model, {.kind = "auto"});
    ASSERT_TRUE(engine) << engine.message();

    const nlohmann::json j = read_json(report);
    ASSERT_FALSE(j.is_discarded()) << report;
    EXPECT_GT(j["samples"].get<int>(), 5);
    // Random weights are not a trained network, but int8 must still track fp32 closely.
    EXPECT_GT(j["descriptor_cosine"]["mean"].get<double>(), 0.95) << j.dump(2);
    EXPECT_LE(j["descriptor_cosine"]["mean"].get<double>(), 1.0 + 1e-9);
    ASSERT_EQ(j["recall_at_1"].size(), 3U);
    // Per layer, in network order from the input to the descriptor, each a cosine.
    const nlohmann::json& layers = j["layers"];
    ASSERT_GT(layers.size(), 3U) << j.dump(2);
    EXPECT_EQ(layers.front()["name"], "input");
    EXPECT_EQ(layers.back()["name"], "descriptor");
    EXPECT_EQ(layers[1]["name"], "backbone.conv1_1");
    for (const nlohmann::json& l : layers) {
      EXPECT_GT(l["min_cosine"].get<double>(), 0.5) << l.dump();
      EXPECT_LE(l["min_cosine"].get<double>(), l["mean_cosine"].get<double>() + 1e-12) << l.dump();
      EXPECT_LE(l["mean_cosine"].get<double>(), 1.0 + 1e-9) << l.dump();
    }
    EXPECT_NE(output.find("per layer"), std::string::npos) << output;
  }
}

TEST(QuantizeCommand, PoseRegressorOnForestSmall) {
  retrace::testing::ScratchDir dir("quantize_pose");
  auto network = network_preset("pose_regressor:vgg16-w1/16@64");
  ASSERT_TRUE(network) << network.message();
  ASSERT_TRUE(write_random_model(dir.file("fp32.safetensors"), *network, {.seed = 5, .random_biases = true}));
  std::string output;
  const int status = retrace::testing::run_command(
      quantize_command(dir.file("fp32.safetensors"), dir.file("int8.safetensors"),
                       "--report '" + dir.file("r.json") + "'"),
      &output);
  ASSERT_EQ(status, 0) << output;
  const nlohmann::json j = read_json(dir.file("r.json"));
  ASSERT_FALSE(j.is_discarded());
  EXPECT_GT(j["pose"]["pairs"].get<int>(), 3) << j.dump(2);
  EXPECT_GE(j["pose"]["mean_abs_output_difference"].get<double>(), 0.0);
  EXPECT_LT(j["pose"]["mean_abs_output_difference"].get<double>(), 0.05) << j.dump(2);
}

TEST(QuantizeCommand, RefusesAnInt8ModelAndMissingRecordings) {
  retrace::testing::ScratchDir dir("quantize_refuse");
  auto network = network_preset("netvlad:vgg16-w1/16@64");
  ASSERT_TRUE(network);
  ASSERT_TRUE(write_random_model(dir.file("fp32.safetensors"), *network));
  std::string output;
  EXPECT_NE(retrace::testing::run_command(fmt::format("'{}' quantize '{}' --calib '{}' --out '{}'",
                                                      retrace::testing::retrace_binary(), dir.file("fp32.safetensors"),
                                                      dir.file("no-such-recording"), dir.file("q.safetensors")),
                                          &output),
            0);
  EXPECT_NE(output.find("no-such-recording"), std::string::npos) << output;
  // Quantizing twice is refused, naming the file.
  ASSERT_EQ(retrace::testing::run_command(fmt::format("'{}' quantize '{}' --calib '{}' --out '{}' --frames 2",
                                                      retrace::testing::retrace_binary(), dir.file("fp32.safetensors"),
                                                      retrace::testing::forest_small_dir(), dir.file("q.safetensors")),
                                          &output),
            0)
      << output;
  EXPECT_NE(retrace::testing::run_command(fmt::format("'{}' quantize '{}' --calib '{}' --out '{}'",
                                                      retrace::testing::retrace_binary(), dir.file("q.safetensors"),
                                                      retrace::testing::forest_small_dir(), dir.file("qq.safetensors")),
                                          &output),
            0);
  EXPECT_NE(output.find("already an int8 model"), std::string::npos) << output;
}

}  // namespace
}  // namespace retrace::models
