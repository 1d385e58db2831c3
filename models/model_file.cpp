#include "models/model_file.h"

#include <algorithm>
#include <bit>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <set>

#include <fmt/format.h>
#include <fmt/ranges.h>
#include <nlohmann/json.hpp>

#include "models/json_util.h"
#include "models/quantization.h"
#include "platform/file_io.h"

// Tensors are stored little-endian and copied without byte swapping.
static_assert(std::endian::native == std::endian::little, "model files are read on little-endian hosts only");

namespace retrace::models {

namespace {

using nlohmann::json;
using platform::make_error;

constexpr std::string_view kMetadataKey = "__metadata__";
// safetensors' own limit: a header larger than this is certainly not a model header.
constexpr std::uint64_t kMaxHeaderBytes = 100ULL << 20;
constexpr std::size_t kMaxRank = 8;
// Element counts beyond this are refused before multiplying by the dtype size (no overflow).
constexpr std::int64_t kMaxElements = std::int64_t{1} << 48;

std::string shape_string(const std::vector<std::int64_t>& shape) {
  return fmt::format("[{}]", fmt::join(shape, ", "));
}

std::uint64_t read_le64(const std::byte* p) {
  std::uint64_t v = 0;
  for (int i = 7; i >= 0; --i) v = (v << 8) | std::to_integer<std::uint64_t>(p[i]);
  return v;
}

platform::Result<TensorEntry> parse_entry(const std::string& name, const json& value, std::uint64_t data_size,
                                          std::string_view label) {
  const std::string where = fmt::format("{}: tensor \"{}\"", label, name);
  if (!value.is_object())
    return make_error("{}: expected an object with dtype, shape and data_offsets", where);
  for (const auto& item : value.items()) {
    if (item.key() != "dtype" && item.key() != "shape" && item.key() != "data_offsets") {
      return make_error("{}: unknown field \"{}\" (expected dtype, shape, data_offsets)", where, item.key());
    }
  }
  TensorEntry entry;
  entry.name = name;

  const auto dtype_it = value.find("dtype");
  if (dtype_it == value.end() || !dtype_it->is_string())
    return make_error("{}: dtype missing or not a string", where);
  const auto dtype = dtype_from_string(dtype_it->get_ref<const std::string&>());
  if (!dtype) {
    return make_error("{}: unknown dtype \"{}\" (expected F32, F16, I32, I8 or U8)", where,
                      dtype_it->get_ref<const std::string&>());
  }
  entry.dtype = *dtype;

  const auto shape_it = value.find("shape");
  if (shape_it == value.end() || !shape_it->is_array())
    return make_error("{}: shape missing or not an array", where);
  if (shape_it->size() > kMaxRank) {
    return make_error("{}: shape has {} dimensions, at most {} expected", where, shape_it->size(), kMaxRank);
  }
  std::int64_t elements = 1;
  for (const json& dim : *shape_it) {
    if (!dim.is_number_unsigned() || dim.get<std::uint64_t>() > static_cast<std::uint64_t>(kMaxElements)) {
      return make_error("{}: shape {} has a dimension that is not a non-negative integer below 2^48", where,
                        detail::dump_json(*shape_it));
    }
    const auto d = static_cast<std::int64_t>(dim.get<std::uint64_t>());
    entry.shape.push_back(d);
    // Checked before multiplying so the product never overflows.
    if (d != 0 && elements > kMaxElements / d) {
      return make_error("{}: shape {} has more than 2^48 elements", where, detail::dump_json(*shape_it));
    }
    elements *= d;
  }

  const auto off_it = value.find("data_offsets");
  if (off_it == value.end() || !off_it->is_array() || off_it->size() != 2 ||
      !(*off_it)[0].is_number_unsigned() || !(*off_it)[1].is_number_unsigned()) {
    return make_error("{}: data_offsets must be [begin, end] with non-negative integers", where);
  }
  entry.begin = (*off_it)[0].get<std::uint64_t>();
  entry.end = (*off_it)[1].get<std::uint64_t>();
  if (entry.begin > entry.end) {
    return make_error("{}: data_offsets [{}, {}) end before they begin", where, entry.begin, entry.end);
  }
  if (entry.end > data_size) {
    return make_error(
        "{}: data_offsets [{}, {}) run past the end of the data section ({} bytes): file truncated?", where,
        entry.begin, entry.end, data_size);
  }
  const std::uint64_t expected_bytes = static_cast<std::uint64_t>(elements) * dtype_size(entry.dtype);
  if (entry.end - entry.begin != expected_bytes) {
    return make_error("{}: {} {} needs {} bytes, data_offsets [{}, {}) hold {}", where,
                      to_string(entry.dtype), shape_string(entry.shape), expected_bytes, entry.begin,
                      entry.end, entry.end - entry.begin);
  }
  return entry;
}

bool is_pose(const NetworkDescription& network) { return network.head_kind == HeadKind::kPoseRegressor; }

}  // namespace

// --- DType ----------------------------------------------------------------------------------

std::string_view to_string(DType dtype) {
  switch (dtype) {
    case DType::kF32:
      return "F32";
    case DType::kF16:
      return "F16";
    case DType::kI32:
      return "I32";
    case DType::kI8:
      return "I8";
    case DType::kU8:
      return "U8";
  }
  return "?";
}

std::optional<DType> dtype_from_string(std::string_view name) {
  if (name == "F32") return DType::kF32;
  if (name == "F16") return DType::kF16;
  if (name == "I32") return DType::kI32;
  if (name == "I8") return DType::kI8;
  if (name == "U8") return DType::kU8;
  return std::nullopt;
}

std::size_t dtype_size(DType dtype) {
  switch (dtype) {
    case DType::kF32:
    case DType::kI32:
      return 4;
    case DType::kF16:
      return 2;
    case DType::kI8:
    case DType::kU8:
      return 1;
  }
  return 1;
}

std::int64_t TensorEntry::element_count() const {
  std::int64_t n = 1;
  for (const std::int64_t d : shape) n *= d;
  return n;
}

// --- Structure ------------------------------------------------------------------------------

platform::Result<SafetensorsHeader> parse_safetensors(std::span<const std::byte> file,
                                                      std::string_view label) {
  if (file.size() < 8) {
    return make_error("{}: {} bytes, shorter than the 8-byte header length", label, file.size());
  }
  const std::uint64_t header_length = read_le64(file.data());
  const std::uint64_t available = file.size() - 8;
  if (header_length < 2 || header_length > kMaxHeaderBytes || header_length > available) {
    return make_error(
        "{}: header length {} is not sane (file has {} bytes after the length field, limit {}): "
        "not a safetensors file, or truncated",
        label, header_length, available, kMaxHeaderBytes);
  }
  const std::string_view text(reinterpret_cast<const char*>(file.data() + 8), header_length);
  if (text.front() != '{') {
    return make_error("{}: header does not start with '{{' (found byte 0x{:02x})", label,
                      static_cast<unsigned>(static_cast<unsigned char>(text.front())));
  }
  // Depth 3 is all a safetensors header needs: {name: {shape: [..]}}.
  auto root = detail::parse_json(text, 3, fmt::format("{}: header", label));
  if (!root) return root.error();
  if (!root->is_object()) return make_error("{}: header is not a JSON object", label);

  SafetensorsHeader header;
  header.data_offset = 8 + header_length;
  header.data_size = available - header_length;
  for (const auto& item : root->items()) {
    if (item.key() == kMetadataKey) {
      if (!item.value().is_object()) return make_error("{}: __metadata__ is not an object", label);
      for (const auto& m : item.value().items()) {
        if (!m.value().is_string()) {
          return make_error(
              "{}: __metadata__ \"{}\": expected a string value (safetensors metadata is string to "
              "string)",
              label, m.key());
        }
        header.metadata.emplace(m.key(), m.value().get<std::string>());
      }
      continue;
    }
    if (item.key().empty()) return make_error("{}: a tensor has an empty name", label);
    auto entry = parse_entry(item.key(), item.value(), header.data_size, label);
    if (!entry) return entry.error();
    header.tensors.push_back(std::move(*entry));
  }

  // The data section must be exactly tiled by the tensors: no overlap (two names aliasing bytes),
  // no gaps and no trailing bytes (unaccounted data means the header and data disagree).
  std::sort(header.tensors.begin(), header.tensors.end(), [](const TensorEntry& a, const TensorEntry& b) {
    return a.begin != b.begin ? a.begin < b.begin : a.end < b.end;
  });
  std::uint64_t cursor = 0;
  const TensorEntry* previous = nullptr;
  for (const TensorEntry& t : header.tensors) {
    if (t.begin < cursor) {
      return make_error("{}: tensor \"{}\" data_offsets [{}, {}) overlap tensor \"{}\" [{}, {})", label,
                        t.name, t.begin, t.end, previous->name, previous->begin, previous->end);
    }
    if (t.begin > cursor) {
      return make_error(
          "{}: tensor \"{}\" starts at byte {} of the data section, expected {} (contiguous after {})", label,
          t.name, t.begin, cursor, previous != nullptr ? "\"" + previous->name + "\"" : "the start");
    }
    cursor = t.end;
    previous = &t;
  }
  if (cursor != header.data_size) {
    return make_error("{}: the tensors cover {} bytes but the data section has {} (trailing bytes)", label,
                      cursor, header.data_size);
  }
  return header;
}

// --- Preprocessing / provenance JSON ---------------------------------------------------------

std::string_view to_string(ColourOrder order) {
  switch (order) {
    case ColourOrder::kRgb:
      return "RGB";
    case ColourOrder::kBgr:
      return "BGR";
    case ColourOrder::kGray:
      return "GRAY";
  }
  return "?";
}

std::string to_json(const Preprocessing& p) {
  json j = {{"input_width", p.input_width},
            {"input_height", p.input_height},
            {"colour_order", std::string(to_string(p.colour_order))},
            {"resize", "bilinear"},
            {"pixel_scale", detail::float_for_json(p.pixel_scale)},
            {"mean", json::array()},
            {"std", json::array()}};
  for (const float v : p.mean) j["mean"].push_back(detail::float_for_json(v));
  for (const float v : p.std) j["std"].push_back(detail::float_for_json(v));
  return detail::dump_json(j);
}

platform::Result<Preprocessing> preprocessing_from_json(std::string_view text) {
  auto parsed = detail::parse_json(text, 2, "preprocessing");
  if (!parsed) return parsed.error();
  detail::FieldReader r(*parsed, "preprocessing");
  r.allow_only({"input_width", "input_height", "colour_order", "resize", "pixel_scale", "mean", "std"});
  Preprocessing p;
  p.input_width = static_cast<int>(r.integer("input_width", 1, 8192));
  p.input_height = static_cast<int>(r.integer("input_height", 1, 8192));
  const std::string order = r.string("colour_order");
  if (order == "RGB") {
    p.colour_order = ColourOrder::kRgb;
  } else if (order == "BGR") {
    p.colour_order = ColourOrder::kBgr;
  } else if (order == "GRAY") {
    p.colour_order = ColourOrder::kGray;
  } else if (r.ok()) {
    r.fail_field("colour_order", fmt::format("expected RGB, BGR or GRAY, found \"{}\"", order));
  }
  if (const std::string resize = r.string_or("resize", "bilinear"); resize != "bilinear" && r.ok()) {
    r.fail_field("resize", fmt::format("expected \"bilinear\", found \"{}\"", resize));
  }
  p.pixel_scale = static_cast<float>(r.number("pixel_scale"));
  for (const char* key : {"mean", "std"}) {
    const json* a = r.array(key);
    if (a == nullptr) break;
    std::vector<float>& out = std::string_view(key) == "mean" ? p.mean : p.std;
    out.clear();
    for (std::size_t i = 0; i < a->size(); ++i) {
      if (!(*a)[i].is_number()) {
        r.fail_field(fmt::format("{}[{}]", key, i), "expected a number");
        break;
      }
      out.push_back(static_cast<float>((*a)[i].get<double>()));
    }
  }
  if (r.ok() && !(std::isfinite(p.pixel_scale) && p.pixel_scale > 0.0F)) {
    r.fail_field("pixel_scale", fmt::format("expected a positive number, found {}", p.pixel_scale));
  }
  if (r.ok() && p.mean.size() != p.std.size()) {
    r.fail(fmt::format("mean has {} values but std has {}", p.mean.size(), p.std.size()));
  }
  for (std::size_t i = 0; r.ok() && i < p.std.size(); ++i) {
    if (!(std::isfinite(p.std[i]) && p.std[i] > 0.0F) || !std::isfinite(p.mean[i])) {
      r.fail_field(fmt::format("std[{}]", i),
                   fmt::format("expected a positive number (and a finite mean), found {}", p.std[i]));
    }
  }
  if (auto s = r.status(); !s) return s.error();
  return p;
}

std::string provenance_to_json(const Provenance& p) {
  json j = json::object();
  for (const auto& [k, v] : p.extra) j[k] = v;
  if (!p.training_data.empty()) j["training_data"] = p.training_data;
  if (!p.command_line.empty()) j["command_line"] = p.command_line;
  if (!p.git_commit.empty()) j["git_commit"] = p.git_commit;
  if (!p.date.empty()) j["date"] = p.date;
  return detail::dump_json(j);
}

platform::Result<Provenance> provenance_from_json(std::string_view text) {
  auto parsed = detail::parse_json(text, 1, "provenance");
  if (!parsed) return parsed.error();
  if (!parsed->is_object()) return make_error("provenance: expected a JSON object of strings");
  Provenance p;
  for (const auto& item : parsed->items()) {
    if (!item.value().is_string()) return make_error("provenance.{}: expected a string", item.key());
    const std::string& v = item.value().get_ref<const std::string&>();
    if (item.key() == "training_data") {
      p.training_data = v;
    } else if (item.key() == "command_line") {
      p.command_line = v;
    } else if (item.key() == "git_commit") {
      p.git_commit = v;
    } else if (item.key() == "date") {
      p.date = v;
    } else {
      p.extra.emplace(item.key(), v);
    }
  }
  return p;
}


// --- Metadata -------------------------------------------------------------------------------

std::map<std::string, std::string> metadata_to_strings(const ModelMetadata& m) {
  std::map<std::string, std::string> out = m.extra;
  out[std::string(kFormatKey)] = std::string(kFormatVersion);
  out["network"] = to_json(m.network);
  out["preprocessing"] = to_json(m.preprocessing);
  if (m.pose_scaling) out["pose_scaling"] = to_json(*m.pose_scaling);
  out[std::string(kQuantizationKey)] = m.quantization;
  out["provenance"] = provenance_to_json(m.provenance);
  return out;
}

platform::Result<ModelMetadata> metadata_from_strings(const std::map<std::string, std::string>& strings,
                                                      std::string_view label) {
  const auto field = [&](std::string_view key) -> const std::string* {
    const auto it = strings.find(std::string(key));
    return it == strings.end() ? nullptr : &it->second;
  };
  // The version is checked before anything else is interpreted: a newer file may mean anything.
  const std::string* version = field(kFormatKey);
  if (version == nullptr) {
    return make_error("{}: metadata \"{}\" missing: not a Retrace model file", label, kFormatKey);
  }
  if (*version != kFormatVersion) {
    return make_error("{}: metadata \"{}\" is \"{}\", this build reads version \"{}\" only", label,
                      kFormatKey, *version, kFormatVersion);
  }
  ModelMetadata m;
  const std::string* network = field("network");
  if (const std::string* kind = field(kModelKindKey); network == nullptr && kind != nullptr) {
    return make_error("{}: holds a \"{}\" model, not a network (only `retrace eval place` reads it)", label,
                      *kind);
  }
  if (network == nullptr) return make_error("{}: metadata \"network\" missing", label);
  auto n = network_from_json(*network);
  if (!n) return make_error("{}: metadata \"network\": {}", label, n.message());
  m.network = std::move(*n);

  const std::string* pre = field("preprocessing");
  if (pre == nullptr) return make_error("{}: metadata \"preprocessing\" missing", label);
  auto p = preprocessing_from_json(*pre);
  if (!p) return make_error("{}: metadata \"preprocessing\": {}", label, p.message());
  m.preprocessing = std::move(*p);
  const BackboneSpec& bb = m.network.backbone;
  if (m.preprocessing.input_width != bb.input_width || m.preprocessing.input_height != bb.input_height) {
    return make_error("{}: metadata \"preprocessing\": input {}x{} but the network expects {}x{}", label,
                      m.preprocessing.input_width, m.preprocessing.input_height, bb.input_width,
                      bb.input_height);
  }
  const std::size_t channels = m.preprocessing.colour_order == ColourOrder::kGray ? 1 : 3;
  if (channels != static_cast<std::size_t>(bb.input_channels) || m.preprocessing.mean.size() != channels) {
    return make_error(
        "{}: metadata \"preprocessing\": colour_order {} with {} mean/std values, but the network has "
        "{} input channels",
        label, to_string(m.preprocessing.colour_order), m.preprocessing.mean.size(), bb.input_channels);
  }

  const std::string* pose = field("pose_scaling");
  if (is_pose(m.network) && pose == nullptr) {
    return make_error("{}: metadata \"pose_scaling\" missing: a pose regressor needs its target ranges",
                      label);
  }
  if (!is_pose(m.network) && pose != nullptr) {
    return make_error(
        "{}: metadata \"pose_scaling\" present but the network is a {} head, not a pose regressor", label,
        to_string(m.network.head_kind));
  }
  if (pose != nullptr) {
    auto s = pose_scaling_from_json(*pose);
    if (!s) return make_error("{}: metadata \"pose_scaling\": {}", label, s.message());
    m.pose_scaling = *s;
  }

  // The int8 parameters, under "quantization" or, in files written before the project settled on
  // that spelling (the shipped models among them), "quantisation". A file with both is refused:
  // which one holds would be a guess.
  std::string_view q_key = kQuantizationKey;
  const std::string* q = field(kQuantizationKey);
  if (const std::string* legacy = field(kLegacyQuantizationKey)) {
    if (q != nullptr) {
      return make_error("{}: metadata has both \"{}\" and \"{}\": keep one", label, kQuantizationKey,
                        kLegacyQuantizationKey);
    }
    q_key = kLegacyQuantizationKey;
    q = legacy;
  }
  if (q != nullptr) {
    auto parsed = detail::parse_json(*q, 8, "quantization");
    if (!parsed) return make_error("{}: metadata \"{}\": {}", label, q_key, parsed.message());
    if (!parsed->is_object()) return make_error("{}: metadata \"{}\": expected a JSON object", label, q_key);
    if (parsed->empty()) {
      m.quantization = "{}";  // an empty object, however written, means fp32
    } else {
      // An int8 model: every scale and zero point the network needs, checked here so a broken
      // file is refused at load, naming the tensor.
      auto params = quantization_from_json(*q, m.network);
      if (!params) return make_error("{}: metadata \"{}\": {}", label, q_key, params.message());
      m.quantization = *q;
    }
  }
  if (const std::string* prov = field("provenance")) {
    auto parsed = provenance_from_json(*prov);
    if (!parsed) return make_error("{}: metadata \"provenance\": {}", label, parsed.message());
    m.provenance = std::move(*parsed);
  }
  for (const auto& [k, v] : strings) {
    if (k != kFormatKey && k != "network" && k != "preprocessing" && k != "pose_scaling" &&
        k != kQuantizationKey && k != kLegacyQuantizationKey && k != "provenance") {
      m.extra.emplace(k, v);
    }
  }
  return m;
}

platform::Status check_tensors(const NetworkDescription& network, const std::vector<TensorEntry>& tensors,
                               bool require_f32, std::string_view label) {
  std::map<std::string_view, const TensorEntry*> by_name;
  for (const TensorEntry& t : tensors) {
    if (!by_name.emplace(t.name, &t).second)
      return make_error("{}: tensor \"{}\" appears twice", label, t.name);
  }
  const std::vector<TensorSpec> expected = expected_tensors(network);
  for (const TensorSpec& spec : expected) {
    const auto it = by_name.find(spec.name);
    if (it == by_name.end()) {
      return make_error("{}: tensor \"{}\" missing: the {} network needs it with shape {}", label, spec.name,
                        to_string(network.head_kind), shape_string(spec.shape));
    }
    const TensorEntry& t = *it->second;
    if (t.shape != spec.shape) {
      return make_error("{}: tensor \"{}\": expected shape {}, found {}", label, spec.name,
                        shape_string(spec.shape), shape_string(t.shape));
    }
    if (require_f32 && t.dtype != DType::kF32) {
      return make_error("{}: tensor \"{}\": expected dtype F32 in an fp32 model, found {}", label, spec.name,
                        to_string(t.dtype));
    }
    if (!require_f32 && t.dtype != int8_dtype(spec.name)) {
      return make_error("{}: tensor \"{}\": expected dtype {} in an int8 model, found {}", label, spec.name,
                        to_string(int8_dtype(spec.name)), to_string(t.dtype));
    }
    by_name.erase(it);
  }
  if (!by_name.empty()) {
    return make_error("{}: tensor \"{}\" is not part of the described {} network", label,
                      by_name.begin()->first, to_string(network.head_kind));
  }
  return {};
}

platform::Result<ParsedModel> parse_model(std::span<const std::byte> file, std::string_view label) {
  auto header = parse_safetensors(file, label);
  if (!header) return header.error();
  auto metadata = metadata_from_strings(header->metadata, label);
  if (!metadata) return metadata.error();
  if (auto s = check_tensors(metadata->network, header->tensors, !metadata->is_int8(), label); !s)
    return s.error();
  return ParsedModel{std::move(*header), std::move(*metadata)};
}

// --- ModelFile ------------------------------------------------------------------------------

struct ModelFile::Storage {
  std::vector<std::byte> owned;
  std::span<const std::byte> bytes() const { return owned; }
};

ModelFile::ModelFile(std::unique_ptr<Storage> storage, ParsedModel parsed, std::string label)
    : storage_(std::move(storage)), parsed_(std::move(parsed)), label_(std::move(label)) {}
ModelFile::ModelFile(ModelFile&&) noexcept = default;
ModelFile& ModelFile::operator=(ModelFile&&) noexcept = default;
ModelFile::~ModelFile() = default;

platform::Result<ModelFile> ModelFile::open(const std::string& path) {
  // Read into memory, not mapped: a mapping would show the running model whatever is written onto
  // the file later (a `cp` over it) and raise SIGBUS at a read past a truncation. The service keeps
  // the model it loaded whatever happens to the file (docs/reliability.md).
  auto bytes = read_file_bytes(path);
  if (!bytes) return bytes.error();
  return from_bytes(std::move(*bytes), path);
}

platform::Result<ModelFile> ModelFile::from_bytes(std::vector<std::byte> bytes, std::string label) {
  auto storage = std::make_unique<Storage>();
  storage->owned = std::move(bytes);
  auto parsed = parse_model(storage->bytes(), label);
  if (!parsed) return parsed.error();
  return ModelFile(std::move(storage), std::move(*parsed), std::move(label));
}

const TensorEntry* ModelFile::find(std::string_view name) const {
  for (const TensorEntry& t : parsed_.header.tensors) {
    if (t.name == name) return &t;
  }
  return nullptr;
}

std::span<const std::byte> ModelFile::data(const TensorEntry& entry) const {
  return storage_->bytes().subspan(parsed_.header.data_offset + entry.begin, entry.end - entry.begin);
}

namespace {

template <typename T>
platform::Result<std::vector<T>> read_as(const ModelFile& model, std::string_view name, DType dtype) {
  const TensorEntry* t = model.find(name);
  if (t == nullptr) return make_error("{}: tensor \"{}\" missing", model.label(), name);
  if (t->dtype != dtype) {
    return make_error("{}: tensor \"{}\": expected dtype {}, found {}", model.label(), name, to_string(dtype),
                      to_string(t->dtype));
  }
  const std::span<const std::byte> bytes = model.data(*t);
  std::vector<T> values(bytes.size() / sizeof(T));
  if (!bytes.empty()) std::memcpy(values.data(), bytes.data(), bytes.size());  // data may be unaligned
  return values;
}

}  // namespace

platform::Result<std::vector<float>> ModelFile::read_f32(std::string_view name) const {
  return read_as<float>(*this, name, DType::kF32);
}

platform::Result<std::vector<std::int8_t>> ModelFile::read_i8(std::string_view name) const {
  return read_as<std::int8_t>(*this, name, DType::kI8);
}

platform::Result<std::vector<std::int32_t>> ModelFile::read_i32(std::string_view name) const {
  return read_as<std::int32_t>(*this, name, DType::kI32);
}

// --- Writing --------------------------------------------------------------------------------

TensorData TensorData::from_f32(std::string name, std::vector<std::int64_t> shape,
                                std::span<const float> values) {
  TensorData t;
  t.name = std::move(name);
  t.dtype = DType::kF32;
  t.shape = std::move(shape);
  t.bytes.resize(values.size_bytes());
  if (!values.empty()) std::memcpy(t.bytes.data(), values.data(), values.size_bytes());
  return t;
}

platform::Result<std::vector<std::byte>> serialise_safetensors(
    const std::vector<TensorData>& tensors, const std::map<std::string, std::string>& metadata) {
  json header = json::object();
  if (!metadata.empty()) header[std::string(kMetadataKey)] = metadata;
  std::uint64_t offset = 0;
  for (const TensorData& t : tensors) {
    if (t.name.empty() || t.name == kMetadataKey)
      return make_error("tensor name \"{}\" is reserved or empty", t.name);
    if (header.contains(t.name)) return make_error("tensor \"{}\" given twice", t.name);
    std::uint64_t elements = 1;
    for (const std::int64_t d : t.shape) {
      if (d < 0)
        return make_error("tensor \"{}\": negative dimension in shape {}", t.name, shape_string(t.shape));
      elements *= static_cast<std::uint64_t>(d);
    }
    if (elements * dtype_size(t.dtype) != t.bytes.size()) {
      return make_error("tensor \"{}\": {} {} needs {} bytes, {} given", t.name, to_string(t.dtype),
                        shape_string(t.shape), elements * dtype_size(t.dtype), t.bytes.size());
    }
    header[t.name] = {{"dtype", std::string(to_string(t.dtype))},
                      {"shape", t.shape},
                      {"data_offsets", {offset, offset + t.bytes.size()}}};
    offset += t.bytes.size();
  }
  std::string text = detail::dump_json(header);
  text.append((8 - (8 + text.size()) % 8) % 8, ' ');  // data section 8-byte aligned
  std::vector<std::byte> out;
  out.reserve(8 + text.size() + offset);
  for (int i = 0; i < 8; ++i) out.push_back(static_cast<std::byte>((text.size() >> (8 * i)) & 0xFF));
  for (const char c : text) out.push_back(static_cast<std::byte>(c));
  for (const TensorData& t : tensors) out.insert(out.end(), t.bytes.begin(), t.bytes.end());
  return out;
}

platform::Status write_model_file(const std::string& path, const ModelMetadata& metadata,
                                  const std::vector<TensorData>& tensors) {
  // Round-trip the metadata through its own parser so a file we write is a file we can read.
  const std::map<std::string, std::string> strings = metadata_to_strings(metadata);
  if (auto m = metadata_from_strings(strings, path); !m) return m.error();
  std::vector<TensorEntry> entries;
  for (const TensorData& t : tensors) entries.push_back({t.name, t.dtype, t.shape, 0, 0});
  if (auto s = check_tensors(metadata.network, entries, !metadata.is_int8(), path); !s) return s;
  auto image = serialise_safetensors(tensors, strings);
  if (!image) return make_error("{}: {}", path, image.message());

  return write_file_atomically(path, *image);
}

platform::Result<std::vector<std::byte>> read_file_bytes(const std::string& path) {
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (f == nullptr) return make_error("{}: cannot open: {}", path, std::strerror(errno));
  std::vector<std::byte> bytes;
  std::byte chunk[65536];
  std::size_t n = 0;
  while ((n = std::fread(chunk, 1, sizeof chunk, f)) > 0) bytes.insert(bytes.end(), chunk, chunk + n);
  const bool failed = std::ferror(f) != 0;
  std::fclose(f);
  if (failed) return make_error("{}: read failed", path);
  return bytes;
}

platform::Status write_file_atomically(const std::string& path, std::span<const std::byte> bytes) {
  return platform::write_file_atomically(path, bytes);
}

}  // namespace retrace::models
