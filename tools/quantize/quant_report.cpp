#include "tools/quantize/quant_report.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <memory>
#include <span>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "models/engine.h"
#include "models/int8/int8_engine.h"
#include "models/pose_scaling.h"
#include "models/preprocess.h"
#include "models/quantization.h"
#include "models/reference/reference_engine.h"
#include "tools/eval/pose_eval.h"

namespace retrace::tools::quantize {

namespace {

using platform::make_error;

struct Engines {
  std::unique_ptr<models::InferenceEngine> fp32;
  std::unique_ptr<models::InferenceEngine> int8;
};

platform::Result<Engines> make_engines(const models::ModelFile& fp32, const models::ModelFile& int8) {
  if (fp32.metadata().is_int8()) return make_error("{}: expected the fp32 model, this one is int8", fp32.label());
  if (!int8.metadata().is_int8()) return make_error("{}: expected an int8 model, this one is fp32", int8.label());
  if (models::to_json(fp32.network()) != models::to_json(int8.network())) {
    return make_error("{} and {} describe different networks", fp32.label(), int8.label());
  }
  auto a = models::make_engine(fp32, {.kind = "reference"});
  if (!a) return a.error();
  auto b = models::make_engine(int8, {.kind = "auto"});
  if (!b) return b.error();
  return Engines{std::move(*a), std::move(*b)};
}

platform::Result<models::FeatureMap> load_input(const models::ModelFile& model,
                                                const drivers::recording::Recording& recording,
                                                const eval::EvalSample& sample) {
  const auto& entry = recording.frames()[sample.frame];
  auto image = recording.load_image(entry);
  if (!image) return image.error();
  auto input = models::preprocess(*image, model.metadata().preprocessing);
  if (!input) return make_error("{}/{}: {}", recording.directory(), entry.file, input.message());
  return input;
}

double cosine(std::span<const float> a, std::span<const float> b) {
  double ab = 0;
  double aa = 0;
  double bb = 0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    ab += static_cast<double>(a[i]) * b[i];
    aa += static_cast<double>(a[i]) * a[i];
    bb += static_cast<double>(b[i]) * b[i];
  }
  // Two zero vectors agree perfectly; one zero vector against a non-zero one not at all.
  if (aa == 0 || bb == 0) return aa == bb ? 1.0 : 0.0;
  return ab / std::sqrt(aa * bb);
}

platform::Status compare_place(Engines& engines, const models::ModelFile& fp32,
                               const drivers::recording::Recording& recording,
                               const std::vector<eval::EvalSample>& samples, const QuantReportOptions& options,
                               QuantReport& report) {
  std::vector<std::vector<float>> d32;
  std::vector<std::vector<float>> d8;
  double sum = 0;
  report.min_cosine = 1.0;
  for (const eval::EvalSample& s : samples) {
    auto input = load_input(fp32, recording, s);
    if (!input) return input.error();
    auto a = engines.fp32->encode(*input);
    if (!a) return a.error();
    auto b = engines.int8->encode(*input);
    if (!b) return b.error();
    const double c = cosine(*a, *b);
    sum += c;
    report.min_cosine = std::min(report.min_cosine, c);
    d32.push_back(std::move(*a));
    d8.push_back(std::move(*b));
  }
  report.mean_cosine = samples.empty() ? 0.0 : sum / static_cast<double>(samples.size());
  const auto relations = eval::ground_truth(samples, samples, true, options.place);
  report.fp32_cases = eval::evaluate(d32, d32, relations);
  report.int8_cases = eval::evaluate(d8, d8, relations);
  return {};
}

platform::Status compare_pose(Engines& engines, const models::ModelFile& fp32,
                              const drivers::recording::Recording& recording,
                              const std::vector<eval::EvalSample>& samples, const QuantReportOptions& options,
                              QuantReport& report) {
  const models::PoseScaling& scaling = *fp32.metadata().pose_scaling;
  std::vector<std::vector<float>> b32;
  std::vector<std::vector<float>> b8;
  for (const eval::EvalSample& s : samples) {
    auto input = load_input(fp32, recording, s);
    if (!input) return input.error();
    auto a = engines.fp32->branch_vector(*input);
    if (!a) return a.error();
    auto b = engines.int8->branch_vector(*input);
    if (!b) return b.error();
    b32.push_back(std::move(*a));
    b8.push_back(std::move(*b));
  }
  double diff = 0;
  const auto gap = static_cast<std::size_t>(std::max(options.pose_pair_gap, 1));
  for (std::size_t i = 0; i + gap < samples.size(); ++i) {
    const platform::Pose truth = samples[i].T_world_cam.inverse() * samples[i + gap].T_world_cam;
    auto y32 = engines.fp32->regress(b32[i], b32[i + gap]);
    if (!y32) return y32.error();
    auto y8 = engines.int8->regress(b8[i], b8[i + gap]);
    if (!y8) return y8.error();
    for (std::size_t k = 0; k < y32->size(); ++k) diff += std::fabs((*y32)[k] - (*y8)[k]);
    auto p32 = models::pose_from_outputs(scaling, *y32);
    auto p8 = models::pose_from_outputs(scaling, *y8);
    if (!p32 || !p8) continue;  // a (near) zero quaternion: no rotation to compare
    const eval::PoseError e32 = eval::pose_error(*p32, truth);
    const eval::PoseError e8 = eval::pose_error(*p8, truth);
    report.fp32_translation_m += e32.translation_m;
    report.fp32_rotation_deg += e32.rotation_deg;
    report.int8_translation_m += e8.translation_m;
    report.int8_rotation_deg += e8.rotation_deg;
    ++report.pairs;
  }
  if (report.pairs > 0) {
    const double n = report.pairs;
    report.fp32_translation_m /= n;
    report.fp32_rotation_deg /= n;
    report.int8_translation_m /= n;
    report.int8_rotation_deg /= n;
    report.mean_abs_output_difference = diff / (n * models::kPoseOutputs);
  }
  return {};
}

// The names compared per layer, in network order: every calibrated activation the fp32 reference
// also records, then the head's own intermediates.
std::vector<std::string> layer_names(const models::NetworkDescription& network) {
  std::vector<std::string> names;
  for (const models::ActivationSpec& spec : models::required_activations(network)) names.push_back(spec.name);
  for (const char* head : {"netvlad.soft_assign", "netvlad.vlad", "projection", "descriptor"}) {
    if (std::find(names.begin(), names.end(), head) == names.end()) names.emplace_back(head);
  }
  return names;
}

// Both engines are the portable references, so a layer's cosine is quantization's own loss, not
// an engine's rounding; the cosines compound, as they do on the vehicle.
platform::Status compare_layers(const models::ModelFile& fp32, const models::ModelFile& int8,
                                const drivers::recording::Recording& recording,
                                const std::vector<eval::EvalSample>& samples,
                                const QuantReportOptions& options, QuantReport& report) {
  const auto count = std::min(samples.size(), static_cast<std::size_t>(std::max(options.layer_samples, 0)));
  if (count == 0) return {};
  auto reference = models::reference::ReferenceEngine::create(fp32);
  if (!reference) return reference.error();
  auto quantized = models::int8::Int8ReferenceEngine::create(int8);
  if (!quantized) return quantized.error();
  const bool pose = report.pose;
  std::map<std::string, LayerFidelity> by_name;
  for (std::size_t k = 0; k < count; ++k) {
    auto input = load_input(fp32, recording, samples[k * samples.size() / count]);
    if (!input) return input.error();
    models::Intermediates a;
    models::Intermediates b;
    if (pose) {
      if (auto r = reference->branch_vector(*input, &a); !r) return r.error();
      if (auto r = quantized->branch_vector(*input, &b); !r) return r.error();
    } else {
      if (auto r = reference->encode(*input, &a); !r) return r.error();
      if (auto r = quantized->encode(*input, &b); !r) return r.error();
    }
    for (const auto& [name, x] : a) {
      const auto it = b.find(name);
      if (it == b.end() || it->second.data.size() != x.data.size()) continue;
      const double c = cosine(x.data, it->second.data);
      LayerFidelity& f = by_name[name];
      if (f.name.empty()) f = {.name = name, .mean_cosine = 0, .min_cosine = 1.0};
      f.mean_cosine += c / static_cast<double>(count);
      f.min_cosine = std::min(f.min_cosine, c);
    }
  }
  for (const std::string& name : layer_names(fp32.network())) {
    if (const auto it = by_name.find(name); it != by_name.end()) report.layers.push_back(it->second);
  }
  return {};
}

double increase_percent(double base, double value) { return base > 0 ? 100.0 * (value - base) / base : 0.0; }

}  // namespace

