// The Retrace model file: safetensors (https://github.com/huggingface/safetensors format) with the
// network description, preprocessing, pose scaling, quantization and provenance in the header's
// "__metadata__". Layout, metadata keys and tensor names: docs/model-format.md.
//
// Two layers, so each can be tested and fuzzed alone:
//   parse_safetensors()  structure only: header length, JSON, dtypes, shapes, offsets
//                        (in range, contiguous, non-overlapping, covering the data exactly).
//   parse_model()        the above, then the metadata's meaning and the tensors against the
//                        network description (every required tensor, exact shapes, nothing else).
// ModelFile owns the bytes (read from disk into memory, or given) and hands out zero-copy
// views. It is immutable after loading, so any number of threads may read it at once.
//
// Every error names the file, the tensor or metadata field, and what was expected vs found.
// Nothing here throws.
#pragma once

#include <cstddef>
#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "models/network.h"
#include "models/pose_scaling.h"
#include "platform/result.h"

namespace retrace::models {

inline constexpr std::string_view kFormatKey = "retrace_model_format";
inline constexpr std::string_view kFormatVersion = "1";
// Set by files in this container that hold something other than a network (models/orb_vlad/:
// "orb_vlad"); a network model has no such key.
inline constexpr std::string_view kModelKindKey = "retrace_model_kind";
// The int8 parameters' metadata key. Files written before the project spelt it this way have
// "quantisation"; the loader reads either (docs/model-format.md), the writer writes this one.
inline constexpr std::string_view kQuantizationKey = "quantization";
inline constexpr std::string_view kLegacyQuantizationKey = "quantisation";

// The dtypes a Retrace model may hold (safetensors names: "F32", "F16", "I32", "I8", "U8").
enum class DType { kF32, kF16, kI32, kI8, kU8 };
std::string_view to_string(DType dtype);
std::optional<DType> dtype_from_string(std::string_view name);
std::size_t dtype_size(DType dtype);

// One tensor of a safetensors header. [begin, end) are byte offsets into the data section
// (which starts right after the header).
struct TensorEntry {
  std::string name;
  DType dtype = DType::kF32;
  std::vector<std::int64_t> shape;
  std::uint64_t begin = 0;
  std::uint64_t end = 0;

  std::int64_t element_count() const;
};

struct SafetensorsHeader {
  std::vector<TensorEntry> tensors;  // in data order (ascending offsets)
  std::map<std::string, std::string> metadata;
  std::uint64_t data_offset = 0;  // 8 + header length
  std::uint64_t data_size = 0;
};

// Parses the structure of a whole safetensors file held in `file`. Safe on any input: this is the
// fuzzing entry point. `label` names the file in errors.
platform::Result<SafetensorsHeader> parse_safetensors(std::span<const std::byte> file,
                                                      std::string_view label = "<memory>");

// --- Metadata -------------------------------------------------------------------------------

enum class ColourOrder { kRgb, kBgr, kGray };
std::string_view to_string(ColourOrder order);

// How a camera image becomes the network's float CHW input: resize (bilinear, aspect ratio not
// kept) to input_width x input_height, arrange channels in colour_order, multiply 8-bit values by
// pixel_scale, then per network-input channel c: (x - mean[c]) / std[c]. Defaults are
// torchvision's ImageNet normalisation.
struct Preprocessing {
  int input_width = 224;
  int input_height = 224;
  ColourOrder colour_order = ColourOrder::kRgb;
  float pixel_scale = 1.0F / 255.0F;
  std::vector<float> mean{0.485F, 0.456F, 0.406F};
  std::vector<float> std{0.229F, 0.224F, 0.225F};

  bool operator==(const Preprocessing&) const = default;
};
std::string to_json(const Preprocessing& preprocessing);
platform::Result<Preprocessing> preprocessing_from_json(std::string_view json);

// Where a model came from. All fields optional; `extra` keeps any other string fields.
struct Provenance {
  std::string training_data;  // dataset / recordings the weights were trained on
  std::string command_line;   // the command that produced the file
  std::string git_commit;     // of the producing tool
  std::string date;           // ISO 8601, UTC
  std::map<std::string, std::string> extra;

  bool operator==(const Provenance&) const = default;
};

// The "provenance" metadata value (a JSON object of strings), shared with files that hold no
// network (models/orb_vlad/).
std::string provenance_to_json(const Provenance& provenance);
platform::Result<Provenance> provenance_from_json(std::string_view text);

struct ModelMetadata {
  NetworkDescription network;
  Preprocessing preprocessing;
  std::optional<PoseScaling> pose_scaling;  // required for pose regressors, refused otherwise
  // "{}" for an fp32 model; for an int8 model the scales and zero points as JSON
  // (models/quantization.h: to_json / quantization_from_json), checked against the network at load.
  std::string quantization = "{}";
  Provenance provenance;
  // Metadata keys this version does not interpret (e.g. "format": "pt" from torch's writer);
  // kept, and written back, so a round trip loses nothing.
  std::map<std::string, std::string> extra;

