// Import of pretrained backbone weights from the TensorFlow.js layers format: a model.json
// (Keras topology + weightsManifest) and the binary weight files it names, the form in which npm
// packages ship Keras models. Only Keras' MobileNetV2 is recognised (docs/pretrained.md); its
// batch norms are folded into the convolutions, HWIO kernels become OIHW and depthwise kernels
// [kh, kw, C, 1] become [C, 1, kh, kw], so the result is an fp32 Retrace backbone whose outputs
// equal Keras' own (models/backbone_graph.h names the layers).
#pragma once

#include <map>
#include <string>
#include <vector>

#include "models/network.h"
#include "platform/result.h"

namespace retrace::models::tfjs {

struct ImportedBackbone {
  // Every "backbone.*" tensor the requested backbone needs, in Retrace's layout.
  std::map<std::string, std::vector<float>> weights;
  std::string keras_version;  // from the topology, "" if absent
  int weight_files = 0;       // binary files read
};

// Reads `model_json` (and its weight files, beside it) and returns the weights of `backbone`,
// which must be family mobilenetv2 with tf_same padding (Keras'); its width and input channels
// must match the file's, its depth may be anything up to the file's (blocks after it are not
// read). Weights stored quantized (uint8/uint16 with min and scale, or float16) are dequantized.
// Errors name the file, layer or weight and what was expected.
platform::Result<ImportedBackbone> import_mobilenetv2(const std::string& model_json,
                                                      const BackboneSpec& backbone);

}  // namespace retrace::models::tfjs
