// libFuzzer target for the model file loader: any byte string is given to the structural
// safetensors parser and to the full model parse (metadata, network description, tensor checks).
// Both must return an error or a result, never crash, hang or read out of bounds. When the
// structure parses, the tensor views it reports must lie inside the input.
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <span>

#include "models/model_file.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::span<const std::byte> bytes(reinterpret_cast<const std::byte*>(data), size);
  auto header = retrace::models::parse_safetensors(bytes, "fuzz");
  if (header) {
    for (const auto& t : header->tensors) {
      if (header->data_offset + t.end > size) std::abort();  // a view past the input would be a bug
    }
  }
  auto model = retrace::models::parse_model(bytes, "fuzz");
  if (model) {
    // Round-trip what was accepted: the metadata writer must produce what its parser accepts.
    const auto strings = retrace::models::metadata_to_strings(model->metadata);
    if (!retrace::models::metadata_from_strings(strings, "fuzz")) std::abort();
  }
  return 0;
}
