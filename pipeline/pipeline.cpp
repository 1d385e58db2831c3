#include "pipeline/pipeline.h"

#include <algorithm>
#include <mutex>
#include <optional>
#include <thread>

#include <fmt/format.h>
#include <opencv2/core.hpp>

#include "models/engine.h"
#include "models/pose_scaling.h"
#include "models/preprocess.h"
#include "pipeline/keyframe_selector.h"
#include "pipeline/map_store.h"
#include "pipeline/odometry_source.h"
#include "pipeline/stages.h"
#include "platform/bounded_queue.h"
#include "platform/log.h"
#include "platform/text.h"

namespace retrace::pipeline {
namespace {

using drivers::ReadStatus;
using platform::TimeNs;

// How long a blocked read or odometry wait may last before the stop flag is looked at again.
constexpr TimeNs kPollNs = 200 * platform::kNsPerMs;

struct LoadedModel {
  std::unique_ptr<models::ModelFile> file;
  std::unique_ptr<models::InferenceEngine> engine;
  // A pose regressor runs on two threads: branch_vector() on the encode thread, regress() on the
  // regress thread. An engine serves one thread at a time (models/engine.h), so regress() has its
  // own engine over the same file.
  std::unique_ptr<models::InferenceEngine> regress_engine;
};

// The first inference creates oneDNN's primitives, JIT-compiles its kernels and faults the weights
// in: 2.5x a steady one on the stress run (126 ms against 50). One inference on a grey image here,
// before any camera runs, keeps that out of the first keyframes' latency.
platform::Status warm_up(const LoadedModel& model) {
  const cv::Mat grey(480, 640, CV_8UC3, cv::Scalar(128, 128, 128));
  auto input = models::preprocess(grey, model.file->metadata().preprocessing);
  if (!input) return input.error();
  if (model.file->network().head_kind != models::HeadKind::pose_regressor) {
    auto descriptor = model.engine->encode(*input);
    if (!descriptor) return descriptor.error();
    return {};
  }
  auto branch = model.engine->branch_vector(*input);
  if (!branch) return branch.error();
  for (models::InferenceEngine* engine : {model.engine.get(), model.regress_engine.get()}) {
    if (engine == nullptr) continue;
    auto outputs = engine->regress(*branch, *branch);
    if (!outputs) return outputs.error();
  }
  return {};
}

platform::Result<LoadedModel> load_model(const std::string& path, const models::EngineOptions& engine_options,
                                         std::string_view role) {
  auto file = models::ModelFile::open(path);
  if (!file) return platform::make_error("{} model: {}", role, file.message());
  LoadedModel loaded;
  loaded.file = std::make_unique<models::ModelFile>(std::move(*file));
  auto engine = models::make_engine(*loaded.file, engine_options);
  if (!engine) return platform::make_error("{} model {}: {}", role, path, engine.message());
  loaded.engine = std::move(*engine);
  if (loaded.file->network().head_kind == models::HeadKind::pose_regressor) {
    auto regress_engine = models::make_engine(*loaded.file, engine_options);
    if (!regress_engine) return platform::make_error("{} model {}: {}", role, path, regress_engine.message());
    loaded.regress_engine = std::move(*regress_engine);
  }
  if (auto warm = warm_up(loaded); !warm) return platform::make_error("{} model {}: {}", role, path, warm.message());
  return loaded;
}

}  // namespace

std::uint64_t RunSummary::accepted(Direction direction) const {
  return closures_accepted_by_direction.at(static_cast<std::size_t>(direction));
}

// --- Run state shared by both modes --------------------------------------------------------------

struct Pipeline::Impl {
  LoadedModel place;
  std::optional<LoadedModel> pose;
  std::vector<std::unique_ptr<EventSink>> sinks;
};

namespace {

enum class FrameRead { kFrame, kNone, kEnd };

// The keyframe camera's stereo partner, read alongside it on the capture thread: it keeps the
// partner's latest frame and copies the one taken at a keyframe's time (the copy frees the pool
// buffer for the driver; only keyframes pay for it).
class StereoPartner {
 public:
  StereoPartner() = default;
  StereoPartner(drivers::Camera* camera, TimeNs max_skew_ns, TimeNs wait_ns)
      : camera_(camera), max_skew_ns_(max_skew_ns), wait_ns_(wait_ns) {}

