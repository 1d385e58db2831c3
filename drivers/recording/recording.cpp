// Recording format v1 reader: recording.yaml (yaml-cpp), frames.csv, can.log (candump) and
// groundtruth.tum, each validated completely at open() so that a replay never fails half way on a
// malformed file. yaml-cpp throws; its exceptions stop here and become Results with file and line.
#include "drivers/recording/recording.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <set>

#include <fmt/format.h>
#include <opencv2/imgcodecs.hpp>
#include <yaml-cpp/yaml.h>

#include "drivers/can/candump/candump.h"
#include "platform/log.h"
#include "platform/text.h"

namespace retrace::drivers::recording {
namespace {

using platform::Error;
using platform::make_error;
using platform::Result;
using platform::Status;
using platform::TimeNs;

// ---------------------------------------------------------------------------------------------
// recording.yaml

int line_of(const YAML::Node& node) {
  const YAML::Mark mark = node.Mark();
  return mark.is_null() ? 0 : mark.line + 1;
}

std::string_view kind_of(const YAML::Node& node) {
  switch (node.Type()) {
    case YAML::NodeType::Null:
      return "nothing (null)";
    case YAML::NodeType::Scalar:
      return node.Tag() == "!" ? "a quoted string" : "a scalar";
    case YAML::NodeType::Sequence:
      return "a list";
    case YAML::NodeType::Map:
      return "a mapping";
    case YAML::NodeType::Undefined:
      break;
  }
  return "nothing";
}

// Reads the fields of one YAML mapping. Keys are looked up by walking the map (never through
// operator[], whose missing-key nodes have no position), so a missing field is reported at the
// mapping's line and every other problem at the line of the offending value.
class MapReader {
 public:
  MapReader(const std::string& source, const YAML::Node& node, std::string path)
      : source_(source), node_(node), path_(std::move(path)) {}

  // Fails unless the node is a mapping whose keys are plain strings from `known`, each once.
  Status check(std::initializer_list<std::string_view> known) {
    if (!node_.IsMap()) {
      return make_error("{}:{}: field '{}': expected a mapping, got {}", source_, line_of(node_), display(),
                        kind_of(node_));
    }
    for (auto it = node_.begin(); it != node_.end(); ++it) {
      const YAML::Node key = it->first;
      if (!key.IsScalar()) {
        return make_error("{}:{}: field '{}': expected plain keys, got {}", source_, line_of(key), display(),
                          kind_of(key));
      }
      const std::string& name = key.Scalar();
      if (std::find(known.begin(), known.end(), name) == known.end()) {
        std::string list;
        for (auto k : known) list += fmt::format("{}{}", list.empty() ? "" : ", ", k);
        return make_error("{}:{}: field '{}': unknown key (expected one of: {})", source_, line_of(key),
                          child(name), list);
      }
      for (const auto& [seen, value] : fields_) {
        if (seen == name) {
          return make_error("{}:{}: field '{}': key given twice", source_, line_of(key), child(name));
        }
      }
      fields_.emplace_back(name, it->second);
    }
    return {};
  }

  const YAML::Node* find(std::string_view key) const {
    for (const auto& [name, value] : fields_) {
      if (name == key) return &value;
    }
    return nullptr;
  }
  bool has(std::string_view key) const { return find(key) != nullptr; }

  Result<const YAML::Node*> require(std::string_view key) const {
    if (const auto* node = find(key)) return node;
    return make_error("{}:{}: field '{}': expected a value, but the key is missing", source_, line_of(node_),
                      child(key));
  }

  Error expected(std::string_view key, const YAML::Node& value, std::string_view what) const {
    return make_error("{}:{}: field '{}': expected {}, got {}", source_, line_of(value), child(key), what,
                      describe(value));
  }

  Result<std::string> string(std::string_view key, bool required, std::string fallback = {}) const {
    const auto* value = find(key);
    if (value == nullptr) {
      if (required) return require(key).error();
      return fallback;
    }
    if (!value->IsScalar()) return expected(key, *value, "a string");
    return value->Scalar();
  }