platform::Result<QuantReport> compare_fp32_int8(const models::ModelFile& fp32, const models::ModelFile& int8,
                                                const drivers::recording::Recording& recording,
                                                const QuantReportOptions& options) {
  auto engines = make_engines(fp32, int8);
  if (!engines) return engines.error();
  auto samples = eval::select_samples(recording, options.place.every);
  if (!samples) return samples.error();
  QuantReport report;
  report.recording = recording.directory();
  report.fp32_engine = engines->fp32->describe();
  report.int8_engine = engines->int8->describe();
  report.samples = static_cast<int>(samples->size());
  report.pose = fp32.network().head_kind == models::HeadKind::kPoseRegressor;
  auto status = report.pose ? compare_pose(*engines, fp32, recording, *samples, options, report)
                            : compare_place(*engines, fp32, recording, *samples, options, report);
  if (!status) return status.error();
  if (auto layers = compare_layers(fp32, int8, recording, *samples, options, report); !layers)
    return layers.error();
  return report;
}

std::string format_layers(const QuantReport& r) {
  if (r.layers.empty()) return {};
  std::string out = "  per layer, int8 reference vs fp32 reference (cosine mean, min):\n";
  for (const LayerFidelity& f : r.layers)
    out += fmt::format("    {:<36} {:.6f} {:.6f}\n", f.name, f.mean_cosine, f.min_cosine);
  return out;
}

