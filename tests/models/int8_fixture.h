// Shared by the int8 tests: random inputs, an int8 model file made in memory from random weights
// and a calibration set (as `retrace quantize` makes one), and the cosine of two descriptors.
#pragma once

#include <cmath>
#include <random>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "models/int8/quantize.h"
#include "models/model_file.h"
#include "models/random_model.h"
#include "models/reference/reference_engine.h"
#include "tests/models/naive.h"

namespace retrace::models::testing {

inline std::vector<FeatureMap> random_inputs(std::mt19937_64& rng, const NetworkDescription& n, int count) {
  std::vector<FeatureMap> inputs;
  for (int i = 0; i < count; ++i) {
    FeatureMap m = naive::random_map(rng, n.backbone.input_channels, n.backbone.input_height, n.backbone.input_width);
    for (float& v : m.data) v *= 2.0F;  // about the spread of ImageNet-normalised pixels
    inputs.push_back(std::move(m));
  }
  return inputs;
}

// The file `retrace quantize` would write for `q`, loaded back (the loader's checks included).
inline platform::Result<ModelFile> loaded_int8_file(const int8::QuantizedModel& q,
                                                    const std::string& label = "int8.safetensors") {
  auto bytes = serialise_safetensors(q.tensors, metadata_to_strings(q.metadata));
  if (!bytes) return bytes.error();
  return ModelFile::from_bytes(std::move(*bytes), label);
}

struct Quantized {
  reference::ReferenceEngine fp32;
  ModelFile int8;
};

// An int8 model file image of `network` with random weights, calibrated on `calibration` inputs.
inline Quantized make_quantized(const NetworkDescription& network, const std::vector<FeatureMap>& calibration,
                                int8::RangeMethod method = int8::RangeMethod::kMinmax,
                                int weight_bits = kPortableWeightBits) {
  auto weights = random_weights(network, {.seed = 3, .random_biases = true});
  auto fp32 = reference::ReferenceEngine::create(network, weights);
  EXPECT_TRUE(fp32) << fp32.message();
  int8::Calibrator calibrator(network, {.method = method, .percentile = 99.9});
  for (const FeatureMap& input : calibration) EXPECT_TRUE(calibrator.add_frame(*fp32, input));
  EXPECT_TRUE(calibrator.add_pairs(*fp32));
  auto ranges = calibrator.ranges();
  EXPECT_TRUE(ranges) << ranges.message();
  auto q = int8::quantize_model(default_metadata(network), weights, *ranges, {}, weight_bits);
  EXPECT_TRUE(q) << q.message();
  auto file = loaded_int8_file(*q);
  EXPECT_TRUE(file) << file.message();
  return {std::move(*fp32), std::move(*file)};
}

inline double cosine(const std::vector<float>& a, const std::vector<float>& b) {
  double ab = 0, aa = 0, bb = 0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    ab += static_cast<double>(a[i]) * b[i];
    aa += static_cast<double>(a[i]) * a[i];
    bb += static_cast<double>(b[i]) * b[i];
  }
  return ab / std::sqrt(aa * bb);
}

}  // namespace retrace::models::testing
