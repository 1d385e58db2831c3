// Recording format v1 writer. Output is a pure function of the input (no wall-clock time, no host
// name, fixed number formatting), so identical input gives byte-identical recordings; recording.yaml
// is written last, by finish(), so an interrupted writer leaves a folder open() refuses.
#include <filesystem>
#include <fstream>

#include <fmt/format.h>
#include <opencv2/imgcodecs.hpp>

#include "drivers/can/candump/candump.h"
#include "drivers/recording/recording.h"
#include "platform/file_io.h"

#ifdef RETRACE_TURBOJPEG_ENABLED
#include <turbojpeg.h>
#endif

namespace retrace::drivers::recording {
namespace {

using platform::make_error;
using platform::Status;
using platform::TimeNs;

// A YAML double-quoted string: always quoted, so names like "yes", "1" or "~" stay strings.
std::string quote(std::string_view text) {
  std::string out = "\"";
  for (char c : text) {
    const auto u = static_cast<unsigned char>(c);
    if (c == '"' || c == '\\') {
      out += '\\';
      out += c;
    } else if (u < 0x20 || u == 0x7F) {
      out += fmt::format("\\x{:02X}", u);
    } else {
      out += c;
    }
  }
  return out + "\"";
}

// Shortest text that reads back as the same double: exact and deterministic.
std::string number(double value) { return fmt::format("{}", value); }

std::string list(const std::vector<double>& values) {
  std::string out = "[";
  for (std::size_t i = 0; i < values.size(); ++i) out += (i ? ", " : "") + number(values[i]);
  return out + "]";
}

std::string seconds_text(TimeNs t_ns) {
  const char* sign = t_ns < 0 ? "-" : "";
  const auto magnitude =
      t_ns < 0 ? -static_cast<unsigned long long>(t_ns) : static_cast<unsigned long long>(t_ns);
  return fmt::format("{}{}.{:09d}", sign, magnitude / 1'000'000'000ULL, magnitude % 1'000'000'000ULL);
}

#ifdef RETRACE_TURBOJPEG_ENABLED
// JPEG through libturbojpeg: several times faster than OpenCV's libjpeg build, which matters when
// `retrace record` encodes every frame of several cameras on the vehicle's CPU.
class TurboJpegEncoder {
 public:
  TurboJpegEncoder() : handle_(tjInitCompress()) {}
  ~TurboJpegEncoder() {
    if (handle_ != nullptr) tjDestroy(handle_);
    tjFree(buffer_);
  }
  TurboJpegEncoder(const TurboJpegEncoder&) = delete;
  TurboJpegEncoder& operator=(const TurboJpegEncoder&) = delete;

  Status write(const cv::Mat& image, int quality, const std::string& path) {
    if (handle_ == nullptr) return make_error("{}: cannot create a JPEG compressor: {}", path, tjGetErrorStr());
    const cv::Mat packed = image.isContinuous() ? image : image.clone();
    const bool gray = packed.channels() == 1;
    // 4:2:0 chroma, as OpenCV's imwrite writes colour JPEGs, so either encoder gives similar files.
    const int subsampling = gray ? TJSAMP_GRAY : TJSAMP_420;
    // The worst-case size, allocated once per image size; libturbojpeg then never reallocates.
    const unsigned long needed = tjBufSize(packed.cols, packed.rows, subsampling);
    if (needed > capacity_) {
      tjFree(buffer_);
      buffer_ = tjAlloc(static_cast<int>(needed));
      capacity_ = buffer_ != nullptr ? needed : 0;
      if (buffer_ == nullptr) return make_error("{}: cannot allocate {} bytes for the JPEG", path, needed);
    }
    unsigned long size = capacity_;
    if (tjCompress2(handle_, packed.data, packed.cols, 0, packed.rows, gray ? TJPF_GRAY : TJPF_BGR, &buffer_, &size,
                    subsampling, quality, TJFLAG_NOREALLOC) != 0) {
      return make_error("{}: cannot encode the image: {}", path, tjGetErrorStr2(handle_));
    }
    std::ofstream out(path, std::ios::binary | std::ios::trunc);
    out.write(reinterpret_cast<const char*>(buffer_), static_cast<std::streamsize>(size));
    out.flush();
    if (!out) return make_error("{}: cannot write the image", path);
    return {};
  }

