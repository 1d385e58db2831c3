// The int8 reference engine: runs an int8 model file (models/quantization.h, written by
// `retrace quantize`) in portable C++. It defines the int8 results, as the fp32 reference defines
// the fp32 ones: it walks the backbone graph (models/backbone_graph.h); every convolution and dense
// layer accumulates exactly in int32 and is requantized with gemmlowp's fixed-point rounding, and
// a residual add is add_quantized() (models/int8/fixed_point.h); only NetVLAD's normalisations,
// softmax and aggregation, and the dequantization of a head's last layer, are fp32
// (docs/quantization.md). Faster int8 engines must match it within 1 LSB per quantized element.
//
// Like the fp32 reference it allocates per call and is single-threaded: for tests, calibration
// checks and offline tools. Thread safety: immutable after create(); the const methods may be
// called from several threads at once (the InferenceEngine overrides too: they hold no scratch).
#pragma once

#include <array>
#include <cstdint>
#include <map>
#include <span>
#include <string>
#include <vector>

#include "models/backbone_graph.h"
#include "models/engine.h"
#include "models/feature_map.h"
#include "models/int8/fixed_point.h"
#include "models/model_file.h"
#include "models/network.h"
#include "models/quantization.h"
#include "platform/result.h"

namespace retrace::models::int8 {

// A quantized activation: real value = q.scale * (data[i] - q.zero_point), CHW order.
struct QTensor {
  int channels = 0;
  int height = 0;
  int width = 0;
  ActivationQuant q;
  std::vector<std::int32_t> data;
};
// Quantized intermediates by the fp32 reference's names, for parity tests of faster engines.
using QIntermediates = std::map<std::string, QTensor>;

FeatureMap dequantize(const QTensor& t);
QTensor quantize(const FeatureMap& m, const ActivationQuant& q);
QTensor quantize_vector(std::span<const float> v, const ActivationQuant& q);

// round(sum(q - zp) / n) + zp, ties away from zero, clamped: the int8 global average of one
// channel of n values (the scale is kept). A template so engines average their own buffers.
template <typename T>
int mean_quantized(const T* values, std::int64_t n, const ActivationQuant& q) {
  std::int64_t sum = 0;
  for (std::int64_t i = 0; i < n; ++i) sum += static_cast<std::int64_t>(values[i]) - q.zero_point;
  const std::int64_t mean = sum >= 0 ? (sum + n / 2) / n : -((-sum + n / 2) / n);
  const auto v = static_cast<int>(mean) + q.zero_point;
  return v < q.qmin() ? q.qmin() : (v > q.qmax() ? q.qmax() : v);
}

// The debug hook every int8 engine implements: the same results as encode() / branch_vector() /
// regress(), and every int8 intermediate by the reference's names: "input", each backbone layer's
// output under its graph layer name ("backbone.conv1_1", "backbone.pool1", ...,
// "backbone.block_2_add", ...), "netvlad.input", "netvlad.vlad", "fc.fc1", "regressor.input",
// "regressor.fc1", ..., so parity tests compare engines tensor by tensor. Slow: for tests.
class Int8Traced {
 public:
  virtual ~Int8Traced() = default;
  virtual platform::Result<std::vector<float>> encode_traced(const FeatureMap& input,
                                                             QIntermediates& out) = 0;
  virtual platform::Result<std::vector<float>> branch_vector_traced(const FeatureMap& input,
                                                                    QIntermediates& out) = 0;
  virtual platform::Result<std::array<float, 7>> regress_traced(const std::vector<float>& branch_a,
                                                                const std::vector<float>& branch_b,
                                                                QIntermediates& out) = 0;
};

class Int8ReferenceEngine final : public InferenceEngine, public Int8Traced {
 public:
  // Reads the I8 / I32 / F32 tensors and the quantization metadata of an int8 model file (which
  // the loader already checked) and precomputes every layer's fixed-point multipliers.
  static platform::Result<Int8ReferenceEngine> create(const ModelFile& model);

  const NetworkDescription& network() const override { return network_; }
  std::string describe() const override { return "int8-reference (portable C++, gemmlowp rounding)"; }

  // As the fp32 reference's methods; `intermediates` receives the dequantized tensors under the
  // same names, `quantized` the int8 tensors themselves. With `feed`, each int8 tensor is recorded
  // and then replaced by feed's tensor of that name, if any, before the run continues: given a
  // faster engine's intermediates, every recorded tensor is then the reference's layer applied to
  // the faster engine's input of that layer, so parity tests bound each layer's own rounding
  // instead of differences compounded through the network.
  platform::Result<std::vector<float>> encode(const FeatureMap& input) override {
    return encode(input, nullptr);
  }
  platform::Result<std::vector<float>> encode(const FeatureMap& input, Intermediates* intermediates,
                                              QIntermediates* quantized = nullptr,
                                              const QIntermediates* feed = nullptr) const;
  // The branch vector is dequantized (each value is exactly scale * (q - zero_point)), so regress()
  // re-quantizes it losslessly.
  platform::Result<std::vector<float>> branch_vector(const FeatureMap& input) override {
    return branch_vector(input, nullptr);
  }
  platform::Result<std::vector<float>> branch_vector(const FeatureMap& input, Intermediates* intermediates,
                                                     QIntermediates* quantized = nullptr,
                                                     const QIntermediates* feed = nullptr) const;
  platform::Result<std::array<float, 7>> regress(const std::vector<float>& branch_a,
                                                 const std::vector<float>& branch_b) override {
    return regress(branch_a, branch_b, nullptr);
  }
  platform::Result<std::array<float, 7>> regress(const std::vector<float>& branch_a,
                                                 const std::vector<float>& branch_b,
                                                 Intermediates* intermediates,
                                                 QIntermediates* quantized = nullptr,
                                                 const QIntermediates* feed = nullptr) const;