  // Reads partner frames until one is at least as recent as `t_ns` less the skew. A partner that
  // times out, fails a read or ends gives no depth to the keyframes meanwhile; it never stalls
  // the keyframe camera for longer than one wait.
  void advance_to(TimeNs t_ns) {
    if (camera_ == nullptr || ended_) return;
    while (!held_ || held_t_ns_ < t_ns - max_skew_ns_) {
      drivers::Frame frame;
      const auto r = camera_->read(frame, wait_ns_);
      if (r.status == ReadStatus::kEndOfStream) {
        ended_ = true;
        return;
      }
      if (r.status != ReadStatus::kOk) return;
      held_t_ns_ = frame.t_sensor_ns;
      held_ = std::move(frame);
    }
  }
  cv::Mat copy_at(TimeNs t_ns) {
    if (!held_ || std::abs(held_t_ns_ - t_ns) > max_skew_ns_) return {};
    return held_->image().clone();
  }

 private:
  drivers::Camera* camera_ = nullptr;
  TimeNs max_skew_ns_ = 0;
  TimeNs wait_ns_ = 0;
  bool ended_ = false;
  std::optional<drivers::Frame> held_;
  TimeNs held_t_ns_ = 0;
};

// Everything one run owns: the stages, the counters, and the sink side (events, stats, latency).
class Run {
 public:
  Run(const PipelineOptions& options, models::InferenceEngine& place, const models::Preprocessing& place_pre,
      models::InferenceEngine* pose, models::InferenceEngine* pose_regress,
      const models::Preprocessing* pose_pre, std::optional<models::PoseScaling> scaling,
      std::vector<std::unique_ptr<EventSink>>& sinks, std::uint32_t session, platform::TraceWriter* trace,
      ProgressCounters& progress, const std::optional<StereoGeometry>& rig, const Eigen::Vector3d& up_cam)
      : options_(options),
        selector_(options.keyframes),
        encode_(place, place_pre, pose, pose_pre, rig ? &*rig : nullptr, options.verification),
        match_(options.match, options.confidence, static_cast<int>(place.network().output_size()), session,
               options.verification, rig ? &rig->left : nullptr),
        regress_(pose_regress, std::move(scaling), up_cam),
        sinks_(sinks),
        log_(platform::logger("pipeline")),
        profile_(static_cast<TimeNs>(options.latency_budget_ms * static_cast<double>(platform::kNsPerMs))),
        trace_(trace),
        progress_(progress) {
    summary_.session = session;
  }

  // Capture side: a frame becomes a KeyframeJob when odometry says it is due. Owned by the capture
  // thread (threaded) or the caller (stepped).
  std::optional<KeyframeJob> select(drivers::Frame frame, OdometrySource& odometry, TimeNs wait_ns,
                                    StereoPartner& partner) {
    frames_.fetch_add(1);
    progress_.frames.fetch_add(1);
    auto s = odometry.distance_at(frame.t_sensor_ns, wait_ns);
    if (!s) {
      // Without odometry there is no travelled distance, so no keyframe (keyframes are chosen by
      // distance, docs/pipeline.md). Logged once per outage, counted always.
      ++summary_.odometry_unavailable;
      if (odometry_ok_) log_->warn("frame {}: no odometry, not a keyframe candidate: {}", frame.sequence, s.message());
      odometry_ok_ = false;
      return std::nullopt;
    }
    if (!odometry_ok_) log_->info("frame {}: odometry back at s = {:.2f} m", frame.sequence, *s);
    odometry_ok_ = true;
    if (!selector_.offer(*s)) return std::nullopt;
    KeyframeJob job;
    job.ref = {next_keyframe_++, frame.t_sensor_ns, *s, summary_.session};
    job.stamps.capture = frame.t_capture_ns;
    job.stamps.selected = platform::now_ns();
    span("select", job.stamps.capture, job.stamps.selected, job.ref.keyframe);
    job.partner = partner.copy_at(frame.t_sensor_ns);
    job.frame = std::move(frame);
    keyframes_.fetch_add(1);
    progress_.keyframes_selected.fetch_add(1);
    return job;
  }