 private:
  tjhandle handle_;
  unsigned char* buffer_ = nullptr;  // reused across frames
  unsigned long capacity_ = 0;
};
#endif

}  // namespace

std::string format_recording_yaml(const RecordingInfo& info) {
  std::string out;
  out += "# Retrace recording, format v1 (docs/recording-format.md)\n";
  out += fmt::format("format_version: {}\n", info.format_version);
  out += fmt::format("name: {}\n", quote(info.name));
  out += fmt::format("created_by: {}\n", quote(info.created_by));
  out += "cameras:\n";
  for (const auto& camera : info.cameras) {
    const auto& q = camera.T_vehicle_cam.q;
    const auto& t = camera.T_vehicle_cam.t;
    out += fmt::format("  - name: {}\n", quote(camera.name));
    out += fmt::format("    width: {}\n    height: {}\n", camera.width, camera.height);
    out += fmt::format("    fx: {}\n    fy: {}\n    cx: {}\n    cy: {}\n", number(camera.fx),
                       number(camera.fy), number(camera.cx), number(camera.cy));
    out += fmt::format("    distortion_model: {}\n", quote(camera.distortion_model));
    out += fmt::format("    distortion: {}\n", list(camera.distortion));
    out += "    T_vehicle_cam:\n";
    out += fmt::format("      translation: {}\n", list({t.x(), t.y(), t.z()}));
    out += fmt::format("      quaternion_xyzw: {}\n", list({q.x(), q.y(), q.z(), q.w()}));
  }
  if (!info.stereo.empty()) {
    out += "stereo:\n";
    for (const auto& pair : info.stereo) {
      out += fmt::format("  - left: {}\n    right: {}\n    baseline_m: {}\n", quote(pair.left),
                         quote(pair.right), number(pair.baseline_m));
    }
  }
  if (!info.can_signals.empty()) {
    out += "can:\n  signals:\n";
    for (const auto& signal : info.can_signals) {
      out +=
          fmt::format("    - role: {}\n      kind: {}\n      source_address: {}\n      interface: {}\n",
                      quote(signal.role), quote(signal.kind), signal.source_address, quote(signal.interface));
    }
  }
  if (!info.groundtruth_frame.empty()) {
    out += fmt::format("groundtruth:\n  frame: {}\n", quote(info.groundtruth_frame));
  }
  return out;
}

std::string format_tum_line(TimeNs t_ns, const platform::Pose& T_world_cam) {
  const auto& t = T_world_cam.t;
  const Eigen::Quaterniond q = T_world_cam.q.normalized();
  return fmt::format("{} {:.9f} {:.9f} {:.9f} {:.9f} {:.9f} {:.9f} {:.9f}", seconds_text(t_ns), t.x(), t.y(),
                     t.z(), q.x(), q.y(), q.z(), q.w());
}

struct RecordingWriter::State {
  std::filesystem::path directory;
  RecordingInfo info;
  ImageEncoding encoding = ImageEncoding::kPng;
  std::vector<int> encode_params;
  int jpeg_quality = 92;
#ifdef RETRACE_TURBOJPEG_ENABLED
  std::unique_ptr<TurboJpegEncoder> jpeg;
#endif
  std::ofstream frames;
  std::ofstream can;
  std::ofstream groundtruth;  // opened on the first pose: groundtruth.tum is optional
  std::vector<std::uint64_t> frame_count;
  std::vector<TimeNs> last_frame_t;
  TimeNs last_can_t = 0;
  bool any_can = false;
  std::optional<TimeNs> last_groundtruth_t;
  bool finished = false;

