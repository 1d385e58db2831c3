#include "models/tfjs/tfjs_model.h"

#include <cmath>
#include <cstring>
#include <filesystem>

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
      const std::filesystem::path file = folder / path.get<std::string>();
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
        count *= static_cast<std::size_t>(d.get<std::int64_t>());
      }
      const std::string dtype = w.value("dtype", "float32");
      if (dtype != "float32") {
        return make_error("{}: weight \"{}\": dtype: expected float32, found {}", where, name, dtype);
      }
      std::string stored_as = "float32";
      double min = 0.0;
      double scale = 1.0;
      if (w.contains("quantization")) {
        const json& q = w["quantization"];
        stored_as = q.value("dtype", "");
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

const json* find_layer(const json& layers, const std::string& name) {
  for (const json& l : layers) {
    if (l.is_object() && l.value("name", "") == name) return &l;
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
  out.keras_version = topology.value("keras_version", "");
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
    const std::string conv_class = conv->value("class_name", "");
    const bool depthwise = l.depthwise();
    const json& cc = (*conv)["config"];
    const std::string expected_class = depthwise ? "DepthwiseConv2D" : "Conv2D";
    if (conv_class != expected_class) {
      return make_error("{}: layer \"{}\": expected {}, found \"{}\"", model_json, keras.conv, expected_class,
                        conv_class);
    }
    const std::vector<int> strides = cc.value("strides", std::vector<int>{1, 1});
    const std::vector<int> kernel = cc.value("kernel_size", std::vector<int>{0, 0});
    if (strides != std::vector<int>{l.stride, l.stride} || kernel != std::vector<int>{l.kernel, l.kernel}) {
      return make_error("{}: layer \"{}\": expected a {}x{} kernel with stride {}", model_json, keras.conv,
                        l.kernel, l.kernel, l.stride);
    }
    if (!depthwise && cc.value("filters", 0) != l.out.channels) {
      return make_error("{}: layer \"{}\": expected {} filters (width {}), found {}", model_json, keras.conv,
                        l.out.channels, backbone.width_multiplier, cc.value("filters", 0));
    }
    const int in = l.in.channels / l.groups;
    const std::vector<std::int64_t> kernel_shape =
        depthwise ? std::vector<std::int64_t>{l.kernel, l.kernel, l.in.channels, 1}
                  : std::vector<std::int64_t>{l.kernel, l.kernel, in, l.out.channels};
    auto k = take(keras.conv + (depthwise ? "/depthwise_kernel" : "/kernel"), kernel_shape);
    if (!k) return k.error();
    const std::vector<std::int64_t> channels{l.out.channels};
    const std::vector<float>* conv_bias = nullptr;
    if (cc.value("use_bias", false)) {
      auto b = take(keras.conv + "/bias", channels);
      if (!b) return b.error();
      conv_bias = *b;
    }
    const json& bc = (*bn)["config"];
    const double epsilon = bc.value("epsilon", 1e-3);
    const auto bn_param = [&](const char* what, bool present,
                              float fallback) -> platform::Result<std::vector<float>> {
      if (!present) return std::vector<float>(static_cast<std::size_t>(l.out.channels), fallback);
      auto v = take(keras.batch_norm + "/" + what, channels);
      if (!v) return v.error();
      return **v;
    };
    auto gamma = bn_param("gamma", bc.value("scale", true), 1.0F);
    auto beta = bn_param("beta", bc.value("center", true), 0.0F);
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