  Result<std::int64_t> integer(std::string_view key, std::int64_t min, std::int64_t max, bool required,
                               std::int64_t fallback = 0) const {
    const auto* value = find(key);
    if (value == nullptr) {
      if (required) return require(key).error();
      return fallback;
    }
    const auto parsed =
        value->IsScalar() && value->Tag() != "!" ? platform::parse_int64(value->Scalar()) : std::nullopt;
    if (!parsed) return expected(key, *value, "an integer");
    if (*parsed < min || *parsed > max) {
      return expected(key, *value, fmt::format("an integer in [{}, {}]", min, max));
    }
    return *parsed;
  }

  Result<double> number(std::string_view key, bool positive) const {
    auto node = require(key);
    if (!node) return node.error();
    const auto parsed = scalar_number(**node);
    if (!parsed) return expected(key, **node, "a number");
    if (positive && !(*parsed > 0)) return expected(key, **node, "a positive number");
    return *parsed;
  }

  Result<std::vector<double>> numbers(std::string_view key, std::size_t count) const {
    auto node = require(key);
    if (!node) return node.error();
    const YAML::Node& list = **node;
    const std::string what = fmt::format("a list of {} numbers", count);
    if (!list.IsSequence() || list.size() != count) return expected(key, list, what);
    std::vector<double> out;
    for (std::size_t i = 0; i < count; ++i) {
      const auto parsed = scalar_number(list[i]);
      if (!parsed) {
        return make_error("{}:{}: field '{}[{}]': expected a number, got {}", source_, line_of(list[i]),
                          child(key), i, describe(list[i]));
      }
      out.push_back(*parsed);
    }
    return out;
  }

  std::string child(std::string_view key) const {
    return path_.empty() ? std::string(key) : fmt::format("{}.{}", path_, key);
  }
  const std::string& source() const { return source_; }

 private:
  static std::optional<double> scalar_number(const YAML::Node& node) {
    if (!node.IsScalar() || node.Tag() == "!") return std::nullopt;
    return platform::parse_double(node.Scalar());
  }
  static std::string describe(const YAML::Node& node) {
    if (node.IsScalar()) {
      std::string text = node.Scalar();
      if (text.size() > 40) text = text.substr(0, 40) + "...";
      return fmt::format("{} '{}'", kind_of(node), text);
    }
    return std::string(kind_of(node));
  }
  std::string display() const { return path_.empty() ? std::string("(top level)") : path_; }