  std::string path(const char* name) const { return (directory / name).string(); }
  Status write_image(const cv::Mat& image, const std::string& file) {
#ifdef RETRACE_TURBOJPEG_ENABLED
    if (jpeg) return jpeg->write(image, jpeg_quality, file);
#endif
    try {
      if (!cv::imwrite(file, image, encode_params)) return make_error("{}: cannot write the image", file);
    } catch (const cv::Exception& e) {
      return make_error("{}: cannot write the image: {}", file, e.what());
    }
    return {};
  }
  Status check_open() const {
    if (finished) return make_error("{}: the recording writer is already finished", directory.string());
    return {};
  }
};

platform::Result<RecordingWriter> RecordingWriter::create(const std::string& directory,
                                                          const RecordingInfo& info, ImageEncoding encoding,
                                                          int jpeg_quality) {
  namespace fs = std::filesystem;
  // Validate through the reader: the writer can never produce a recording.yaml that open() rejects.
  const std::string yaml_path = (fs::path(directory) / "recording.yaml").string();
  auto checked = parse_recording_yaml(format_recording_yaml(info), yaml_path + " (as it would be written)");
  if (!checked) return checked.error();
  if (info.format_version != kFormatVersion) {
    return make_error("{}: the writer writes format version {}, not {}", directory, kFormatVersion,
                      info.format_version);
  }
  if (jpeg_quality < 0 || jpeg_quality > 100)
    return make_error("jpeg_quality {} is outside [0, 100]", jpeg_quality);

  std::error_code ec;
  // A fresh folder only: left-over images of an earlier run would make the output depend on history.
  if (fs::exists(directory, ec) && !fs::is_empty(directory, ec)) {
    return make_error("{}: the folder exists and is not empty (a recording is written into a new folder)",
                      directory);
  }
  fs::create_directories(directory, ec);
  if (ec) return make_error("{}: cannot create the folder: {}", directory, ec.message());

  auto state = std::make_unique<State>();
  state->directory = directory;
  state->info = std::move(checked.value());
  state->encoding = encoding;
  if (encoding == ImageEncoding::kPng) {
    // Level 1: the fastest zlib level; images are large and written in the frame loop.
    state->encode_params = {cv::IMWRITE_PNG_COMPRESSION, 1};
  } else {
    state->encode_params = {cv::IMWRITE_JPEG_QUALITY, jpeg_quality};
    state->jpeg_quality = jpeg_quality;
#ifdef RETRACE_TURBOJPEG_ENABLED
    state->jpeg = std::make_unique<TurboJpegEncoder>();
#endif
  }
  for (const auto& camera : state->info.cameras) {
    fs::create_directories(state->directory / camera.name, ec);
    if (ec)
      return make_error("{}: cannot create the folder: {}", (state->directory / camera.name).string(),
                        ec.message());
  }
  state->frame_count.assign(state->info.cameras.size(), 0);
  state->last_frame_t.assign(state->info.cameras.size(), -1);
  state->frames.open(state->path("frames.csv"), std::ios::binary | std::ios::trunc);
  state->can.open(state->path("can.log"), std::ios::binary | std::ios::trunc);
  if (!state->frames) return make_error("{}: cannot create the file", state->path("frames.csv"));
  if (!state->can) return make_error("{}: cannot create the file", state->path("can.log"));
  state->frames << "timestamp_ns,camera,file\n";
  // recording.yaml from the start, so a recording whose writer is killed opens and reads back up
  // to its last complete frame (docs/recording-format.md); finish() writes it again.
  state->frames.flush();
  if (auto s = platform::write_file_atomically(state->path("recording.yaml"), format_recording_yaml(state->info));
      !s) {
    return s.error();
  }
  return RecordingWriter(std::move(state));
}

RecordingWriter::RecordingWriter(std::unique_ptr<State> state) : state_(std::move(state)) {}
RecordingWriter::RecordingWriter(RecordingWriter&&) noexcept = default;
RecordingWriter& RecordingWriter::operator=(RecordingWriter&&) noexcept = default;
RecordingWriter::~RecordingWriter() = default;

Status RecordingWriter::add_frame(int camera, TimeNs t_ns, const cv::Mat& image) {
  if (auto open = state_->check_open(); !open) return open;
  if (camera < 0 || static_cast<std::size_t>(camera) >= state_->info.cameras.size()) {
    return make_error("add_frame: camera index {} is not a camera of the recording", camera);
  }
  const auto index = static_cast<std::size_t>(camera);
  const auto& calibration = state_->info.cameras[index];
  if (image.empty() || image.depth() != CV_8U || (image.channels() != 1 && image.channels() != 3)) {
    return make_error("add_frame: camera '{}': expected an 8-bit gray or BGR image", calibration.name);
  }
  if (image.cols != calibration.width || image.rows != calibration.height) {
    return make_error("add_frame: camera '{}': image is {}x{}, the calibration says {}x{}", calibration.name,
                      image.cols, image.rows, calibration.width, calibration.height);
  }
  if (t_ns < 0 || t_ns <= state_->last_frame_t[index]) {
    return make_error("add_frame: camera '{}': time {} ns is not after the previous frame ({} ns)",
                      calibration.name, t_ns, state_->last_frame_t[index]);
  }
  const std::string file = fmt::format("{}/{:06d}.{}", calibration.name, state_->frame_count[index],
                                       state_->encoding == ImageEncoding::kPng ? "png" : "jpg");
  const std::string path = (state_->directory / file).string();
  if (auto s = state_->write_image(image, path); !s) return s;
  // The frame's line goes out with it, after its image and the CAN frames before it: a writer
  // killed now leaves every listed image whole and the CAN log up to the last listed frame.
  if (state_->can.is_open() && !state_->can.flush()) return make_error("{}: write failed", state_->path("can.log"));
  if (state_->groundtruth.is_open() && !state_->groundtruth.flush())
    return make_error("{}: write failed", state_->path("groundtruth.tum"));
  state_->frames << t_ns << ',' << calibration.name << ',' << file << '\n';
  state_->frames.flush();
  if (!state_->frames) return make_error("{}: write failed", state_->path("frames.csv"));
  state_->last_frame_t[index] = t_ns;
  ++state_->frame_count[index];
  return {};
}

Status RecordingWriter::add_can_frame(const CanFrame& frame, const std::string& interface) {
  if (auto open = state_->check_open(); !open) return open;
  if (frame.t_ns < 0 || (state_->any_can && frame.t_ns < state_->last_can_t)) {
    return make_error("add_can_frame: time {} ns is before the previous frame ({} ns)", frame.t_ns,
                      state_->last_can_t);
  }
  if (frame.length > 8) return make_error("add_can_frame: length {} exceeds 8", frame.length);
  const std::uint32_t max_id = frame.extended || frame.error ? 0x1FFFFFFF : 0x7FF;
  if (frame.id > max_id) return make_error("add_can_frame: identifier 0x{:X} out of range", frame.id);
  if (interface.empty() || interface.size() > 15 ||
      interface.find_first_of(" \t\n\r#(") != std::string::npos) {
    return make_error("add_can_frame: invalid interface name '{}'", interface);
  }
  state_->can << candump::format_line(frame, interface) << '\n';
  if (!state_->can) return make_error("{}: write failed", state_->path("can.log"));
  state_->last_can_t = frame.t_ns;
  state_->any_can = true;
  return {};
}

Status RecordingWriter::add_groundtruth(TimeNs t_ns, const platform::Pose& T_world_cam) {
  if (auto open = state_->check_open(); !open) return open;
  if (t_ns < 0 || (state_->last_groundtruth_t && t_ns <= *state_->last_groundtruth_t)) {
    return make_error("add_groundtruth: time {} ns is not after the previous pose", t_ns);
  }
  if (!(T_world_cam.q.norm() > 1e-9) || !T_world_cam.t.allFinite() || !T_world_cam.q.coeffs().allFinite()) {
    return make_error("add_groundtruth: pose at {} ns is not finite or has a zero quaternion", t_ns);
  }
  if (!state_->groundtruth.is_open()) {
    state_->groundtruth.open(state_->path("groundtruth.tum"), std::ios::binary | std::ios::trunc);
    if (!state_->groundtruth)
      return make_error("{}: cannot create the file", state_->path("groundtruth.tum"));
    state_->groundtruth << fmt::format("# T_world_cam of camera '{}': t[s] tx ty tz qx qy qz qw\n",
                                       state_->info.groundtruth_frame);
  }
  state_->groundtruth << format_tum_line(t_ns, T_world_cam) << '\n';
  if (!state_->groundtruth) return make_error("{}: write failed", state_->path("groundtruth.tum"));
  state_->last_groundtruth_t = t_ns;
  return {};
}

Status RecordingWriter::finish() {
  if (auto open = state_->check_open(); !open) return open;
  state_->finished = true;
  auto close = [](std::ofstream& stream, const std::string& path) -> Status {
    if (!stream.is_open()) return {};
    stream.flush();
    const bool good = static_cast<bool>(stream);
    stream.close();
    if (!good || stream.fail()) return make_error("{}: write failed", path);
    return {};
  };
  if (auto s = close(state_->frames, state_->path("frames.csv")); !s) return s;
  if (auto s = close(state_->can, state_->path("can.log")); !s) return s;
  if (auto s = close(state_->groundtruth, state_->path("groundtruth.tum")); !s) return s;
  // Written to a temporary name and renamed, so recording.yaml appears complete or not at all.
  return platform::write_file_atomically(state_->path("recording.yaml"), format_recording_yaml(state_->info));
}

}  // namespace retrace::drivers::recording