  // One read of the capture camera: a frame, nothing yet (timeout, or an unreadable frame that is
  // counted and skipped), or the end of a finite source. A failed read after a good frame opens a
  // gap, the next good frame closes it; both are "device" events, so a consumer sees where the
  // camera was missing (the driver itself reconnects with backoff meanwhile).
  FrameRead read_frame(drivers::Camera& camera, drivers::Frame& frame) {
    const auto r = camera.read(frame, kPollNs);
    if (r.status == ReadStatus::kEndOfStream) return FrameRead::kEnd;
    if (r.status == ReadStatus::kOk) {
      // A driver that had no free buffer when a frame came (the consumer held them all) loses it and
      // says so by a gap in the sequence; frames skipped as unreadable are counted already.
      if (last_sequence_ && frame.sequence > *last_sequence_ + 1) {
        const std::uint64_t gap = frame.sequence - *last_sequence_ - 1;
        camera_dropped_.fetch_add(gap > errors_since_frame_ ? gap - errors_since_frame_ : 0);
      }
      last_sequence_ = frame.sequence;
      errors_since_frame_ = 0;
      if (in_gap_) {
        // Between the good frames either side of the gap, both stamped by the capture clock.
        DeviceEvent event{frame.t_capture_ns, camera.name(), options_.camera, "back", {}, 0, gap_errors_};
        event.gap_ms = platform::ns_to_ms(frame.t_capture_ns - last_good_ns_);
        log_->info("camera {}: frames again after {:.0f} ms ({} failed reads)", camera.name(), event.gap_ms,
                   gap_errors_);
        write(to_json_line(event));
        in_gap_ = false;
      }
      last_good_ns_ = frame.t_capture_ns;
      return FrameRead::kFrame;
    }
    if (r.status == ReadStatus::kError) {
      ++summary_.frame_errors;
      ++errors_since_frame_;
      log_->warn("camera {}: {} (skipped)", camera.name(), r.message);
      if (!in_gap_) {
        in_gap_ = true;
        gap_errors_ = 0;
        progress_.device_gaps.fetch_add(1);
        write(to_json_line(DeviceEvent{platform::now_ns(), camera.name(), options_.camera, "lost", r.message, 0, 0}));
      }
      ++gap_errors_;
    }
    return FrameRead::kNone;
  }

  std::optional<EncodedKeyframe> encode(KeyframeJob job) {
    auto encoded = encode_.process(std::move(job));
    if (!encoded) {
      ++summary_.encode_errors;
      progress_.keyframes_done.fetch_add(1);
      log_->warn("{} (skipped)", encoded.message());
      return std::nullopt;
    }
    span("encode", encoded->stamps.encode_start, encoded->stamps.encode_end, encoded->ref.keyframe);
    return std::move(*encoded);
  }

  MatchedKeyframe match(EncodedKeyframe keyframe) {
    auto matched = match_.process(std::move(keyframe));
    span("match", matched.stamps.match_start, matched.stamps.match_end, matched.ref.keyframe);
    return matched;
  }
  MatchedKeyframe finish_match() {
    StageStamps stamps;
    stamps.capture = stamps.match_start = stamps.match_end = platform::now_ns();
    return match_.finish(stamps);
  }
  MatchStage& match_stage() { return match_; }

  // Regress + sinks: the last stage, one thread.
  void regress_and_emit(MatchedKeyframe keyframe, bool is_keyframe) {
    for (const auto& error : regress_.process(keyframe)) log_->warn("pose regression: {}", error);
    if (is_keyframe) span("regress", keyframe.stamps.regress_start, keyframe.stamps.regress_end, keyframe.ref.keyframe);
    const auto latency = latency_breakdown(keyframe.stamps);
    if (is_keyframe) {
      record_latency(latency);
      if (latency.at("total") > options_.latency_budget_ms) ++summary_.deadline_misses;
      ++summary_.keyframes_emitted;
      if (keep_records_) summary_.keyframe_refs.push_back(keyframe.ref);
      if (options_.events.keyframes) {
        KeyframeEvent event;
        event.keyframe = keyframe.ref;
        event.camera = options_.camera;
        event.latency_ms = latency;
        write(to_json_line(event));
      }
    }
    for (auto& closure : keyframe.closures) {
      closure.latency_ms = latency;
      if (map_ != nullptr) {
        std::lock_guard lock(map_mutex_);
        if (auto status = map_->add_loop_closure(closure); !status) map_failure(status.message());
      }
      write(to_json_line(closure));
      ++(closure.accepted ? summary_.closures_accepted : summary_.closures_rejected);
      if (closure.accepted)
        ++summary_.closures_accepted_by_direction.at(static_cast<std::size_t>(closure.direction));
      if (keep_records_) summary_.closures.push_back(closure);
    }
    if (is_keyframe) {
      maybe_stats(keyframe.ref.t_ns);
      progress_.keyframes_done.fetch_add(1);
      const std::uint64_t emitted = summary_.keyframes_emitted;
      if (emitted % kMemorySampleKeyframes == 0) memory_.sample(emitted);
    }
  }

