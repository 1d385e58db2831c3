// `retrace quantize MODEL --calib RECORDING... --out MODEL_INT8`: post-training int8 quantization
// (docs/quantization.md). Runs the fp32 reference over calibration frames (the left camera,
// evenly spread over all recordings), collects each activation's range (min/max or percentile),
// writes the int8 model file, and with --eval measures int8 against fp32 on a held-out recording.
#include <algorithm>
#include <filesystem>
#include <map>
#include <memory>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "drivers/recording/recording.h"
#include "models/int8/quantize.h"
#include "models/preprocess.h"
#include "models/quantization.h"
#include "models/reference/reference_engine.h"
#include "platform/log.h"
#include "tools/eval/eval_output.h"
#include "tools/quantize/quant_report.h"
#include "tools/retrace/commands.h"

namespace retrace::tools {

namespace {

using platform::make_error;

struct QuantizeArgs {
  std::string model;
  std::vector<std::string> calib;
  std::string out;
  int frames = 64;
  std::string method = "percentile";
  double percentile = 99.99;
  int weight_bits = models::kPortableWeightBits;
  std::string bias_correction = "on";
  std::string eval_recording;
  std::string report;
  quantize::QuantReportOptions report_options;
};

// The calibration images: `count` left-camera frames spread evenly over all recordings' frames.
platform::Status calibrate(const models::ModelFile& model, const models::reference::ReferenceEngine& engine,
                           const QuantizeArgs& args, models::int8::Calibrator& calibrator) {
  struct Source {
    std::size_t recording;
    std::size_t frame;
  };
  std::vector<drivers::recording::Recording> recordings;
  std::vector<Source> all;
  for (const std::string& path : args.calib) {
    auto r = drivers::recording::Recording::open(path);
    if (!r) return r.error();
    for (std::size_t i = 0; i < r->frames().size(); ++i)
      if (r->frames()[i].camera == 0) all.push_back({recordings.size(), i});
    recordings.push_back(std::move(*r));
  }
  if (all.empty()) return make_error("--calib: the recordings hold no frames of camera 0");
  const std::size_t count = std::min(all.size(), static_cast<std::size_t>(args.frames));
  for (std::size_t k = 0; k < count; ++k) {
    const Source& s = all[k * all.size() / count];
    const drivers::recording::Recording& rec = recordings[s.recording];
    const auto& entry = rec.frames()[s.frame];
    auto image = rec.load_image(entry);
    if (!image) return image.error();
    auto input = models::preprocess(*image, model.metadata().preprocessing);
    if (!input) return make_error("{}/{}: {}", rec.directory(), entry.file, input.message());
    if (auto st = calibrator.add_frame(engine, *input); !st)
      return make_error("{}/{}: {}", rec.directory(), entry.file, st.message());
  }
  if (model.network().head_kind == models::HeadKind::kPoseRegressor) return calibrator.add_pairs(engine);
  return {};
}

platform::Status run(const QuantizeArgs& args, const std::string& command) {
  if (!args.report.empty() && args.eval_recording.empty()) return make_error("--report needs --eval RECORDING");
  auto model = models::ModelFile::open(args.model);
  if (!model) return model.error();
  if (model->metadata().is_int8()) return make_error("{}: already an int8 model", args.model);
  auto engine = models::reference::ReferenceEngine::create(*model);
  if (!engine) return engine.error();

  models::int8::CalibrationOptions options;
  options.method =
      args.method == "minmax" ? models::int8::RangeMethod::kMinmax : models::int8::RangeMethod::kPercentile;
  options.percentile = args.percentile;
  models::int8::Calibrator calibrator(model->network(), options);
  if (auto s = calibrate(*model, *engine, args, calibrator); !s) return s;
  auto ranges = calibrator.ranges();
  if (!ranges) return ranges.error();

  models::CalibrationInfo info;
  info.method = args.method;
  info.percentile = options.method == models::int8::RangeMethod::kMinmax ? 100.0 : args.percentile;
  info.frames = calibrator.frames();
  info.sources = args.calib;
  const auto means =
      args.bias_correction == "on" ? calibrator.channel_means() : std::map<std::string, std::vector<float>>{};
  auto quantized = models::int8::quantize_model(*model, *ranges, info, args.weight_bits, means);
  if (!quantized) return quantized.error();
  quantized->metadata.provenance.command_line = command;
  quantized->metadata.provenance.extra["quantized_from"] = args.model;
  if (auto s = models::write_model_file(args.out, quantized->metadata, quantized->tensors); !s) return s;

  auto params = models::quantization_from_json(quantized->metadata.quantization, model->network());
  if (!params) return params.error();
  fmt::print(
      "calibrated on {} frames ({}{}); weights: {} bits; bias correction {}\n", calibrator.frames(),
      args.method,
      options.method == models::int8::RangeMethod::kPercentile ? fmt::format(" {}", args.percentile) : "",
      args.weight_bits, args.bias_correction);
  fmt::print("  {:<22} {:>12} {:>12} {:>4} {:>12} {:>5}\n", "activation", "min", "max", "type", "scale", "zp");
  for (const models::ActivationSpec& spec : models::required_activations(model->network())) {
    const models::int8::TensorRange& r = ranges->at(spec.name);
    const models::ActivationQuant& q = params->activations.at(spec.name);
    fmt::print("  {:<22} {:>12.5g} {:>12.5g} {:>4} {:>12.5g} {:>5}\n", spec.name, r.min, r.max,
               q.is_unsigned ? "U8" : "I8", q.scale, q.zero_point);
  }
  fmt::print("int8 model: {}\n", args.out);

  if (args.eval_recording.empty()) return {};
  auto int8_model = models::ModelFile::open(args.out);
  if (!int8_model) return int8_model.error();
  auto recording = drivers::recording::Recording::open(args.eval_recording);
  if (!recording) return recording.error();
  auto report = quantize::compare_fp32_int8(*model, *int8_model, *recording, args.report_options);
  if (!report) return report.error();
  fmt::print("{}", quantize::format_report(*report));
  if (!args.report.empty()) {
    nlohmann::json j = quantize::report_json(*report);
    j["command"] = command;
    j["fp32_model"] = args.model;
    j["int8_model"] = args.out;
    if (auto s = eval::write_json_file(args.report, j); !s) return s;
    fmt::print("report: {}\n", args.report);
  }
  return {};
}

}  // namespace

void add_quantize_command(CLI::App& app, int& exit_code) {
  auto args = std::make_shared<QuantizeArgs>();
  auto* cmd = app.add_subcommand("quantize", "Quantize an fp32 model to int8, calibrated on recordings");
  cmd->add_option("model", args->model, "fp32 model file")->required()->check(CLI::ExistingFile);
  cmd->add_option("--calib", args->calib, "Calibration recordings (frames of the left camera)")->required();
  cmd->add_option("--out", args->out, "int8 model file to write")->required();
  cmd->add_option("--frames", args->frames, "Calibration frames, spread evenly over the recordings")
      ->capture_default_str()
      ->check(CLI::Range(1, 100000));
  cmd->add_option("--method", args->method, "Activation ranges: minmax or percentile")
      ->capture_default_str()
      ->check(CLI::IsMember({"minmax", "percentile"}));
  cmd->add_option("--percentile", args->percentile, "percentile: the range is [P(100-p), P(p)] of each tensor")
      ->capture_default_str()
      ->check(CLI::Range(50.0, 100.0));
  cmd->add_option("--weight-bits", args->weight_bits,
                  "Weight precision: 7 runs exactly on every x86 int8 kernel (int16 pair sums without VNNI), "
                  "8 only on VNNI CPUs")
      ->capture_default_str()
      ->check(CLI::IsMember({7, 8}));
  cmd->add_option(
         "--bias-correction", args->bias_correction,
         "on: each layer's bias absorbs the mean error of its rounded weights on its calibrated mean "
         "input (docs/quantization.md); off: plain rounding")
      ->capture_default_str()
      ->check(CLI::IsMember({"on", "off"}));
  cmd->add_option("--layer-samples", args->report_options.layer_samples,
                  "--eval: samples for the per-layer int8-vs-fp32 cosines (0: none)")
      ->capture_default_str()
      ->check(CLI::Range(0, 1000));
  cmd->add_option("--eval", args->eval_recording,
                  "Held-out recording with ground truth: compare int8 with fp32 (descriptor cosine, recall@1, "
                  "or pose error)");
  cmd->add_option("--every", args->report_options.place.every, "--eval: use every Nth left frame")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  cmd->add_option("--report", args->report, "--eval: also write the comparison as JSON here");
  cmd->callback([args, &exit_code] {
    std::vector<std::string> words = {"retrace", "quantize", args->model};
    for (const std::string& c : args->calib) words.insert(words.end(), {"--calib", c});
    words.insert(words.end(),
                 {"--out", args->out, "--frames", std::to_string(args->frames), "--method", args->method,
                  "--percentile", fmt::format("{}", args->percentile), "--weight-bits",
                  std::to_string(args->weight_bits), "--bias-correction", args->bias_correction});
    if (!args->eval_recording.empty()) words.insert(words.end(), {"--eval", args->eval_recording});
    if (auto s = run(*args, eval::command_line(words)); !s) {
      platform::logger("quantize")->error("{}", s.message());
      exit_code = 1;
    }
  });
}

}  // namespace retrace::tools
