// Post-training quantization (docs/quantization.md): calibrate activation ranges by running the
// fp32 reference over sample frames, then turn an fp32 model into an int8 model file: per-channel
// symmetric I8 weights, I32 biases, and every scale and zero point in the "quantization" metadata.
// Offline code (allocates freely); nothing here throws.
#pragma once

#include <cstddef>
#include <map>
#include <string>
#include <vector>

#include "models/feature_map.h"
#include "models/model_file.h"
#include "models/network.h"
#include "models/quantization.h"
#include "models/reference/reference_engine.h"
#include "platform/result.h"

namespace retrace::models::int8 {

enum class RangeMethod { kMinmax, kPercentile };

struct CalibrationOptions {
  RangeMethod method = RangeMethod::kPercentile;
  // percentile: the range is [P_(100-p), P_p] of the tensor's values over all frames, so a few
  // outliers do not stretch the scale. 100 is the same as minmax.
  double percentile = 99.99;
  // Values kept per tensor and frame for the percentile (an even stride over the tensor), so
  // VGG16's 3.2 M-value conv1 maps cost 256 KB per frame instead of 12.8 MB.
  std::size_t samples_per_frame = std::size_t{1} << 16;
};

struct TensorRange {
  float min = 0.0F;
  float max = 0.0F;
};

// Collects the ranges of the activations required_activations(network) names (every backbone conv
// and residual add output by its graph layer name, the head's), from the fp32 reference's
// intermediates. Not thread-safe.
class Calibrator {
 public:
  Calibrator(NetworkDescription network, CalibrationOptions options);

  // One forward pass of the fp32 reference on `input` (encode, or branch_vector for a regressor).
  platform::Status add_frame(const reference::ReferenceEngine& engine, const FeatureMap& input);
  // Regressor only: the dense layers on a pair of branch vectors (add_frame's own are remembered:
  // call add_pairs() after all frames to pair each with the next).
  platform::Status add_pairs(const reference::ReferenceEngine& engine);
  // The intermediates of one forward pass; add_frame() calls this.
  void observe(const Intermediates& intermediates);

  int frames() const { return frames_; }
  // One range per required activation; fails naming a tensor never observed.
  platform::Result<std::map<std::string, TensorRange>> ranges() const;
  // The mean of each channel (over frames and positions) of every tensor the fp32 reference
  // recorded, and of "netvlad.input": the mean inputs bias correction needs.
  std::map<std::string, std::vector<float>> channel_means() const;

 private:
  struct Stats {
    float min = 0.0F;
    float max = 0.0F;
    bool seen = false;
    std::vector<float> samples;
  };
  void add_values(const std::string& name, std::span<const float> values);
  void add_channel_sums(const std::string& name, const FeatureMap& map);

  struct ChannelSums {
    std::vector<double> sums;
    double positions = 0;  // values per channel added so far
  };

  NetworkDescription network_;
  CalibrationOptions options_;
  std::map<std::string, Stats> stats_;
  std::map<std::string, ChannelSums> channel_sums_;
  std::vector<std::vector<float>> branches_;
  int frames_ = 0;
};

// Activation parameters for a range, after the TFLite spec: the range is widened to contain 0
// (so 0 is exact, for zero padding); post-ReLU tensors (ReLU or ReLU6) are U8 with scale max/255
// and zero point 0, others (residual adds among them) I8 with scale (max - min)/255 and the zero
// point that maps min to -128.
ActivationQuant activation_params(TensorRange range, bool post_relu);

// Per-output-channel symmetric weights: scale[o] = max|w_o| / M (1 for an all-zero channel),
// q = round(w / scale) in [-M, M], M = weight_max(weight_bits): 127 for 8 bits, 63 for 7.
// `weights` is [out, rest] row-major; a depthwise conv's [C, 1, k, k] is one channel per row, so it
// gets per-channel scales as any conv.
struct QuantizedWeights {
  std::vector<std::int8_t> values;
  std::vector<float> scales;
};
QuantizedWeights quantize_weights(std::span<const float> weights, int out_channels, int weight_bits);
// bias[o] / (input_scale * weight_scale[o]), rounded, saturated to int32.
std::vector<std::int32_t> quantize_bias(std::span<const float> bias, float input_scale,
                                        std::span<const float> weight_scales);

struct QuantizedModel {
  ModelMetadata metadata;
  std::vector<TensorData> tensors;  // in expected_tensors() order
};
// Bias correction: rounding a layer's weights changes its output by (W_q - W) x, whose mean over
// the data, (W_q - W) E[x], is a per-channel offset that compounds from layer to layer (MobileNetV2's
// linear project convs, whose outputs are small differences of large sums, amplify it most). With
// the calibrated mean input E[x] of a conv (its input channel means), the NetVLAD assignment or
// the projection (by the fp32 tensor each reads: Calibrator::channel_means()), the bias becomes
// b - (W_q - W) E[x]. The dense layers of fc heads and the pose regressor are left as they are.
// Returns the corrected fp32 bias of every layer it applies to, by bias tensor name.
std::map<std::string, std::vector<float>> corrected_biases(
    const NetworkDescription& network, const std::map<std::string, std::vector<float>>& weights,
    const std::map<std::string, std::vector<float>>& channel_means, int weight_bits);

// The int8 model of fp32 `weights` (by tensor name) with `metadata` (of the fp32 model: network,
// preprocessing, pose scaling and provenance are kept) and calibrated `ranges`. 7 weight bits (the
// default) run exactly on every x86 int8 kernel; 8 only on VNNI CPUs (models/quantization.h).
// With `channel_means`, biases are corrected (above) and calibration.bias_correction says so.
platform::Result<QuantizedModel> quantize_model(
    const ModelMetadata& metadata, const std::map<std::string, std::vector<float>>& weights,
    const std::map<std::string, TensorRange>& ranges, const CalibrationInfo& calibration,
    int weight_bits = kPortableWeightBits,
    const std::map<std::string, std::vector<float>>& channel_means = {});
// The same from a loaded fp32 model file.
platform::Result<QuantizedModel> quantize_model(
    const ModelFile& model, const std::map<std::string, TensorRange>& ranges,
    const CalibrationInfo& calibration, int weight_bits = kPortableWeightBits,
    const std::map<std::string, std::vector<float>>& channel_means = {});

}  // namespace retrace::models::int8