  void finish(std::uint64_t dropped, TimeNs last_t_ns) {
    summary_.frames = frames_.load();
    summary_.keyframes = keyframes_.load();
    summary_.dropped = dropped;
    summary_.camera_dropped = camera_dropped_.load();
    summary_.device_gaps = progress_.device_gaps.load();
    StatsEvent stats = stats_event(last_t_ns);
    write(to_json_line(stats));
    for (auto& sink : sinks_) {
      sink->flush();
      summary_.sink_failures += sink->failures();
    }
    summary_.latency = profile_.report();
    memory_.sample(summary_.keyframes_emitted);
    summary_.memory = memory_.report();
    summary_.database_bytes_per_keyframe = match_.bytes_per_keyframe();
  }

  // Before the first frame (models loaded, map preloaded): the baseline of the memory report.
  void sample_memory_at_start() { memory_.sample(0); }

  // Keyframes are committed from the match thread, loop closures from the sink thread; the store
  // itself is single-threaded, hence the mutex.
  void attach_map(MapStore& map) {
    map_ = &map;
    match_.on_keyframe_added(
        [this](const EncodedKeyframe& kf, std::span<const std::int8_t> codes, float scale) {
          const std::vector<std::uint8_t> geometry = serialise(kf.geometry);
          KeyframeRecord record{{kf.ref.keyframe, kf.ref.session, kf.ref.s_m, kf.ref.t_ns},
                                codes,
                                scale,
                                kf.branch,
                                kf.thumbnail_jpeg,
                                geometry};
          std::lock_guard lock(map_mutex_);
          if (auto status = map_->add_keyframe(record); !status) map_failure(status.message());
        });
  }

  RunSummary& summary() { return summary_; }
  platform::LatencyProfile& profile() { return profile_; }
  void name_thread(std::string_view name) {
    if (trace_ != nullptr) trace_->name_thread(name);
  }
  void set_dropped_source(std::function<std::uint64_t()> dropped) { dropped_now_ = std::move(dropped); }
  void keep_records(bool keep) { keep_records_ = keep; }

 private:
  void span(std::string_view name, TimeNs start, TimeNs end, std::uint64_t keyframe) {
    if (trace_ != nullptr && start > 0 && end >= start) trace_->complete(name, start, end - start, keyframe);
  }

  // A map that stops taking writes (disk full, I/O error) must not stop loop closure: the failure is
  // logged the first time and counted in the summary. mutex held.
  void map_failure(const std::string& message) {
    if (summary_.map_failures++ == 0) log_->error("map {}: {} (the run goes on without storing)", map_->path(), message);
  }

  // Device events come from the capture thread, the rest from the sink stage.
  void write(const std::string& line) {
    std::lock_guard lock(sinks_mutex_);
    for (auto& sink : sinks_) sink->write(line);
  }

  void record_latency(const std::map<std::string, double>& latency) {
    for (const auto& [stage, ms] : latency) {
      const auto ns = static_cast<TimeNs>(ms * static_cast<double>(platform::kNsPerMs));
      if (stage == "total") {
        profile_.record_event(ns);
      } else {
        profile_.record(stage, ns);
      }
    }
  }

  StatsEvent stats_event(TimeNs t_ns) const {
    StatsEvent stats;
    stats.t_ns = t_ns;
    stats.frames = frames_.load();
    stats.keyframes = keyframes_.load();
    stats.dropped = dropped_now_ ? dropped_now_() : summary_.dropped;
    stats.camera_dropped = camera_dropped_.load();
    stats.deadline_misses = summary_.deadline_misses;
    stats.loop_closures_accepted = summary_.closures_accepted;
    stats.loop_closures_rejected = summary_.closures_rejected;
    return stats;
  }

  void maybe_stats(TimeNs t_ns) {
    if (options_.events.stats_interval_s <= 0) return;
    const auto interval = static_cast<TimeNs>(options_.events.stats_interval_s * 1e9);
    if (last_stats_ns_ == 0) last_stats_ns_ = t_ns;
    if (t_ns - last_stats_ns_ < interval) return;
    last_stats_ns_ = t_ns;
    write(to_json_line(stats_event(t_ns)));
  }

