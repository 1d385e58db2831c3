#include "tools/bench/encode_timing.h"

#include <algorithm>
#include <chrono>

#include <fmt/format.h>

#include "models/int8/quantize.h"
#include "models/random_model.h"
#include "models/reference/reference_engine.h"
#include "platform/file_io.h"

namespace retrace::tools::bench {

Timing measure(const std::function<bool()>& step, int warmup, int iterations) {
  Timing t;
  for (int i = 0; i < warmup; ++i) step();
  std::vector<double> ms;
  for (int i = 0; i < iterations; ++i) {
    const auto start = std::chrono::steady_clock::now();
    if (!step()) break;
    ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count());
  }
  t.iterations = static_cast<int>(ms.size());
  if (ms.empty()) return t;
  std::sort(ms.begin(), ms.end());
  t.median_ms = ms[ms.size() / 2];
  t.p99_ms = ms[std::min(ms.size() - 1, static_cast<std::size_t>(0.99 * static_cast<double>(ms.size())))];
  return t;
}

models::FeatureMap random_input(std::mt19937_64& rng, const models::BackboneSpec& backbone) {
  models::FeatureMap m(backbone.input_channels, backbone.input_height, backbone.input_width);
  std::normal_distribution<float> normal(0.0F, 1.0F);
  for (float& v : m.data) v = normal(rng);
  return m;
}

platform::Result<models::ModelFile> quantize_for_bench(const models::ModelFile& fp32, int frames,
                                                       std::mt19937_64& rng) {
  auto reference = models::reference::ReferenceEngine::create(fp32);
  if (!reference) return reference.error();
  models::int8::Calibrator calibrator(fp32.network(), {});
  for (int i = 0; i < frames; ++i) {
    if (auto s = calibrator.add_frame(*reference, random_input(rng, fp32.network().backbone)); !s) return s.error();
  }
  if (fp32.network().head_kind == models::HeadKind::kPoseRegressor) {
    if (auto s = calibrator.add_pairs(*reference); !s) return s.error();
  }
  auto ranges = calibrator.ranges();
  if (!ranges) return ranges.error();
  auto q = models::int8::quantize_model(fp32, *ranges, {"percentile", 99.99, frames, {"random inputs (bench)"}});
  if (!q) return q.error();
  auto bytes = models::serialise_safetensors(q->tensors, models::metadata_to_strings(q->metadata));
  if (!bytes) return bytes.error();
  return models::ModelFile::from_bytes(std::move(*bytes), "int8 model (bench)");
}

platform::Status report_encode(const std::string& title, const std::vector<Timing>& results, int kernel_threads,
                               nlohmann::json header, const std::string& json_path) {
  fmt::print("\n{}\n", title);
  fmt::print("{:<26} {:>8} {:>3} {:>10} {:>10} {:>5} {:>9} {:>9}\n", "subject", "part", "thr", "median ms",
             "p99 ms", "n", "x base", "x floor");
  nlohmann::json j = std::move(header);
  j["results"] = nlohmann::json::array();
  const auto rank = [](const Timing& x) { return x.subject == "int8-onednn" ? 2 : (x.subject.starts_with("int8") ? 1 : 0); };
  for (const Timing& t : results) {
    const Timing* base = nullptr;
    const Timing* floor = nullptr;
    for (const Timing& u : results) {
      if (u.threads != t.threads || u.iterations == 0) continue;
      const bool same_part = u.part == t.part || (u.subject == "onednn-int8-floor" && t.part == "both");
      if (u.subject == "onednn-int8-floor" && same_part) floor = &u;
      if (u.part != t.part || u.subject == "onednn-int8-floor") continue;
      if (base == nullptr || rank(u) > rank(*base) || (rank(u) == rank(*base) && u.median_ms < base->median_ms)) base = &u;
    }
    const std::string x_base = base != nullptr && t.part != "preprocess" ? fmt::format("{:.2f}", t.median_ms / base->median_ms) : "-";
    const std::string x_floor = floor != nullptr && t.part != "preprocess" ? fmt::format("{:.2f}", t.median_ms / floor->median_ms) : "-";
    fmt::print("{:<26} {:>8} {:>3} {:>10.2f} {:>10.2f} {:>5} {:>9} {:>9}\n", t.subject, t.part, t.threads, t.median_ms,
               t.p99_ms, t.iterations, x_base, x_floor);
    j["results"].push_back({{"subject", t.subject}, {"part", t.part}, {"threads", t.threads}, {"detail", t.detail},
                            {"iterations", t.iterations}, {"median_ms", t.median_ms}, {"p99_ms", t.p99_ms},
                            {"base", base != nullptr ? base->subject : ""}, {"ratio_to_base", x_base},
                            {"ratio_to_floor", x_floor}});
  }
  fmt::print("\nkernels:\n");
  for (const Timing& t : results) {
    if (!t.detail.empty() && t.threads == kernel_threads) fmt::print("  {} {}: {}\n", t.subject, t.part, t.detail);
  }
  if (json_path.empty()) return {};
  return platform::write_file_atomically(json_path, j.dump(2) + "\n");
}

}  // namespace retrace::tools::bench
