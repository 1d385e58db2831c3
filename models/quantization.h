// The int8 layout of a model file: which tensors are quantized and how, and the "quantization"
// metadata JSON that holds every scale and zero point. The scheme is docs/quantization.md (after
// the TFLite integer spec); this file is only its data structure, JSON form and checks, so the
// model file loader can refuse a broken int8 file without knowing the engines.
//
//   weights      I8, symmetric (zero point 0), one scale per output channel; values in
//                [-127, 127] with 8 weight bits, [-63, 63] with 7 (see weight_bits below)
//   biases       I32 with scale s_in * s_w[o] (implied, not stored)
//   centroids    F32 (NetVLAD aggregation runs in fp32)
//   activations  per tensor: U8 with zero point 0 after a ReLU, otherwise I8 asymmetric
//
// Nothing here throws.
#pragma once

#include <cstdint>
#include <map>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "models/network.h"
#include "platform/result.h"

namespace retrace::models {

enum class DType;  // model_file.h

inline constexpr std::string_view kQuantizationScheme = "int8-per-channel-v1";

// real = scale * (q - zero_point). U8 tensors have zero_point 0 and q in [0, 255]; I8 tensors
// q in [-128, 127].
struct ActivationQuant {
  bool is_unsigned = false;  // U8 (post-ReLU) or I8
  float scale = 1.0F;
  int zero_point = 0;

  int qmin() const { return is_unsigned ? 0 : -128; }
  int qmax() const { return is_unsigned ? 255 : 127; }
  bool operator==(const ActivationQuant&) const = default;
};

// How the activation ranges were found; recorded for provenance, not needed to run the model.
struct CalibrationInfo {
  std::string method = "minmax";  // "minmax" or "percentile"
  double percentile = 100.0;
  int frames = 0;
  std::vector<std::string> sources;  // the calibration recordings
  // Whether each layer's bias absorbs the mean error its quantized weights make on its calibrated
  // mean input (models/int8/quantize.h, docs/quantization.md "Bias correction").
  bool bias_correction = false;

  bool operator==(const CalibrationInfo&) const = default;
};

// Weight bits: 8 uses the whole I8 range. 7 keeps every u8 x s8 pair sum inside int16
// (2 * 255 * 63 < 32767), which is what lets int8 kernels without VNNI (AVX2, AVX-512 before VNNI:
// vpmaddubsw saturates to int16) compute exactly what the reference computes; a VNNI CPU runs either.
inline constexpr int kPortableWeightBits = 7;
inline constexpr int weight_max(int weight_bits) { return (1 << (weight_bits - 1)) - 1; }

struct QuantizationParams {
  int weight_bits = 8;  // 7 or 8; files written before the field existed have 8
  std::map<std::string, ActivationQuant> activations;    // by activation name (below)
  std::map<std::string, std::vector<float>> weights;     // weight tensor name -> per-channel scales
  CalibrationInfo calibration;

  bool operator==(const QuantizationParams&) const = default;
};

// An activation tensor the int8 network quantizes, named as the fp32 reference's intermediates
// ("input", "backbone.conv1_1", ..., "netvlad.input", "netvlad.vlad", "fc.fc1", "regressor.fc1").
// Pooled tensors keep the scale of their input and have no entry of their own; the last layer of
// a head is dequantized straight from its int32 accumulators and has none either.
struct ActivationSpec {
  std::string name;
  bool post_relu = false;  // then the tensor must be U8 with zero point 0
};
std::vector<ActivationSpec> required_activations(const NetworkDescription& network);

// One layer computed in int8: its weight and bias tensors, the activation it reads (whose scale
// makes the bias scale s_in * s_w) and the one it writes ("" for the dequantized last layer).
struct QuantizedLayer {
  std::string weight;
  std::string bias;
  std::string input;
  std::string output;
  int out_channels = 0;
};
std::vector<QuantizedLayer> quantized_layers(const NetworkDescription& network);

// The dtype each tensor of expected_tensors() has in an int8 model file.
DType int8_dtype(std::string_view tensor_name);

// Every activation and weight the network needs is present with sane values (finite positive
// scales, the right number of channel scales, zero points in range, post-ReLU tensors U8 with
// zero point 0) and nothing else; the error names the tensor and what was expected.
platform::Status validate(const QuantizationParams& params, const NetworkDescription& network);

// Every stored weight of `tensor` lies in [-weight_max, weight_max]: a file whose values exceed its
// declared weight bits would saturate on the kernels that rely on them, so both int8 engines check.
platform::Status check_weight_range(std::string_view tensor, std::span<const std::int8_t> values,
                                    int weight_bits);

std::string to_json(const QuantizationParams& params);
// Strict (unknown fields refused), then validate() against `network`.
platform::Result<QuantizationParams> quantization_from_json(std::string_view json,
                                                            const NetworkDescription& network);

}  // namespace retrace::models
