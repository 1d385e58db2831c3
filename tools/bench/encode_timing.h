// What `retrace bench encode` and `retrace-bench-torch` share, so both print the same table: one
// timed subject, the timing loop, the seeded random input, the int8 model the int8 engines run
// (the fp32 weights quantized by the library) and the report with its ratios. Torch-free.
#pragma once

#include <functional>
#include <random>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "models/feature_map.h"
#include "models/model_file.h"
#include "models/network.h"
#include "platform/result.h"

namespace retrace::tools::bench {

struct Timing {
  std::string subject;
  std::string part;  // encode, branch, both, preprocess
  std::string detail;
  int threads = 0;
  int iterations = 0;
  double median_ms = 0.0;
  double p99_ms = 0.0;
};

// `warmup` untimed calls of `step`, then up to `iterations` timed ones (stopping at the first
// that returns false); median and p99 of those.
Timing measure(const std::function<bool()>& step, int warmup, int iterations);

// Standard-normal values, about the spread of preprocessed pixels.
models::FeatureMap random_input(std::mt19937_64& rng, const models::BackboneSpec& backbone);

// `fp32` quantized by the library (percentile 99.99), calibrated on `frames` random inputs.
platform::Result<models::ModelFile> quantize_for_bench(const models::ModelFile& fp32, int frames,
                                                       std::mt19937_64& rng);

// Prints `title` and the table: median, p99, n, and per thread count and part the ratio to
// int8-onednn (else the fastest int8 engine, else the fastest subject) and to the
// onednn-int8-floor; then the kernels of the subjects at `kernel_threads`. Writes `header` plus
// the results to `json_path` unless it is empty.
platform::Status report_encode(const std::string& title, const std::vector<Timing>& results, int kernel_threads,
                               nlohmann::json header, const std::string& json_path);

}  // namespace retrace::tools::bench
