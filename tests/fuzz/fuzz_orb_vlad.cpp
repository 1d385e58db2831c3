// Fuzzes the ORB-VLAD model file (OrbVladModel::parse: the safetensors container of
// models/model_file.h, then its kind, options and vocabulary; docs/model-format.md). An accepted
// model must have options in their documented ranges and a vocabulary of exactly clusters x 256
// finite values, the tensor's bytes as they lie in the file.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <span>

#include "models/orb_vlad/orb_vlad.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace retrace::models;
  const std::span<const std::byte> bytes(reinterpret_cast<const std::byte*>(data), size);
  auto model = orb_vlad::OrbVladModel::parse(bytes, "fuzz");
  if (!model) return 0;
  const auto& o = model->options();
  if (o.clusters < 1 || o.max_features < 1 || o.image_width < 0 || !(o.power > 0.0F && o.power <= 1.0F)) {
    __builtin_trap();
  }
  const auto vocabulary = model->vocabulary();
  if (vocabulary.size() != static_cast<std::size_t>(o.clusters) * orb_vlad::kDescriptorBits) __builtin_trap();
  for (float v : vocabulary) {
    if (!std::isfinite(v)) __builtin_trap();
  }
  // The vocabulary is the one tensor's bytes; find them in the input.
  auto header = parse_safetensors(bytes, "fuzz");
  if (!header || header->tensors.size() != 1) __builtin_trap();
  const auto& t = header->tensors[0];
  if (t.end - t.begin != vocabulary.size_bytes() ||
      std::memcmp(data + header->data_offset + t.begin, vocabulary.data(), vocabulary.size_bytes()) != 0) {
    __builtin_trap();
  }
  return 0;
}
