#include "models/tfjs/tfjs_model.h"

#include <algorithm>
#include <climits>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <optional>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "models/backbone_graph.h"
#include "models/model_file.h"

namespace retrace::models::tfjs {

namespace {

using nlohmann::json;
using platform::make_error;

// IEEE 754 binary16 -> float (TF.js' float16 weight quantization).
float half_to_float(std::uint16_t h) {
  const std::uint32_t sign = (h >> 15) & 1U;
  const std::uint32_t exponent = (h >> 10) & 0x1FU;
  const std::uint32_t mantissa = h & 0x3FFU;
  float v = 0.0F;
  if (exponent == 0) {
    v = std::ldexp(static_cast<float>(mantissa), -24);
  } else if (exponent == 31) {
    v = mantissa == 0 ? INFINITY : NAN;
  } else {
    v = std::ldexp(static_cast<float>(mantissa | 0x400U), static_cast<int>(exponent) - 25);
  }
  return sign != 0 ? -v : v;
}

// Keras and tfjs-converter fields read without json::value(), which throws on a field of another
// type (fuzz_tfjs): a string field of another type reads as "?", which no caller accepts, and a
// bool field of another type as nothing, which its caller refuses.
std::string string_field(const json& object, const char* key, const char* fallback = "") {
  if (!object.is_object() || !object.contains(key)) return fallback;
  return object[key].is_string() ? object[key].get<std::string>() : "?";
}
std::optional<bool> bool_field(const json& object, const char* key, bool fallback) {
  if (!object.is_object() || !object.contains(key)) return fallback;
  if (!object[key].is_boolean()) return std::nullopt;
  return object[key].get<bool>();
}

struct StoredWeight {
  std::vector<std::int64_t> shape;
  std::vector<float> values;
};

// The weightsManifest's tensors, dequantized, by name. Each group's files are one byte stream.
platform::Result<std::map<std::string, StoredWeight>> read_weights(const json& manifest,
                                                                   const std::filesystem::path& folder,
                                                                   const std::string& label,
                                                                   int& files_read) {
  std::map<std::string, StoredWeight> out;
  if (!manifest.is_array()) return make_error("{}: weightsManifest: expected an array", label);
  for (std::size_t g = 0; g < manifest.size(); ++g) {
    const json& group = manifest[g];
    const std::string where = fmt::format("{}: weightsManifest[{}]", label, g);
    if (!group.is_object() || !group.contains("paths") || !group["paths"].is_array() ||
        !group.contains("weights") || !group["weights"].is_array()) {
      return make_error("{}: expected an object with arrays \"paths\" and \"weights\"", where);
    }
    std::vector<std::byte> bytes;
    for (const json& path : group["paths"]) {
      if (!path.is_string()) return make_error("{}.paths: expected file names", where);
      // A name inside the model's folder, naming a regular file: a manifest must not make the
      // importer read another file of the machine, or a device such as /dev/zero without end.
      const std::filesystem::path name = path.get<std::string>();
      const bool inside = !name.empty() && name.is_relative() &&
                          std::ranges::none_of(name, [](const std::filesystem::path& part) { return part == ".."; });
      const std::filesystem::path file = folder / name;
      std::error_code ec;
      if (!inside || !std::filesystem::is_regular_file(file, ec)) {
        return make_error("{}.paths: '{}': expected the name of a weight file in the model's folder", where,
                          name.string());
      }
      auto data = read_file_bytes(file.string());
      if (!data) return make_error("{}: weight file {}: {}", where, file.string(), data.message());
      bytes.insert(bytes.end(), data->begin(), data->end());
      ++files_read;
    }
    std::size_t offset = 0;
    for (const json& w : group["weights"]) {
      if (!w.is_object() || !w.contains("name") || !w["name"].is_string() || !w.contains("shape") ||
          !w["shape"].is_array()) {
        return make_error("{}.weights: expected objects with \"name\" and \"shape\"", where);
      }
      const std::string name = w["name"].get<std::string>();
      StoredWeight stored;
      std::size_t count = 1;
      for (const json& d : w["shape"]) {
        if (!d.is_number_integer() || d.get<std::int64_t>() < 0 || d.get<std::int64_t>() > (1 << 24)) {
          return make_error("{}: weight \"{}\": shape: expected non-negative integers", where, name);
        }
        stored.shape.push_back(d.get<std::int64_t>());
        // At most 2^32 values: the product of a few dimensions of 2^24 wrapped around size_t, and
        // a wrapped count * width could pass the size check below (fuzz_tfjs).
        const auto n = static_cast<std::size_t>(d.get<std::int64_t>());
        if (n > 0 && count > (std::size_t{1} << 32) / n) {
          return make_error("{}: weight \"{}\": shape: more than 2^32 values", where, name);
        }
        count *= n;
      }
      const std::string dtype = string_field(w, "dtype", "float32");
      if (dtype != "float32") {
        return make_error("{}: weight \"{}\": dtype: expected float32, found {}", where, name, dtype);
      }
      std::string stored_as = "float32";
      double min = 0.0;
      double scale = 1.0;
      if (w.contains("quantization")) {
        const json& q = w["quantization"];
        stored_as = string_field(q, "dtype");
        if (stored_as == "uint8" || stored_as == "uint16") {
          if (!q.contains("min") || !q.contains("scale") || !q["min"].is_number() ||
              !q["scale"].is_number()) {
            return make_error("{}: weight \"{}\": quantization: expected numbers \"min\" and \"scale\"",
                              where, name);
          }
          min = q["min"].get<double>();
          scale = q["scale"].get<double>();
        } else if (stored_as != "float16") {
          return make_error(
              "{}: weight \"{}\": quantization.dtype: expected uint8, uint16 or float16, found \"{}\"", where,
              name, stored_as);
        }
      }
      const std::size_t width = stored_as == "uint8" ? 1 : (stored_as == "float32" ? 4 : 2);
      if (offset + count * width > bytes.size()) {
        return make_error("{}: weight \"{}\" needs bytes {}..{}, the files hold {}", where, name, offset,
                          offset + count * width, bytes.size());
      }
      stored.values.resize(count);
      const std::byte* p = bytes.data() + offset;
      for (std::size_t i = 0; i < count; ++i) {
        if (stored_as == "float32") {
          std::memcpy(&stored.values[i], p + 4 * i, 4);
        } else if (stored_as == "uint8") {
          stored.values[i] =
              static_cast<float>(min + scale * static_cast<double>(std::to_integer<std::uint8_t>(p[i])));
        } else {
          std::uint16_t v = 0;
          std::memcpy(&v, p + 2 * i, 2);
          stored.values[i] = stored_as == "float16"
                                 ? half_to_float(v)
                                 : static_cast<float>(min + scale * static_cast<double>(v));
        }
      }
      offset += count * width;
      out[name] = std::move(stored);
    }
    if (offset != bytes.size()) {
      return make_error("{}: the weights use {} bytes, the files hold {}", where, offset, bytes.size());
    }
  }
  return out;
}

// Keras' names of a Retrace MobileNetV2 conv layer and of the batch norm after it.
struct KerasNames {
  std::string conv;
  std::string batch_norm;
};
KerasNames keras_names(const std::string& layer) {
  const std::string name = layer.substr(std::string_view("backbone.").size());
  if (name == "conv1") return {"Conv1", "bn_Conv1"};
  if (name == "conv_1") return {"Conv_1", "Conv_1_bn"};
  if (name.starts_with("block_0_")) {
    const std::string conv = "expanded_conv_" + name.substr(std::string_view("block_0_").size());
    return {conv, conv + "_BN"};
  }
  return {name, name + "_BN"};
}

// A layer's "config" object; an empty one when it has none (operator[] on a const json must not be
// given a missing key).
const json& layer_config(const json& layer) {
  static const json empty = json::object();
  return layer.contains("config") && layer["config"].is_object() ? layer["config"] : empty;
}

// An integer of a Keras config as an int; -1, which no layer expects, when it is not an integer in
// int's range (json's get<int>() of a float such as 1e300 is undefined behaviour).
int as_int(const json& v) {
  if (v.is_number_unsigned())
    return v.get<std::uint64_t>() > INT_MAX ? -1 : static_cast<int>(v.get<std::uint64_t>());
  if (!v.is_number_integer()) return -1;
  const std::int64_t i = v.get<std::int64_t>();
  return i < INT_MIN || i > INT_MAX ? -1 : static_cast<int>(i);
}
int config_int(const json& config, const char* key, int fallback) {
  return config.contains(key) ? as_int(config[key]) : fallback;
}
// A list of integers (strides, kernel_size); {-1} when it is not a list.
std::vector<int> config_ints(const json& config, const char* key, std::vector<int> fallback) {
  if (!config.contains(key)) return fallback;
  if (!config[key].is_array()) return {-1};
  std::vector<int> out;
  for (const json& v : config[key]) out.push_back(as_int(v));
  return out;
}

const json* find_layer(const json& layers, const std::string& name) {
  for (const json& l : layers) {
    if (l.is_object() && l.contains("name") && l["name"].is_string() &&
        l["name"].get_ref<const std::string&>() == name)
      return &l;
  }
  return nullptr;
}

}  // namespace

platform::Result<ImportedBackbone> import_mobilenetv2(const std::string& model_json,
                                                      const BackboneSpec& backbone) {
  if (!backbone.is_mobilenetv2() || backbone.padding != StridedPadding::kTfSame) {
    return make_error(
        "{}: the TF.js import reads Keras' MobileNetV2: expected a mobilenetv2 backbone with tf_same "
        "padding, found family \"{}\"",
        model_json, backbone.family);
  }
  auto bytes = read_file_bytes(model_json);
  if (!bytes) return bytes.error();
  const json root = json::parse(reinterpret_cast<const char*>(bytes->data()),
                                reinterpret_cast<const char*>(bytes->data()) + bytes->size(), nullptr, false);
  if (root.is_discarded() || !root.is_object())
    return make_error("{}: not JSON (expected a TF.js layers model.json)", model_json);
  if (!root.contains("modelTopology") || !root.contains("weightsManifest")) {
    return make_error("{}: expected \"modelTopology\" and \"weightsManifest\" (a TF.js layers model)",
                      model_json);
  }
  const json& topology = root["modelTopology"];
  // tfjs-converter writes the Keras config under model_config (Keras 2.2) or at the top (later).
  const json& config = topology.contains("model_config") ? topology["model_config"] : topology;
  if (!config.contains("config") || !config["config"].contains("layers") ||
      !config["config"]["layers"].is_array()) {
    return make_error("{}: modelTopology: expected a Keras model config with \"layers\"", model_json);
  }
  const json& layers = config["config"]["layers"];

  ImportedBackbone out;
  out.keras_version = string_field(topology, "keras_version");
  auto weights = read_weights(root["weightsManifest"], std::filesystem::path(model_json).parent_path(),
                              model_json, out.weight_files);
  if (!weights) return weights.error();
  const auto take =
      [&](const std::string& name,
          const std::vector<std::int64_t>& shape) -> platform::Result<const std::vector<float>*> {
    const auto it = weights->find(name);
    if (it == weights->end()) return make_error("{}: weight \"{}\" is missing", model_json, name);
    if (it->second.shape != shape) {
      return make_error("{}: weight \"{}\": expected shape [{}], found [{}]", model_json, name,
                        fmt::join(shape, ", "), fmt::join(it->second.shape, ", "));
    }
    return &it->second.values;
  };

  for (const BackboneLayer& l : lower(backbone).layers) {
    if (l.op != LayerOp::kConv) continue;
    const KerasNames keras = keras_names(l.name);
    const json* conv = find_layer(layers, keras.conv);
    const json* bn = find_layer(layers, keras.batch_norm);
    if (conv == nullptr || bn == nullptr) {
      return make_error(
          "{}: layer \"{}\" (for {}) is missing: is this Keras' MobileNetV2 with {} or more blocks?",
          model_json, conv == nullptr ? keras.conv : keras.batch_norm, l.name, backbone.depth);
    }
    const std::string conv_class = string_field(*conv, "class_name");
    const bool depthwise = l.depthwise();
    const json& cc = layer_config(*conv);
    const std::string expected_class = depthwise ? "DepthwiseConv2D" : "Conv2D";
    if (conv_class != expected_class) {
      return make_error("{}: layer \"{}\": expected {}, found \"{}\"", model_json, keras.conv, expected_class,
                        conv_class);
    }
    const std::vector<int> strides = config_ints(cc, "strides", {1, 1});
    const std::vector<int> kernel = config_ints(cc, "kernel_size", {0, 0});
    if (strides != std::vector<int>{l.stride, l.stride} || kernel != std::vector<int>{l.kernel, l.kernel}) {
      return make_error("{}: layer \"{}\": expected a {}x{} kernel with stride {}", model_json, keras.conv,
                        l.kernel, l.kernel, l.stride);
    }
    if (!depthwise && config_int(cc, "filters", 0) != l.out.channels) {
      return make_error("{}: layer \"{}\": expected {} filters (width {}), found {}", model_json, keras.conv,
                        l.out.channels, backbone.width_multiplier, config_int(cc, "filters", 0));
    }
    const int in = l.in.channels / l.groups;
    const std::vector<std::int64_t> kernel_shape =
        depthwise ? std::vector<std::int64_t>{l.kernel, l.kernel, l.in.channels, 1}
                  : std::vector<std::int64_t>{l.kernel, l.kernel, in, l.out.channels};
    auto k = take(keras.conv + (depthwise ? "/depthwise_kernel" : "/kernel"), kernel_shape);
    if (!k) return k.error();
    const std::vector<std::int64_t> channels{l.out.channels};
    const std::vector<float>* conv_bias = nullptr;
    const std::optional<bool> use_bias = bool_field(cc, "use_bias", false);
    if (!use_bias)
      return make_error("{}: layer \"{}\": use_bias: expected true or false", model_json, keras.conv);
    if (*use_bias) {
      auto b = take(keras.conv + "/bias", channels);
      if (!b) return b.error();
      conv_bias = *b;
    }
    const json& bc = layer_config(*bn);
    if (bc.contains("epsilon") && !bc["epsilon"].is_number()) {
      return make_error("{}: layer \"{}\": epsilon: expected a number", model_json, keras.batch_norm);
    }
    const double epsilon = bc.contains("epsilon") ? bc["epsilon"].get<double>() : 1e-3;
    const std::optional<bool> scale = bool_field(bc, "scale", true);
    const std::optional<bool> center = bool_field(bc, "center", true);
    if (!scale || !center) {
      return make_error("{}: layer \"{}\": scale and center: expected true or false", model_json,
                        keras.batch_norm);
    }
    const auto bn_param = [&](const char* what, bool present,
                              float fallback) -> platform::Result<std::vector<float>> {
      if (!present) return std::vector<float>(static_cast<std::size_t>(l.out.channels), fallback);
      auto v = take(keras.batch_norm + "/" + what, channels);
      if (!v) return v.error();
      return **v;
    };
    auto gamma = bn_param("gamma", *scale, 1.0F);
    auto beta = bn_param("beta", *center, 0.0F);
    auto mean = bn_param("moving_mean", true, 0.0F);
    auto variance = bn_param("moving_variance", true, 1.0F);
    for (const auto* r : {&gamma, &beta, &mean, &variance})
      if (!*r) return r->error();

    // y = gamma (conv(x) + b - mean) / sqrt(var + eps) + beta, folded into the conv per channel.
    const int kk = l.kernel * l.kernel;
    std::vector<float> w(static_cast<std::size_t>(l.out.channels) * l.patch());
    std::vector<float> bias(static_cast<std::size_t>(l.out.channels));
    for (int o = 0; o < l.out.channels; ++o) {
      const double factor = (*gamma)[o] / std::sqrt(static_cast<double>((*variance)[o]) + epsilon);
      const double b = conv_bias != nullptr ? (*conv_bias)[o] : 0.0;
      bias[o] = static_cast<float>((b - (*mean)[o]) * factor + (*beta)[o]);
      for (int i = 0; i < in; ++i) {
        for (int y = 0; y < l.kernel; ++y) {
          for (int x = 0; x < l.kernel; ++x) {
            // Keras HWIO [y][x][i][o]; depthwise [y][x][c][0] with c the output channel.
            const std::size_t src =
                depthwise ? (static_cast<std::size_t>(y) * l.kernel + x) * l.in.channels + o
                          : ((static_cast<std::size_t>(y) * l.kernel + x) * in + i) * l.out.channels + o;
            w[(static_cast<std::size_t>(o) * in + i) * kk + y * l.kernel + x] =
                static_cast<float>((**k)[src] * factor);
          }
        }
      }
    }
    out.weights[l.name + ".weight"] = std::move(w);
    out.weights[l.name + ".bias"] = std::move(bias);
  }
  return out;
}

}  // namespace retrace::models::tfjs