  platform::Result<std::vector<float>> encode_traced(const FeatureMap& input, QIntermediates& out) override {
    return encode(input, nullptr, &out);
  }
  platform::Result<std::vector<float>> branch_vector_traced(const FeatureMap& input,
                                                            QIntermediates& out) override {
    return branch_vector(input, nullptr, &out);
  }
  platform::Result<std::array<float, 7>> regress_traced(const std::vector<float>& branch_a,
                                                        const std::vector<float>& branch_b,
                                                        QIntermediates& out) override {
    return regress(branch_a, branch_b, nullptr, &out);
  }

  // One conv or dense layer ready to run: int32 weights (for the exact int32 product), biases,
  // the fixed-point multipliers of each output channel. A backbone conv's geometry and activation
  // are its layer's in the backbone graph (models/backbone_graph.h); the defaults are VGG's 3x3
  // stride-1 "same" conv. Dense layers (head layers, the NetVLAD assignment, the projection) have
  // kernel 1, stride 1, no padding and one group, which engines ignore.
  struct Layer {
    std::string name;
    int out = 0;
    // Inputs per output value, the patch: in.channels / groups * kernel * kernel for a conv (C*9
    // for VGG's 3x3, 9 for a depthwise 3x3, C for a 1x1), input features for a dense layer.
    int in = 0;
    std::vector<std::int32_t> weight;  // [out, in], row-major (OIHW flattened for convs)
    std::vector<std::int32_t> bias;
    std::vector<float> weight_scales;
    ActivationQuant input;
    bool requantized = true;  // false: the last layer, dequantized from int32 to fp32
    ActivationQuant output;
    // relu and relu6 fused into the requantization (requantize() below), leaky ReLU by
    // negative_multiplier; a backbone conv's comes from its graph layer.
    Activation activation = Activation::kNone;
    float negative_slope = 0.0F;
    std::vector<QuantizedMultiplier> multiplier;           // per output channel
    std::vector<QuantizedMultiplier> negative_multiplier;  // leaky ReLU: multiplier * slope
    int kernel = 3;
    int stride = 1;
    Padding pad{1, 1, 1, 1};  // zero padding per side, possibly asymmetric (TensorFlow's "same")
    // Output channel o reads input channels [g * in.channels / groups, (g + 1) * ...) with
    // g = o / (out / groups); groups == input channels == out is a depthwise conv.
    int groups = 1;
  };

 private:
  // Where a run records its tensors and which it continues from (see encode()).
  struct Trace {
    Intermediates* fp = nullptr;
    QIntermediates* q = nullptr;
    const QIntermediates* feed = nullptr;
    void take(const std::string& name, QTensor& t) const;
  };

  Int8ReferenceEngine(NetworkDescription network, std::map<std::string, Layer> layers,
                      std::map<std::string, AddRequantization> adds, QuantizationParams params,
                      std::vector<float> centroids);
  platform::Result<QTensor> run_backbone(const FeatureMap& input, const Trace& trace) const;
  std::vector<float> run_dense(QTensor x, std::string_view prefix, const std::vector<DenseLayer>& layers,
                               const Trace& trace) const;
  const Layer& layer(const std::string& name) const { return layers_.at(name); }

  NetworkDescription network_;
  BackboneGraph graph_;                            // lower(network_.backbone), what run_backbone walks
  std::map<std::string, Layer> layers_;            // by weight tensor name without ".weight"
  std::map<std::string, AddRequantization> adds_;  // by add layer name
  QuantizationParams params_;
  std::vector<float> centroids_;  // NetVLAD only, [K, D]
};

// What every int8 engine derives from a model file before touching weights: the validated
// quantization metadata and each layer's constants (Layer without weight and bias), by layer name.
// The one place an int8 file is refused for a missing or bad scale (the message names the tensor).
struct Int8LayerPlan {
  QuantizationParams params;
  std::map<std::string, Int8ReferenceEngine::Layer> layers;
  // Every residual add of the backbone graph by its layer name ("backbone.block_2_add"):
  // add_requantization() (fixed_point.h) of the activations of quantized_source(add.input) and
  // quantized_source(add.residual) and of the add's own activation (I8); every element is then
  // add_quantized(q_input, q_residual, adds.at(name)). Empty for VGG.
  std::map<std::string, AddRequantization> adds;
};
platform::Result<Int8LayerPlan> plan_int8_layers(const ModelFile& model);

// An int32 accumulator of output channel o -> the output's quantized value, activation fused, with
// gemmlowp rounding: ReLU clamps below at max(qmin, zp), ReLU6 also above at
// min(qmax, zp + round(6 / scale)); and the dequantized value of a last layer's accumulator.
int requantize(std::int32_t acc, const Int8ReferenceEngine::Layer& layer, int o);
float dequantize_accumulator(std::int32_t acc, const Int8ReferenceEngine::Layer& layer, int o);

}  // namespace retrace::models::int8
