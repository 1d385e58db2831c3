// What quantization costs, measured on a held-out recording with ground truth (`retrace quantize
// ... --eval RECORDING`, docs/quantization.md "Measuring"): the fp32 model on the fp32 reference
// and its int8 model on the int8 engine ("auto"), on the same frames.
//   place networks: cosine between the two descriptors of each frame (mean and minimum), and
//                   recall@1 of each by direction (tools/eval/place_eval.h, same-recording mode)
//   pose regressor: mean translation / rotation error against ground truth of consecutive
//                   sample pairs for both, their relative increase, and the mean absolute
//                   difference of the 7 scaled outputs
//   both:           per layer, the cosine between the fp32 reference's tensor and the int8
//                   reference engine's dequantized one on the first few samples, in network
//                   order, so a low descriptor cosine can be traced to the layer that loses it
#pragma once

#include <string>
#include <vector>

#include <nlohmann/json_fwd.hpp>

#include "drivers/recording/recording.h"
#include "models/model_file.h"
#include "platform/result.h"
#include "tools/eval/place_eval.h"

namespace retrace::tools::quantize {

struct QuantReportOptions {
  eval::PlaceEvalOptions place;  // sampling (`every`) and ground-truth positives
  int pose_pair_gap = 1;         // a pose pair is sample i and sample i + gap
  int layer_samples = 4;         // samples for the per-layer cosines (0: none)
};

struct LayerFidelity {
  std::string name;  // the activation's name (models/quantization.h required_activations)
  double mean_cosine = 0;
  double min_cosine = 0;
};

struct QuantReport {
  std::string recording;
  std::string fp32_engine;
  std::string int8_engine;
  bool pose = false;
  int samples = 0;
  // place
  double mean_cosine = 0;
  double min_cosine = 0;
  std::vector<eval::CaseMetrics> fp32_cases;
  std::vector<eval::CaseMetrics> int8_cases;
  // pose
  int pairs = 0;
  double fp32_translation_m = 0;
  double int8_translation_m = 0;
  double fp32_rotation_deg = 0;
  double int8_rotation_deg = 0;
  double mean_abs_output_difference = 0;
  // both
  std::vector<LayerFidelity> layers;
};

platform::Result<QuantReport> compare_fp32_int8(const models::ModelFile& fp32, const models::ModelFile& int8,
                                                const drivers::recording::Recording& recording,
                                                const QuantReportOptions& options);

// A few lines for the terminal, and the JSON `--report` writes.
std::string format_report(const QuantReport& report);
nlohmann::json report_json(const QuantReport& report);

}  // namespace retrace::tools::quantize
