// Fuzzes the TF.js layers import (models/tfjs/tfjs_model.h: import_mobilenetv2, docs/pretrained.md).
// It reads a model.json and the weight files it names beside it, so each input is written out as
// two files in a scratch folder of this process: the bytes up to the first NUL are model.json, the
// rest is "w.bin" (the seeds name it in their weightsManifest). The first byte picks the requested
// backbone, MobileNetV2 at width 0.35 with 1 or 2 blocks, small enough to keep the runs fast and
// deep enough to reach both block shapes (block_0 has no expand conv, block_1 has one). An
// accepted import must hold a weight and a bias of the right size for every conv of the backbone.
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <string>

#include <unistd.h>

#include "models/backbone_graph.h"
#include "models/tfjs/tfjs_model.h"

namespace {

// The scratch folder, removed again when the process exits normally (a crash leaves it with the
// input that crashed, which libFuzzer also saves).
struct Scratch {
  std::filesystem::path path =
      std::filesystem::temp_directory_path() / ("retrace_fuzz_tfjs_" + std::to_string(::getpid()));
  Scratch() { std::filesystem::create_directories(path); }
  ~Scratch() {
    std::error_code ignored;
    std::filesystem::remove_all(path, ignored);
  }
};

const std::filesystem::path& folder() {
  static const Scratch scratch;
  return scratch.path;
}

void write(const std::filesystem::path& path, const std::uint8_t* data, std::size_t size) {
  std::FILE* f = std::fopen(path.c_str(), "wb");
  if (f == nullptr) __builtin_trap();
  if (size > 0 && std::fwrite(data, 1, size, f) != size) __builtin_trap();
  std::fclose(f);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace retrace::models;
  if (size < 1) return 0;
  BackboneSpec backbone;
  backbone.family = "mobilenetv2";
  backbone.width_multiplier = 0.35;
  backbone.depth = (data[0] & 1) != 0 ? 2 : 1;
  backbone.padding = StridedPadding::kTfSame;
  ++data;
  --size;
  std::size_t json_size = 0;
  while (json_size < size && data[json_size] != 0) ++json_size;
  const std::size_t rest = json_size < size ? json_size + 1 : size;
  write(folder() / "model.json", data, json_size);
  write(folder() / "w.bin", data + rest, size - rest);
  auto imported = tfjs::import_mobilenetv2((folder() / "model.json").string(), backbone);
  if (!imported) return 0;
  for (const BackboneLayer& l : lower(backbone).layers) {
    if (l.op != LayerOp::kConv) continue;
    const auto w = imported->weights.find(l.name + ".weight");
    const auto b = imported->weights.find(l.name + ".bias");
    if (w == imported->weights.end() || b == imported->weights.end()) __builtin_trap();
    if (w->second.size() != static_cast<std::size_t>(l.out.channels) * static_cast<std::size_t>(l.patch()) ||
        b->second.size() != static_cast<std::size_t>(l.out.channels)) {
      __builtin_trap();
    }
  }
  return 0;
}