  const PipelineOptions& options_;
  KeyframeSelector selector_;
  EncodeStage encode_;
  MatchStage match_;
  RegressStage regress_;
  std::vector<std::unique_ptr<EventSink>>& sinks_;
  std::mutex sinks_mutex_;
  std::shared_ptr<spdlog::logger> log_;
  RunSummary summary_;
  std::uint64_t next_keyframe_ = 0;
  // Written by the capture thread, read by the sink thread's stats events.
  std::atomic<std::uint64_t> frames_{0};
  std::atomic<std::uint64_t> keyframes_{0};
  bool odometry_ok_ = true;
  TimeNs last_stats_ns_ = 0;
  platform::LatencyProfile profile_;
  platform::MemorySampler memory_;  // the sink stage's (and, before and after, the caller's)
  platform::TraceWriter* trace_;
  std::function<std::uint64_t()> dropped_now_;
  ProgressCounters& progress_;
  // Capture thread only: the current camera gap.
  bool keep_records_ = true;
  bool in_gap_ = false;
  std::uint64_t gap_errors_ = 0;
  std::optional<std::uint64_t> last_sequence_;
  std::uint64_t errors_since_frame_ = 0;
  std::atomic<std::uint64_t> camera_dropped_{0};  // written by capture, read by the sinks' stats
  TimeNs last_good_ns_ = 0;
  MapStore* map_ = nullptr;
  std::mutex map_mutex_;
};

}  // namespace

bool made_progress(const Progress& before, const Progress& now) {
  return now.frames > before.frames && now.keyframes_settled >= before.keyframes_selected;
}

void ProgressCounters::reset() {
  for (auto* counter : {&frames, &keyframes_selected, &keyframes_done, &keyframes_dropped, &device_gaps}) {
    counter->store(0);
  }
}

Progress Pipeline::progress() const {
  return {progress_.frames.load(), progress_.keyframes_selected.load(),
          progress_.keyframes_done.load() + progress_.keyframes_dropped.load(), progress_.device_gaps.load()};
}

std::string use_recording_rig(const drivers::recording::RecordingInfo& info, int camera, RunInputs& inputs) {
  if (camera < 0 || camera >= static_cast<int>(info.cameras.size())) return "no such camera";
  const auto& left = info.cameras[static_cast<std::size_t>(camera)];
  inputs.camera_model = PinholeCamera{left.fx, left.fy, left.cx, left.cy, left.distortion};
  inputs.up_cam = models::up_in_camera(left.T_vehicle_cam);
  inputs.stereo_partner = -1;
  for (const auto& pair : info.stereo) {
    if (pair.left != left.name) continue;
    int right_index = -1;
    for (std::size_t i = 0; i < info.cameras.size(); ++i) {
      if (info.cameras[i].name == pair.right) right_index = static_cast<int>(i);
    }
    if (right_index < 0) return fmt::format("stereo partner '{}' is not a camera", pair.right);
    const auto& right = info.cameras[static_cast<std::size_t>(right_index)];
    const auto T_left_right = left.T_vehicle_cam.inverse() * right.T_vehicle_cam;
    const bool same_intrinsics = left.width == right.width && left.height == right.height &&
                                 left.fx == right.fx && left.fy == right.fy && left.cx == right.cx &&
                                 left.cy == right.cy;
    const bool undistorted = std::ranges::all_of(left.distortion, [](double k) { return k == 0; }) &&
                             std::ranges::all_of(right.distortion, [](double k) { return k == 0; });
    const bool along_x = platform::rotation_angle(T_left_right.q, Eigen::Quaterniond::Identity()) < 1e-3 &&
                         std::abs(T_left_right.t.y()) < 1e-3 && std::abs(T_left_right.t.z()) < 1e-3 &&
                         T_left_right.t.x() > 0;
    if (!same_intrinsics || !undistorted || !along_x) {
      return fmt::format(
          "stereo pair {}/{} is not rectified (same intrinsics, no distortion, partner along +x)", pair.left,
          pair.right);
    }
    inputs.stereo_partner = right_index;
    inputs.stereo_baseline_m = T_left_right.t.x();
    return "";
  }
  return fmt::format("camera '{}' has no stereo partner in the recording", left.name);
}

platform::Result<std::string> use_rig_file(const std::string& path, const std::vector<std::string>& names,
                                           int camera, RunInputs& inputs) {
  const auto text = platform::read_file(path);
  if (!text) return platform::make_error("{}: cannot read the rig calibration", path);
  auto info = drivers::recording::parse_recording_yaml(*text, path);
  if (!info) return info.error();
  // The file's cameras in the live order, so indices agree with RunInputs::cameras.
  drivers::recording::RecordingInfo live = *info;
  live.cameras.clear();
  for (const auto& name : names) {
    const auto found = std::ranges::find_if(info->cameras, [&](const auto& c) { return c.name == name; });
    if (found == info->cameras.end()) {
      return platform::make_error(
          "{}: no calibration for camera '{}' (cameras: expected one entry named as each "
          "[cameras.<name>] section)",
          path, name);
    }
    live.cameras.push_back(*found);
  }
  return use_recording_rig(live, camera, inputs);
}

Pipeline::Pipeline(PipelineOptions options) : options_(std::move(options)), impl_(std::make_unique<Impl>()) {}
Pipeline::~Pipeline() = default;

platform::Result<std::unique_ptr<Pipeline>> Pipeline::create(PipelineOptions options) {
  if (options.models.place.empty()) {
    return platform::make_error("no place model: set [models] place in the config or pass --model");
  }
  std::unique_ptr<Pipeline> pipeline(new Pipeline(std::move(options)));
  const auto& o = pipeline->options_;
  // The stages are the pipeline's threads. OpenCV's own pool (features, PnP, resizing) would
  // compete with the inference engine's threads for the same cores: one geometric verification try
  // took 5.0 ms with it and 2.2 ms without it (2 cores, docs/verification.md).
  cv::setNumThreads(1);
  auto place = load_model(o.models.place, o.models.engine, "place");
  if (!place) return place.error();
  if (place->file->network().head_kind == models::HeadKind::pose_regressor) {
    return platform::make_error("place model {}: is a pose regressor; expected a place-recognition model",
                                o.models.place);
  }
  pipeline->impl_->place = std::move(*place);
  if (!o.models.pose.empty()) {
    auto pose = load_model(o.models.pose, o.models.engine, "pose");
    if (!pose) return pose.error();
    if (pose->file->network().head_kind != models::HeadKind::pose_regressor) {
      return platform::make_error("pose model {}: expected a pose regressor", o.models.pose);
    }
    pipeline->impl_->pose = std::move(*pose);
  }
  auto& sinks = pipeline->impl_->sinks;
  if (!o.events.file.empty()) {
    auto sink = open_file_sink(o.events.file);
    if (!sink) return sink.error();
    sinks.push_back(std::move(*sink));
  }
  if (o.events.to_stdout) sinks.push_back(make_stdout_sink());
  if (!o.events.udp.empty()) {
    auto sink = open_udp_sink(o.events.udp_host, o.events.udp_port);
    if (!sink) return sink.error();
    sinks.push_back(std::move(*sink));
  }
  return pipeline;
}

void Pipeline::add_sink(std::unique_ptr<EventSink> sink) { impl_->sinks.push_back(std::move(sink)); }

std::string Pipeline::describe_engines() const {
  std::string out = "place: " + impl_->place.engine->describe();
  if (impl_->pose) out += "; pose: " + impl_->pose->engine->describe();
  return out;
}

platform::Result<RunSummary> Pipeline::run(const RunInputs& inputs, RunMode mode) {
  stop_.store(false);
  progress_.reset();
  if (options_.camera >= static_cast<int>(inputs.cameras.size())) {
    return platform::make_error("pipeline.camera = {}: the input has {} camera(s)", options_.camera,
                                inputs.cameras.size());
  }
  const auto& signals = options_.odometry.signals.empty() ? inputs.signals : options_.odometry.signals;
  auto decoder = drivers::odometry::OdometryDecoder::create(signals, options_.odometry.options);
  if (!decoder) return platform::make_error("odometry: {}", decoder.message());
  OdometrySource odometry(std::move(*decoder), static_cast<int>(inputs.buses.size()));

  std::unique_ptr<platform::TraceWriter> trace;
  if (!inputs.trace_file.empty()) {
    auto opened = platform::TraceWriter::open(inputs.trace_file);
    if (!opened) return opened.error();
    trace = std::move(*opened);
  }

  // The map gives this session its id and the keyframes of the earlier ones.
  std::optional<MapStore> map;
  std::uint32_t session = 1;
  KeyframeDatabase earlier(static_cast<int>(impl_->place.engine->network().output_size()));
  std::vector<std::vector<float>> earlier_branches;
  std::vector<KeyframeGeometry> earlier_geometry;
  if (!options_.map.empty()) {
    auto opened = MapStore::open(options_.map);
    if (!opened) return opened.error();
    map.emplace(std::move(*opened));
    auto id = map->begin_session(inputs.name, "", "place model " + impl_->place.file->label());
    if (!id) return platform::make_error("map {}: {}", options_.map, id.message());
    session = *id;
    auto loaded = map->load_keyframes(earlier, {session}, &earlier_branches, &earlier_geometry);
    if (!loaded) return platform::make_error("map {}: {}", options_.map, loaded.message());
    platform::logger("pipeline")->info("map {}: session {}, {} keyframes of {} earlier session(s) loaded",
                                       options_.map, session, loaded->total, loaded->keyframes_per_session.size());
  }

  const auto& place_file = *impl_->place.file;
  const models::ModelFile* pose_file = impl_->pose ? impl_->pose->file.get() : nullptr;
  // Verification needs the keyframe camera's calibration; depth needs its stereo partner too.
  std::optional<StereoGeometry> rig;
  if (inputs.camera_model) {
    rig = StereoGeometry{*inputs.camera_model, 0.0};
    if (inputs.stereo_partner >= 0 && inputs.stereo_partner < static_cast<int>(inputs.cameras.size()) &&
        inputs.stereo_partner != options_.camera) {
      rig->baseline_m = inputs.stereo_baseline_m;
    }
  }
  if (options_.verification.enabled && (!rig || rig->baseline_m <= 0)) {
    platform::logger("pipeline")
        ->warn("verification: {}; candidates are judged by confidence sharing alone",
               !rig ? "no calibration for the keyframe camera"
                    : "no stereo partner, so no 3-D points to verify against");
  }
  StereoPartner partner;
  if (rig && rig->baseline_m > 0) {
    // Replaying fast, the partner's frame is always there to read; live, it arrives within a few ms.
    partner = StereoPartner(inputs.cameras[static_cast<std::size_t>(inputs.stereo_partner)],
                            inputs.stereo_max_skew_ns,
                            inputs.as_fast_as_possible ? kPollNs : 20 * platform::kNsPerMs);
  }
  Run run(options_, *impl_->place.engine, place_file.metadata().preprocessing,
          impl_->pose ? impl_->pose->engine.get() : nullptr,
          impl_->pose ? impl_->pose->regress_engine.get() : nullptr,
          pose_file != nullptr ? &pose_file->metadata().preprocessing : nullptr,
          pose_file != nullptr ? pose_file->metadata().pose_scaling : std::nullopt, impl_->sinks, session,
          trace.get(), progress_, rig, inputs.up_cam);
  run.keep_records(inputs.keep_records);
  run.summary().preloaded_keyframes = earlier.size();
  run.match_stage().preload(earlier, std::move(earlier_branches), std::move(earlier_geometry));
  if (map) run.attach_map(*map);
  drivers::Camera& camera = *inputs.cameras[static_cast<std::size_t>(options_.camera)];
  TimeNs last_t_ns = 0;
  run.sample_memory_at_start();

  if (mode == RunMode::kStepped) {
    // One thread, in time order: before each frame, feed CAN until the speed signal covers it.
    std::vector<bool> bus_open(inputs.buses.size(), true);
    std::vector<TimeNs> bus_time(inputs.buses.size(), INT64_MIN);
    auto feed_until = [&](TimeNs t_ns) {
      for (std::size_t i = 0; i < inputs.buses.size(); ++i) {
        while (bus_open[i] && bus_time[i] < t_ns && !stop_.load()) {
          drivers::CanFrame can;
          const auto r = inputs.buses[i].second->read(can, kPollNs);
          if (r.status == ReadStatus::kEndOfStream) {
            bus_open[i] = false;
            odometry.finish_input();
          } else if (r.status == ReadStatus::kOk) {
            bus_time[i] = can.t_ns;
            odometry.add(can, inputs.buses[i].first);
          }
        }
      }
    };
    while (!stop_.load()) {
      drivers::Frame frame;
      const auto got = run.read_frame(camera, frame);
      if (got == FrameRead::kEnd) break;
      if (got == FrameRead::kNone) continue;
      last_t_ns = frame.t_sensor_ns;
      // Feed one frame past the camera frame so interpolation has both neighbours.
      feed_until(frame.t_sensor_ns + 1);
      partner.advance_to(frame.t_sensor_ns);
      auto job = run.select(std::move(frame), odometry, 0, partner);
      if (!job) continue;
      auto encoded = run.encode(std::move(*job));
      if (!encoded) continue;
      run.regress_and_emit(run.match(std::move(*encoded)), true);
    }
    run.regress_and_emit(run.finish_match(), false);
    feed_until(INT64_MAX);
    run.finish(0, last_t_ns);
  } else {
    const auto policy = queue_policy(options_.queue_mode, inputs.as_fast_as_possible);
    const auto capacity = static_cast<std::size_t>(options_.queue_capacity);
    platform::BoundedQueue<KeyframeJob> encode_queue(capacity, policy);
    platform::BoundedQueue<EncodedKeyframe> match_queue(capacity, policy);
    platform::BoundedQueue<MatchedKeyframe> regress_queue(capacity, policy);
    run.set_dropped_source(
        [&] { return encode_queue.dropped() + match_queue.dropped() + regress_queue.dropped(); });
    std::atomic<TimeNs> last_frame_t{0};
    // Hands an item to the next stage and samples that queue's depth for the latency report.
    auto forward = [&](auto& queue, std::string_view name, auto item) {
      queue.push(std::move(item));
      run.profile().record_queue_depth(name, queue.size());
      // Keyframes a drop-oldest queue let go have left the pipeline too (Progress); the sum only grows.
      const std::uint64_t dropped = encode_queue.dropped() + match_queue.dropped() + regress_queue.dropped();
      std::uint64_t seen = progress_.keyframes_dropped.load();
      while (dropped > seen && !progress_.keyframes_dropped.compare_exchange_weak(seen, dropped)) {
      }
    };
    {
      std::vector<std::jthread> threads;
      for (const auto& [interface, bus] : inputs.buses) {
        threads.emplace_back([&, interface = interface, bus = bus] {
          drivers::CanFrame can;
          while (!stop_.load()) {
            const auto r = bus->read(can, kPollNs);
            if (r.status == ReadStatus::kEndOfStream) break;
            if (r.status == ReadStatus::kOk) odometry.add(can, interface);
          }
          odometry.finish_input();
        });
      }
      threads.emplace_back([&] {  // capture + keyframe selection
        run.name_thread("capture");
        while (!stop_.load()) {
          drivers::Frame frame;
          const auto got = run.read_frame(camera, frame);
          if (got == FrameRead::kEnd) break;
          if (got == FrameRead::kNone) continue;
          last_frame_t.store(frame.t_sensor_ns);
          // Live, odometry lags a frame by at most a CAN period; replaying fast, the CAN thread may
          // be anywhere, and waiting for it is what keeps the run reproducible.
          const TimeNs wait = inputs.as_fast_as_possible ? -1 : options_.odometry.options.stale_timeout_ns;
          partner.advance_to(frame.t_sensor_ns);
          if (auto job = run.select(std::move(frame), odometry, wait, partner)) {
            forward(encode_queue, "encode", std::move(*job));
          }
        }
        encode_queue.close();
      });
      threads.emplace_back([&] {
        run.name_thread("encode");
        while (auto job = encode_queue.pop()) {
          if (auto encoded = run.encode(std::move(*job))) forward(match_queue, "match", std::move(*encoded));
        }
        match_queue.close();
      });
      threads.emplace_back([&] {
        run.name_thread("match");
        while (auto encoded = match_queue.pop()) forward(regress_queue, "regress", run.match(std::move(*encoded)));
        regress_queue.push(run.finish_match());
        regress_queue.close();
      });
      threads.emplace_back([&] {
        run.name_thread("regress+sinks");
        while (auto matched = regress_queue.pop()) {
          const bool is_keyframe = matched->stamps.encode_start != 0;
          run.regress_and_emit(std::move(*matched), is_keyframe);
        }
      });
    }  // all threads joined
    last_t_ns = last_frame_t.load();
    run.profile().count_drop("encode", encode_queue.dropped());
    run.profile().count_drop("match", match_queue.dropped());
    run.profile().count_drop("regress", regress_queue.dropped());
    run.finish(encode_queue.dropped() + match_queue.dropped() + regress_queue.dropped(), last_t_ns);
    auto& report = run.summary().queue_report;
    for (const auto& [name, high, dropped] :
         {std::tuple{"encode", encode_queue.high_water(), encode_queue.dropped()},
          std::tuple{"match", match_queue.high_water(), match_queue.dropped()},
          std::tuple{"regress", regress_queue.high_water(), regress_queue.dropped()}}) {
      report.push_back(fmt::format("{}: capacity {}, policy {}, high water {}, dropped {}", name, capacity,
                                   platform::to_string(policy), high, dropped));
    }
  }
  run.summary().distance_m = odometry.total_distance_m();
  if (trace) {
    if (auto status = trace->close(); !status) return status.error();
  }
  return std::move(run.summary());
}

}  // namespace retrace::pipeline
