// Fuzzes the ONNX import (models/onnx/onnx_model.h: import_onnx, a serialised ModelProto as
// `retrace model import-onnx` reads it). Protobuf's own parser is Debian's libprotobuf, built
// without coverage; the coverage comes from the import's reading of the graph, the initializers
// and the Retrace metadata. What is accepted must be a valid network description whose every
// expected tensor (expected_tensors, models/network.h) is present with as many values as its shape
// holds: the model file writer relies on that.
#include <cstddef>
#include <cstdint>
#include <string>

#include "models/network.h"
#include "models/onnx/onnx_model.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace retrace::models;
  const std::string bytes(reinterpret_cast<const char*>(data), size);
  auto model = onnx::import_onnx(bytes, {}, "fuzz.onnx");
  if (!model) return 0;
  if (!validate(model->metadata.network)) __builtin_trap();
  const auto expected = expected_tensors(model->metadata.network);
  if (model->weights.size() != expected.size()) __builtin_trap();
  for (const TensorSpec& t : expected) {
    const auto it = model->weights.find(t.name);
    if (it == model->weights.end()) __builtin_trap();
    std::size_t n = 1;
    for (std::int64_t d : t.shape) n *= static_cast<std::size_t>(d);
    if (it->second.size() != n) __builtin_trap();
  }
  return 0;
}