  bool is_int8() const { return quantization != "{}"; }
};

// Metadata as the header's string -> string map, and back. The parser checks the format version
// first (a missing or unknown "retrace_model_format" is refused), then every value, and the
// consistency between them (preprocessing size vs backbone input, pose scaling vs head).
std::map<std::string, std::string> metadata_to_strings(const ModelMetadata& metadata);
platform::Result<ModelMetadata> metadata_from_strings(const std::map<std::string, std::string>& strings,
                                                      std::string_view label = "<memory>");

// Checks that `tensors` are exactly the ones `network` requires, with exact shapes, and all F32
// (`require_f32`, an fp32 model) or each of the dtype the int8 layout gives it (int8_dtype() in
// models/quantization.h: I8 weights, I32 biases, F32 centroids).
platform::Status check_tensors(const NetworkDescription& network, const std::vector<TensorEntry>& tensors,
                               bool require_f32, std::string_view label = "<memory>");

struct ParsedModel {
  SafetensorsHeader header;
  ModelMetadata metadata;
};
// parse_safetensors + metadata_from_strings + check_tensors over a whole file image.
platform::Result<ParsedModel> parse_model(std::span<const std::byte> file,
                                          std::string_view label = "<memory>");

// --- Reading --------------------------------------------------------------------------------

class ModelFile {
 public:
  // Memory-maps `path` read-only and parses it; the mapping lives as long as the ModelFile.
  static platform::Result<ModelFile> open(const std::string& path);
  // Takes ownership of a file image already in memory.
  static platform::Result<ModelFile> from_bytes(std::vector<std::byte> bytes, std::string label = "<memory>");

  ModelFile(ModelFile&&) noexcept;
  ModelFile& operator=(ModelFile&&) noexcept;
  ~ModelFile();

  const std::string& label() const { return label_; }
  const ModelMetadata& metadata() const { return parsed_.metadata; }
  const NetworkDescription& network() const { return parsed_.metadata.network; }
  const std::vector<TensorEntry>& tensors() const { return parsed_.header.tensors; }
  const std::map<std::string, std::string>& raw_metadata() const { return parsed_.header.metadata; }

  const TensorEntry* find(std::string_view name) const;
  // The tensor's bytes, pointing into the file image (valid while this object lives). Not
  // necessarily aligned for its dtype: safetensors only aligns the data section start.
  std::span<const std::byte> data(const TensorEntry& entry) const;
  // An F32 tensor copied into floats; the error names the tensor if absent or not F32.
  platform::Result<std::vector<float>> read_f32(std::string_view name) const;
  // I8 / I32 tensors of an int8 model, copied out likewise.
  platform::Result<std::vector<std::int8_t>> read_i8(std::string_view name) const;
  platform::Result<std::vector<std::int32_t>> read_i32(std::string_view name) const;

 private:
  struct Storage;
  ModelFile(std::unique_ptr<Storage> storage, ParsedModel parsed, std::string label);

  std::unique_ptr<Storage> storage_;
  ParsedModel parsed_;
  std::string label_;
};

// --- Writing --------------------------------------------------------------------------------

// A tensor to write. `bytes` are little-endian, row-major (C order) for `shape`.
struct TensorData {
  std::string name;
  DType dtype = DType::kF32;
  std::vector<std::int64_t> shape;
  std::vector<std::byte> bytes;

  static TensorData from_f32(std::string name, std::vector<std::int64_t> shape,
                             std::span<const float> values);
};

// A safetensors image: tensors stored in the given order, header padded with spaces so the data
// section starts 8-byte aligned (what the reference writer does). Fails on duplicate or empty
// names, reserved names, and byte counts that do not match the shape.
platform::Result<std::vector<std::byte>> serialise_safetensors(
    const std::vector<TensorData>& tensors, const std::map<std::string, std::string>& metadata);

// Checks `tensors` against metadata.network (the same checks the loader applies), then writes
// `path` through a temporary file and a rename, so a reader never sees half a model.
platform::Status write_model_file(const std::string& path, const ModelMetadata& metadata,
                                  const std::vector<TensorData>& tensors);

// The whole file, for containers small enough to read rather than map.
platform::Result<std::vector<std::byte>> read_file_bytes(const std::string& path);

// platform::write_file_atomically (platform/file_io.h), for the models' writers.
platform::Status write_file_atomically(const std::string& path, std::span<const std::byte> bytes);

}  // namespace retrace::models