  const std::string& source_;
  YAML::Node node_;
  std::string path_;
  std::vector<std::pair<std::string, YAML::Node>> fields_;
};

#define RETRACE_TRY_ASSIGN(var, expr) \
  auto var##_result = (expr);         \
  if (!var##_result) return var##_result.error();

#define RETRACE_TRY(expr)                         \
  do {                                            \
    auto try_status_ = (expr);                    \
    if (!try_status_) return try_status_.error(); \
  } while (false)

bool valid_folder_name(const std::string& name) {
  if (name.empty() || name == "." || name == ".." || name.size() > 64) return false;
  return std::all_of(name.begin(), name.end(), [](char c) {
    return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '_' ||
           c == '-' || c == '.';
  });
}

Result<platform::Pose> read_pose(const MapReader& parent, std::string_view key) {
  RETRACE_TRY_ASSIGN(node, parent.require(key));
  MapReader map(parent.source(), **node_result, parent.child(key));
  RETRACE_TRY(map.check({"translation", "quaternion_xyzw"}));
  RETRACE_TRY_ASSIGN(t, map.numbers("translation", 3));
  RETRACE_TRY_ASSIGN(q, map.numbers("quaternion_xyzw", 4));
  const auto& qv = q_result.value();
  Eigen::Quaterniond quaternion(qv[3], qv[0], qv[1], qv[2]);
  if (!(quaternion.norm() > 1e-9)) {
    return map.expected("quaternion_xyzw", *map.find("quaternion_xyzw"), "a quaternion of non-zero norm");
  }
  platform::Pose pose;
  pose.t = Eigen::Vector3d(t_result.value()[0], t_result.value()[1], t_result.value()[2]);
  pose.q = quaternion.normalized();
  return pose;
}

Result<CameraCalibration> read_camera(const std::string& source, const YAML::Node& node,
                                      const std::string& path) {
  MapReader map(source, node, path);
  RETRACE_TRY(map.check({"name", "width", "height", "fx", "fy", "cx", "cy", "distortion_model", "distortion",
                         "T_vehicle_cam"}));
  CameraCalibration camera;
  RETRACE_TRY_ASSIGN(name, map.string("name", true));
  camera.name = name_result.value();
  if (!valid_folder_name(camera.name)) {
    return map.expected("name", *map.find("name"),
                        "a folder name of letters, digits, '_', '-' and '.' (at most 64 characters)");
  }
  RETRACE_TRY_ASSIGN(width, map.integer("width", 1, 65535, true));
  RETRACE_TRY_ASSIGN(height, map.integer("height", 1, 65535, true));
  camera.width = static_cast<int>(width_result.value());
  camera.height = static_cast<int>(height_result.value());
  RETRACE_TRY_ASSIGN(fx, map.number("fx", true));
  RETRACE_TRY_ASSIGN(fy, map.number("fy", true));
  RETRACE_TRY_ASSIGN(cx, map.number("cx", false));
  RETRACE_TRY_ASSIGN(cy, map.number("cy", false));
  camera.fx = fx_result.value();
  camera.fy = fy_result.value();
  camera.cx = cx_result.value();
  camera.cy = cy_result.value();
  RETRACE_TRY_ASSIGN(model, map.string("distortion_model", false, "radtan"));
  camera.distortion_model = model_result.value();
  const bool fisheye = camera.distortion_model == "equidistant";
  if (camera.distortion_model != "radtan" && !fisheye) {
    return map.expected("distortion_model", *map.find("distortion_model"),
                        "'radtan' (plumb-bob) or 'equidistant' (fisheye)");
  }
  camera.distortion.assign(fisheye ? 4 : 5, 0.0);
  if (map.has("distortion")) {
    RETRACE_TRY_ASSIGN(distortion, map.numbers("distortion", fisheye ? 4 : 5));
    camera.distortion = distortion_result.value();
  }
  RETRACE_TRY_ASSIGN(pose, read_pose(map, "T_vehicle_cam"));
  camera.T_vehicle_cam = pose_result.value();
  return camera;
}

int find_camera(const std::vector<CameraCalibration>& cameras, std::string_view name) {
  for (std::size_t i = 0; i < cameras.size(); ++i) {
    if (cameras[i].name == name) return static_cast<int>(i);
  }
  return -1;
}

Result<RecordingInfo> read_info(const std::string& source, const YAML::Node& root) {
  MapReader top(source, root, "");
  RETRACE_TRY(top.check({"format_version", "name", "created_by", "cameras", "stereo", "can", "groundtruth"}));
  RecordingInfo info;
  // The version is checked first and alone: a newer file may differ in anything else, and "unknown
  // key" would hide the real reason.
  RETRACE_TRY_ASSIGN(version, top.integer("format_version", 0, 1'000'000, true));
  if (version_result.value() != kFormatVersion) {
    return make_error(
        "{}:{}: field 'format_version': unsupported format version {} (this build reads version {})", source,
        line_of(*top.find("format_version")), version_result.value(), kFormatVersion);
  }
  info.format_version = kFormatVersion;
  RETRACE_TRY_ASSIGN(name, top.string("name", false));
  RETRACE_TRY_ASSIGN(created_by, top.string("created_by", false));
  info.name = name_result.value();
  info.created_by = created_by_result.value();

  RETRACE_TRY_ASSIGN(cameras, top.require("cameras"));
  const YAML::Node& camera_list = **cameras_result;
  if (!camera_list.IsSequence() || camera_list.size() == 0) {
    return top.expected("cameras", camera_list, "a non-empty list of cameras");
  }
  for (std::size_t i = 0; i < camera_list.size(); ++i) {
    const std::string path = fmt::format("cameras[{}]", i);
    RETRACE_TRY_ASSIGN(camera, read_camera(source, camera_list[i], path));
    if (find_camera(info.cameras, camera_result.value().name) >= 0) {
      return make_error("{}:{}: field '{}.name': camera '{}' is listed twice", source,
                        line_of(camera_list[i]), path, camera_result.value().name);
    }
    info.cameras.push_back(std::move(camera_result.value()));
  }

  if (const auto* stereo = top.find("stereo")) {
    if (!stereo->IsSequence()) return top.expected("stereo", *stereo, "a list of stereo pairs");
    for (std::size_t i = 0; i < stereo->size(); ++i) {
      const std::string path = fmt::format("stereo[{}]", i);
      MapReader map(source, (*stereo)[i], path);
      RETRACE_TRY(map.check({"left", "right", "baseline_m"}));
      StereoPair pair;
      RETRACE_TRY_ASSIGN(left, map.string("left", true));
      RETRACE_TRY_ASSIGN(right, map.string("right", true));
      RETRACE_TRY_ASSIGN(baseline, map.number("baseline_m", true));
      pair.left = left_result.value();
      pair.right = right_result.value();
      pair.baseline_m = baseline_result.value();
      const int l = find_camera(info.cameras, pair.left);
      const int r = find_camera(info.cameras, pair.right);
      if (l < 0) return map.expected("left", *map.find("left"), "the name of a camera in 'cameras'");
      if (r < 0) return map.expected("right", *map.find("right"), "the name of a camera in 'cameras'");
      if (l == r) return map.expected("right", *map.find("right"), "a camera other than 'left'");
      const double from_extrinsics = (info.cameras[static_cast<std::size_t>(l)].T_vehicle_cam.t -
                                      info.cameras[static_cast<std::size_t>(r)].T_vehicle_cam.t)
                                         .norm();
      // 1 mm or 1 %: tight enough to catch a wrong unit or a swapped camera, loose enough for a
      // baseline written with a few decimals.
      const double tolerance = std::max(1e-3, 1e-2 * pair.baseline_m);
      if (std::abs(from_extrinsics - pair.baseline_m) > tolerance) {
        return map.expected(
            "baseline_m", *map.find("baseline_m"),
            fmt::format("the distance between the cameras' T_vehicle_cam translations ({:.6f} m)",
                        from_extrinsics));
      }
      info.stereo.push_back(std::move(pair));
    }
  }

  if (const auto* can = top.find("can")) {
    MapReader can_map(source, *can, "can");
    RETRACE_TRY(can_map.check({"signals"}));
    if (const auto* signals = can_map.find("signals")) {
      if (!signals->IsSequence()) return can_map.expected("signals", *signals, "a list of signals");
      for (std::size_t i = 0; i < signals->size(); ++i) {
        const std::string path = fmt::format("can.signals[{}]", i);
        MapReader map(source, (*signals)[i], path);
        RETRACE_TRY(map.check({"role", "kind", "source_address", "interface"}));
        CanSignal signal;
        RETRACE_TRY_ASSIGN(role, map.string("role", true));
        RETRACE_TRY_ASSIGN(kind, map.string("kind", true));
        // J1939 source addresses 254 (null) and 255 (global) never send data.
        RETRACE_TRY_ASSIGN(address, map.integer("source_address", 0, 253, true));
        RETRACE_TRY_ASSIGN(interface, map.string("interface", false, "can0"));
        signal.role = role_result.value();
        signal.kind = kind_result.value();
        signal.source_address = static_cast<std::uint8_t>(address_result.value());
        signal.interface = interface_result.value();
        const char* expected_kind = signal.role == "wheel_speed" ? "j1939_ccvs"
                                    : signal.role == "yaw_rate"  ? "j1939_vdc2"
                                                                 : nullptr;
        if (expected_kind == nullptr) {
          return map.expected("role", *map.find("role"), "'wheel_speed' or 'yaw_rate'");
        }
        if (signal.kind != expected_kind) {
          return map.expected("kind", *map.find("kind"),
                              fmt::format("'{}' for role '{}'", expected_kind, signal.role));
        }
        if (signal.interface.empty() || signal.interface.size() > 15) {
          return map.expected("interface", *map.find("interface"), "an interface name of 1 to 15 characters");
        }
        for (const auto& other : info.can_signals) {
          if (other.role == signal.role) {
            return map.expected("role", *map.find("role"), "each role once (this one is given twice)");
          }
        }
        info.can_signals.push_back(std::move(signal));
      }
    }
  }

  info.groundtruth_frame = info.cameras.front().name;
  if (const auto* groundtruth = top.find("groundtruth")) {
    MapReader map(source, *groundtruth, "groundtruth");
    RETRACE_TRY(map.check({"frame"}));
    RETRACE_TRY_ASSIGN(frame, map.string("frame", false, info.groundtruth_frame));
    if (find_camera(info.cameras, frame_result.value()) < 0) {
      return map.expected("frame", *map.find("frame"), "the name of a camera in 'cameras'");
    }
    info.groundtruth_frame = frame_result.value();
  }
  return info;
}

// ---------------------------------------------------------------------------------------------
// groundtruth.tum

bool all_digits(std::string_view text) {
  return !text.empty() && std::all_of(text.begin(), text.end(), [](char c) { return c >= '0' && c <= '9'; });
}

// Seconds as written ("1.250000000") to nanoseconds without going through a double, so 9 decimals
// survive exactly. Exponent notation (which some tools write) goes through a double instead.
std::optional<TimeNs> parse_seconds(std::string_view text) {
  constexpr std::int64_t kMaxSeconds = 9'000'000'000LL;
  if (text.find_first_of("eE") != std::string_view::npos) {
    const auto value = platform::parse_double(text);
    if (!value || *value < 0 || *value > static_cast<double>(kMaxSeconds)) return std::nullopt;
    return static_cast<TimeNs>(std::llround(*value * 1e9));
  }
  const auto dot = text.find('.');
  const std::string_view whole = text.substr(0, dot);
  const std::string_view fraction = dot == std::string_view::npos ? std::string_view() : text.substr(dot + 1);
  if (!all_digits(whole) || (dot != std::string_view::npos && !all_digits(fraction))) return std::nullopt;
  const std::string_view significant = whole.substr(std::min(whole.find_first_not_of('0'), whole.size()));
  if (significant.size() > 10) return std::nullopt;
  const auto seconds =
      significant.empty() ? std::optional<std::int64_t>(0) : platform::parse_int64(significant);
  if (!seconds || *seconds > kMaxSeconds) return std::nullopt;
  TimeNs ns = 0;
  for (std::size_t i = 0; i < 9; ++i) ns = ns * 10 + (i < fraction.size() ? fraction[i] - '0' : 0);
  if (fraction.size() > 9 && fraction[9] >= '5') ++ns;  // round half up at the nanosecond
  return *seconds * platform::kNsPerSecond + ns;
}

}  // namespace

// ---------------------------------------------------------------------------------------------

Result<RecordingInfo> parse_recording_yaml(std::string_view text, const std::string& source) {
  try {
    const YAML::Node root = YAML::Load(std::string(text));
    if (!root.IsDefined() || root.IsNull()) return make_error("{}:1: the file is empty", source);
    return read_info(source, root);
  } catch (const YAML::Exception& e) {
    const int line = e.mark.is_null() ? 0 : e.mark.line + 1;
    return make_error("{}:{}: not valid YAML: {}", source, line, e.msg);
  }
}

Result<std::vector<FrameEntry>> parse_frames_csv(std::string_view text, const std::string& source,
                                                 const std::vector<CameraCalibration>& cameras) {
  platform::LineReader reader(text);
  std::string_view line;
  if (!reader.next(line))
    return make_error("{}:1: the file is empty (expected the header timestamp_ns,camera,file)", source);
  if (line != "timestamp_ns,camera,file") {
    return make_error("{}:1: expected the header 'timestamp_ns,camera,file', got '{}'", source,
                      line.substr(0, 80));
  }
  std::vector<FrameEntry> entries;
  std::vector<std::optional<TimeNs>> last(cameras.size());
  while (reader.next(line)) {
    const int n = reader.line_number();
    if (line.empty()) return make_error("{}:{}: empty line", source, n);
    const auto fields = platform::split(line, ',');
    if (fields.size() != 3) {
      return make_error("{}:{}: expected 3 columns (timestamp_ns,camera,file), got {}", source, n,
                        fields.size());
    }
    FrameEntry entry;
    entry.line = n;
    const auto t = platform::parse_int64(fields[0]);
    if (!t || *t < 0) {
      return make_error(
          "{}:{}: field 'timestamp_ns': expected a non-negative integer (nanoseconds), got '{}'", source, n,
          fields[0].substr(0, 40));
    }
    entry.t_ns = *t;
    entry.camera = find_camera(cameras, fields[1]);
    if (entry.camera < 0) {
      return make_error("{}:{}: field 'camera': '{}' is not a camera of recording.yaml", source, n,
                        fields[1].substr(0, 40));
    }
    const std::string_view file = fields[2];
    const bool escapes = file == ".." || file.starts_with("../") || file.ends_with("/..") ||
                         file.find("/../") != std::string_view::npos;
    if (file.empty() || file.front() == '/' || escapes) {
      return make_error("{}:{}: field 'file': expected a path inside the recording folder, got '{}'", source,
                        n, file.substr(0, 80));
    }
    entry.file = std::string(file);
    auto& previous = last[static_cast<std::size_t>(entry.camera)];
    if (previous && entry.t_ns <= *previous) {
      return make_error(
          "{}:{}: field 'timestamp_ns': {} ns is not after the previous frame of camera '{}' ({} ns)", source,
          n, entry.t_ns, fields[1], *previous);
    }
    previous = entry.t_ns;
    entries.push_back(std::move(entry));
  }
  std::stable_sort(entries.begin(), entries.end(),
                   [](const FrameEntry& a, const FrameEntry& b) { return a.t_ns < b.t_ns; });
  return entries;
}

Result<platform::Trajectory> parse_tum(std::string_view text, const std::string& source) {
  static constexpr const char* kFields[] = {"t", "tx", "ty", "tz", "qx", "qy", "qz", "qw"};
  platform::LineReader reader(text);
  std::string_view line;
  std::vector<platform::StampedPose> samples;
  while (reader.next(line)) {
    const int n = reader.line_number();
    const std::string_view content = platform::trim(line);
    if (content.empty() || content.front() == '#') continue;
    const auto fields = platform::split_whitespace(content);
    if (fields.size() != 8) {
      return make_error("{}:{}: expected 8 fields 't tx ty tz qx qy qz qw', got {}", source, n,
                        fields.size());
    }
    const auto t = parse_seconds(fields[0]);
    if (!t) {
      return make_error("{}:{}: field 't': expected non-negative seconds, got '{}'", source, n,
                        fields[0].substr(0, 40));
    }
    double v[7];
    for (std::size_t i = 0; i < 7; ++i) {
      const auto value = platform::parse_double(fields[i + 1]);
      if (!value) {
        return make_error("{}:{}: field '{}': expected a number, got '{}'", source, n, kFields[i + 1],
                          fields[i + 1].substr(0, 40));
      }
      v[i] = *value;
    }
    if (!samples.empty() && *t <= samples.back().t_ns) {
      return make_error("{}:{}: field 't': {} ns is not after the previous pose ({} ns)", source, n, *t,
                        samples.back().t_ns);
    }
    Eigen::Quaterniond q(v[6], v[3], v[4], v[5]);
    const double norm = q.norm();
    if (!(norm > 1e-9) || !std::isfinite(norm)) {
      return make_error("{}:{}: fields 'qx qy qz qw': expected a quaternion of non-zero norm", source, n);
    }
    platform::StampedPose sample;
    sample.t_ns = *t;
    sample.pose.t = Eigen::Vector3d(v[0], v[1], v[2]);
    sample.pose.q = q.normalized();
    samples.push_back(sample);
  }
  auto trajectory = platform::Trajectory::from_samples(std::move(samples));
  if (!trajectory) return make_error("{}: {}", source, trajectory.message());
  return std::move(trajectory).value();
}

namespace {

// A writer killed mid-line leaves a last line without its line end. When the whole text does not
// parse and it ends so, the text up to its last line end is tried: if that parses, the cut-off
// line is ignored with a warning (docs/recording-format.md, "A recording cut off").
template <typename Parse>
auto parse_allowing_a_cut_off_end(std::string_view text, const std::string& path, Parse parse)
    -> decltype(parse(text)) {
  auto whole = parse(text);
  const auto last_end = text.rfind('\n');
  if (whole || text.empty() || text.back() == '\n' || last_end == std::string_view::npos) return whole;
  auto cut = parse(text.substr(0, last_end + 1));
  if (!cut) return whole;
  platform::logger("recording")
      ->warn("{}: the last line has no line end and does not parse (the writer was cut off): ignored", path);
  return cut;
}

}  // namespace

Result<Recording> Recording::open(const std::string& directory) {
  namespace fs = std::filesystem;
  Recording recording;
  recording.directory_ = directory;
  const std::string yaml_path = (fs::path(directory) / "recording.yaml").string();
  const auto yaml = platform::read_file(yaml_path);
  if (!yaml) {
    std::error_code ec;
    const bool folder = fs::is_directory(directory, ec);
    return make_error("{}: cannot read the file ({})", yaml_path,
                      folder ? "missing: not a recording, or one whose writer did not finish"
                             : "the recording folder does not exist");
  }
  auto info = parse_recording_yaml(*yaml, yaml_path);
  if (!info) return info.error();
  recording.info_ = std::move(info.value());

  const std::string frames_path = (fs::path(directory) / "frames.csv").string();
  const auto frames_text = platform::read_file(frames_path);
  if (!frames_text) return make_error("{}: cannot read the file (missing)", frames_path);
  auto frames = parse_allowing_a_cut_off_end(*frames_text, frames_path, [&](std::string_view text) {
    return parse_frames_csv(text, frames_path, recording.info_.cameras);
  });
  if (!frames) return frames.error();
  recording.frames_ = std::move(frames.value());
  const bool cut_off = !frames_text->empty() && frames_text->back() != '\n';
  for (std::size_t i = 0; i < recording.frames_.size(); ++i) {
    const auto& entry = recording.frames_[i];
    std::error_code ec;
    if (!fs::is_regular_file(fs::path(directory) / entry.file, ec)) {
      // The last line cut off inside its file name names an image that was never written.
      if (cut_off && entry.line == std::ranges::max(recording.frames_, {}, &FrameEntry::line).line) {
        platform::logger("recording")
            ->warn("{}:{}: the last line has no line end and its image '{}' does not exist (the writer was cut "
                   "off): ignored",
                   frames_path, entry.line, entry.file);
        recording.frames_.erase(recording.frames_.begin() + static_cast<std::ptrdiff_t>(i));
        break;
      }
      return make_error("{}:{}: field 'file': image '{}' does not exist", frames_path, entry.line,
                        entry.file);
    }
  }

  const std::string can_path = (fs::path(directory) / "can.log").string();
  const auto can_text = platform::read_file(can_path);
  if (!can_text)
    return make_error("{}: cannot read the file (missing; a recording without CAN has an empty can.log)",
                      can_path);
  auto records = parse_allowing_a_cut_off_end(
      *can_text, can_path, [&](std::string_view text) { return candump::parse_log(text, can_path); });
  if (!records) return records.error();
  recording.can_frames_.reserve(records->size());
  recording.can_frame_interface_.reserve(records->size());
  for (const auto& record : records.value()) {
    auto it = std::find(recording.can_interfaces_.begin(), recording.can_interfaces_.end(), record.interface);
    if (it == recording.can_interfaces_.end()) {
      if (recording.can_interfaces_.size() >= 0xFFFF)
        return make_error("{}: too many CAN interfaces", can_path);
      recording.can_interfaces_.push_back(record.interface);
      it = std::prev(recording.can_interfaces_.end());
    }
    recording.can_frames_.push_back(record.frame);
    recording.can_frame_interface_.push_back(
        static_cast<std::uint16_t>(it - recording.can_interfaces_.begin()));
  }

  const std::string tum_path = (fs::path(directory) / "groundtruth.tum").string();
  std::error_code ec;
  if (fs::exists(tum_path, ec)) {
    const auto tum_text = platform::read_file(tum_path);
    if (!tum_text) return make_error("{}: cannot read the file", tum_path);
    auto trajectory = parse_allowing_a_cut_off_end(
        *tum_text, tum_path, [&](std::string_view text) { return parse_tum(text, tum_path); });
    if (!trajectory) return trajectory.error();
    recording.groundtruth_ = std::move(trajectory.value());
  }
  return recording;
}

int Recording::camera_index(const std::string& name) const { return find_camera(info_.cameras, name); }

Result<cv::Mat> Recording::load_image(const FrameEntry& entry) const {
  const std::string path = (std::filesystem::path(directory_) / entry.file).string();
  cv::Mat image;
  try {
    image = cv::imread(path, cv::IMREAD_COLOR | cv::IMREAD_IGNORE_ORIENTATION);
  } catch (const cv::Exception& e) {
    return make_error("{} (frames.csv:{}): cannot decode the image: {}", path, entry.line, e.what());
  }
  if (image.empty()) return make_error("{} (frames.csv:{}): cannot decode the image", path, entry.line);
  const auto& camera = info_.cameras.at(static_cast<std::size_t>(entry.camera));
  if (image.cols != camera.width || image.rows != camera.height) {
    return make_error("{} (frames.csv:{}): image is {}x{}, camera '{}' is {}x{}", path, entry.line,
                      image.cols, image.rows, camera.name, camera.width, camera.height);
  }
  return image;
}

}  // namespace retrace::drivers::recording