std::string format_report(const QuantReport& r) {
  std::string out = fmt::format("int8 vs fp32 on {} ({} samples)\n  fp32: {}\n  int8: {}\n", r.recording, r.samples,
                                r.fp32_engine, r.int8_engine);
  out += format_layers(r);
  if (r.pose) {
    out += fmt::format("  pose pairs {}: translation error fp32 {:.4f} m, int8 {:.4f} m ({:+.2f} %)\n", r.pairs,
                       r.fp32_translation_m, r.int8_translation_m,
                       increase_percent(r.fp32_translation_m, r.int8_translation_m));
    out += fmt::format("  rotation error fp32 {:.4f} deg, int8 {:.4f} deg ({:+.2f} %)\n", r.fp32_rotation_deg,
                       r.int8_rotation_deg, increase_percent(r.fp32_rotation_deg, r.int8_rotation_deg));
    out += fmt::format("  mean |int8 - fp32| of the scaled outputs: {:.6f}\n", r.mean_abs_output_difference);
    return out;
  }
  out += fmt::format("  descriptor cosine: mean {:.6f}, min {:.6f}\n", r.mean_cosine, r.min_cosine);
  for (std::size_t i = 0; i < r.fp32_cases.size(); ++i) {
    const eval::CaseMetrics& a = r.fp32_cases[i];
    const eval::CaseMetrics& b = r.int8_cases[i];
    out += fmt::format("  recall@1 {:<8} ({:>3} queries): fp32 {:.3f}, int8 {:.3f} (drop {:+.1f} points)\n",
                       eval::to_string(a.kind), a.queries, a.recall_at_1, b.recall_at_1,
                       100.0 * (a.recall_at_1 - b.recall_at_1));
  }
  return out;
}

nlohmann::json report_json(const QuantReport& r) {
  nlohmann::json j = {{"recording", r.recording},
                      {"fp32_engine", r.fp32_engine},
                      {"int8_engine", r.int8_engine},
                      {"samples", r.samples}};
  j["layers"] = nlohmann::json::array();
  for (const LayerFidelity& f : r.layers)
    j["layers"].push_back({{"name", f.name}, {"mean_cosine", f.mean_cosine}, {"min_cosine", f.min_cosine}});
  if (r.pose) {
    j["pose"] = {{"pairs", r.pairs},
                 {"fp32_translation_error_m", r.fp32_translation_m},
                 {"int8_translation_error_m", r.int8_translation_m},
                 {"translation_error_increase_percent", increase_percent(r.fp32_translation_m, r.int8_translation_m)},
                 {"fp32_rotation_error_deg", r.fp32_rotation_deg},
                 {"int8_rotation_error_deg", r.int8_rotation_deg},
                 {"rotation_error_increase_percent", increase_percent(r.fp32_rotation_deg, r.int8_rotation_deg)},
                 {"mean_abs_output_difference", r.mean_abs_output_difference}};
    return j;
  }
  j["descriptor_cosine"] = {{"mean", r.mean_cosine}, {"min", r.min_cosine}};
  j["recall_at_1"] = nlohmann::json::array();
  for (std::size_t i = 0; i < r.fp32_cases.size(); ++i) {
    j["recall_at_1"].push_back({{"case", eval::to_string(r.fp32_cases[i].kind)},
                                {"queries", r.fp32_cases[i].queries},
                                {"fp32", r.fp32_cases[i].recall_at_1},
                                {"int8", r.int8_cases[i].recall_at_1}});
  }
  return j;
}

}  // namespace retrace::tools::quantize
