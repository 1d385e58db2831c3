#include "pipeline/pipeline.h"

#include <algorithm>
#include <functional>
#include <mutex>
#include <numbers>
#include <optional>
#include <thread>
#include <variant>

#include <fmt/format.h>
#include <fmt/ranges.h>
#include <opencv2/core.hpp>

#include "drivers/camera/undistortion.h"
#include "models/engine.h"
#include "models/pose_scaling.h"
#include "models/preprocess.h"
#include "pipeline/keyframe_selector.h"
#include "pipeline/map_store.h"
#include "pipeline/odometry_source.h"
#include "pipeline/run_state.h"
#include "pipeline/stages.h"
#include "platform/bounded_queue.h"
#include "platform/file_io.h"
#include "platform/log.h"
#include "platform/realtime.h"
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
  if (model.file->network().head_kind != models::HeadKind::kPoseRegressor) {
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
  if (loaded.file->network().head_kind == models::HeadKind::kPoseRegressor) {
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

// The live counters behind Pipeline::progress(), updated by the stage threads of a run and read
// from any thread (docs/architecture.md, "Threads, ownership and who writes what").
struct ProgressCounters {
  std::atomic<std::uint64_t> frames{0};
  std::atomic<std::uint64_t> keyframes_selected{0};
  std::atomic<std::uint64_t> keyframes_done{0};     // emitted or failed to encode
  std::atomic<std::uint64_t> keyframes_dropped{0};  // by drop-oldest queues
  std::atomic<std::uint64_t> device_gaps{0};
  std::atomic<std::uint64_t> map_pending{0};  // map items waiting in the backlog (a failing disk)
  std::atomic<std::uint64_t> map_lost{0};
  void reset();
};

// A model file as it was when it was loaded, watched by the capture thread (Run::watch_model_files).
struct WatchedModelFile {
  std::string role;  // "place", "pose"
  std::string path;
  platform::FileIdentity loaded;
  bool reported = false;
};

struct Pipeline::Impl {
  ProgressCounters progress;
  LoadedModel place;
  std::optional<LoadedModel> pose;
  std::vector<std::unique_ptr<EventSink>> sinks;
  std::vector<WatchedModelFile> model_files;
};

namespace {

enum class FrameRead { kFrame, kNone, kEnd };

// A camera read alongside the keyframe camera on the capture thread (its stereo partner, or
// another camera of the rig, docs/rigs.md): it keeps the camera's latest frame and copies the one
// taken at a keyframe's time (the copy frees the pool buffer for the driver; only keyframes pay
// for it).
// Its faults are reported like the keyframe camera's: a failed read opens a gap ("device" event
// "lost"), the next good frame closes it ("back"), and the run's summary counts them per camera.
class SyncedCamera {
 public:
  using Report = std::function<void(const DeviceEvent&)>;
  SyncedCamera() = default;
  SyncedCamera(drivers::Camera* camera, int index, TimeNs max_skew_ns, TimeNs wait_ns, Report report)
      : camera_(camera),
        index_(index),
        max_skew_ns_(max_skew_ns),
        wait_ns_(wait_ns),
        report_(std::move(report)),
        gaps_(std::make_unique<CameraGapTracker>()) {}
  int index() const { return index_; }
  bool active() const { return camera_ != nullptr; }
  RigCameraCounts counts() const {
    if (camera_ == nullptr) return {};
    return {index_, camera_->name(), gaps_->frame_errors(), gaps_->camera_dropped(), keyframes_without_};
  }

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
      if (r.status == ReadStatus::kError) {
        if (gaps_->on_error() && report_) {
          report_(DeviceEvent{platform::now_ns(), camera_->name(), index_, "lost", r.message, 0, 0});
        }
        return;
      }
      if (r.status != ReadStatus::kOk) return;
      if (const auto closed = gaps_->on_frame(frame.sequence, frame.t_capture_ns); closed && report_) {
        report_(DeviceEvent{
            frame.t_capture_ns, camera_->name(), index_, "back", {}, closed->gap_ms, closed->errors});
      }
      held_t_ns_ = frame.t_sensor_ns;
      held_ = std::move(frame);
    }
  }
  // The frame taken at the keyframe's time `t_ns` (a copy), or empty: counted as a keyframe without it.
  cv::Mat copy_at(TimeNs t_ns) {
    if (!held_ || std::abs(held_t_ns_ - t_ns) > max_skew_ns_) {
      if (camera_ != nullptr) ++keyframes_without_;
      return {};
    }
    return held_->image().clone();
  }

 private:
  drivers::Camera* camera_ = nullptr;
  int index_ = -1;
  TimeNs max_skew_ns_ = 0;
  TimeNs wait_ns_ = 0;
  bool ended_ = false;
  std::optional<drivers::Frame> held_;
  TimeNs held_t_ns_ = 0;
  Report report_;
  std::unique_ptr<CameraGapTracker> gaps_;  // a pointer: the tracker's atomic counter does not move
  std::uint64_t keyframes_without_ = 0;
};

// The last stage's input after the final keyframe: the verdicts MatchStage::finish settled at the end
// of the input. It is not a keyframe (no keyframe event, latency record or stats of its own), and
// nothing follows it.
struct EndOfStream {
  MatchedKeyframe settled;
};
using RegressItem = std::variant<MatchedKeyframe, EndOfStream>;

// Whether any closure of this run can carry the regressor's pose. With verification gating (a
// calibrated keyframe camera), a same-direction closure is published only with its PnP pose, and an
// opposite-view one only when verification.opposite = "accept"; otherwise the regressor's output
// would be thrown away, so the encode stage does not compute the branch vectors it needs (a second
// backbone pass per keyframe: half the encode time with VGG16, docs/benchmarks.md). Keyframes of
// such a run carry no branch vector in the map either.
bool regressor_publishes(const PipelineOptions& options, const std::optional<StereoGeometry>& rig) {
  const bool gating = options.verification.enabled && rig.has_value();
  return !gating || options.verification.accept_opposite;
}

// One run over the stages, in two parts with their own threads: the capture side (frames, gaps,
// keyframe selection) and the sink side (regress, events, counters, stats, memory samples). The
// stages in between are called through encode() and match(); the runners below drive them.
class Run {
 public:
  Run(const PipelineOptions& options, models::InferenceEngine& place, const models::Preprocessing& place_pre,
      models::InferenceEngine* pose, models::InferenceEngine* pose_regress,
      const models::Preprocessing* pose_pre, std::optional<models::PoseScaling> scaling,
      std::vector<std::unique_ptr<EventSink>>& sinks, std::uint32_t session, platform::TraceWriter* trace,
      ProgressCounters& progress, const std::optional<StereoGeometry>& rig, const Eigen::Vector3d& up_cam)
      : options_(options),
        selector_(options.keyframes),
        encode_(place, place_pre, regressor_publishes(options, rig) ? pose : nullptr, pose_pre,
                rig ? &*rig : nullptr, options.verification),
        match_(options.match, options.confidence, static_cast<int>(place.network().output_size()), session,
               options.verification, rig ? &rig->left : nullptr),
        regress_(pose_regress, std::move(scaling), up_cam),
        events_(sinks),
        stats_timer_(options.events.stats_interval_s),
        log_(platform::logger("pipeline")),
        profile_(static_cast<TimeNs>(options.latency_budget_ms * static_cast<double>(platform::kNsPerMs))),
        trace_(trace),
        progress_(progress) {
    summary_.session = session;
  }

  // --- Capture side: owned by the capture thread (threaded) or the caller (stepped) ---

  // A frame becomes a KeyframeJob when odometry says it is due.
  std::optional<KeyframeJob> select(drivers::Frame frame, OdometrySource& odometry, TimeNs wait_ns,
                                    SyncedCamera& partner, std::vector<SyncedCamera>& views) {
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
    job.ref = {next_keyframe_++, frame.t_sensor_ns, *s,
               summary_.session, options_.camera,   odometry.yaw_at(frame.t_sensor_ns)};
    job.stamps.capture = frame.t_capture_ns;
    job.stamps.selected = platform::now_ns();
    span("select", job.stamps.capture, job.stamps.selected, job.ref.keyframe);
    job.partner = partner.copy_at(frame.t_sensor_ns);
    for (auto& view : views) {
      // A view missing at this time (a gap, more skew than allowed) leaves the keyframe without it.
      if (cv::Mat image = view.copy_at(frame.t_sensor_ns); !image.empty())
        job.views.push_back({view.index(), std::move(image)});
    }
    job.frame = std::move(frame);
    keyframes_.fetch_add(1);
    progress_.keyframes_selected.fetch_add(1);
    return job;
  }

  // One read of the capture camera: a frame, nothing yet (timeout, or an unreadable frame that is
  // counted and skipped), or the end of a finite source. The gaps between good frames are "device"
  // events (CameraGapTracker), so a consumer sees where the camera was missing (the driver itself
  // reconnects with backoff meanwhile).
  // A synced camera's gap (the stereo partner, a rig's other camera): logged, counted, emitted.
  void report_device(const DeviceEvent& event) {
    if (event.status == "lost") {
      log_->warn("camera {}: {} (its view is missing from keyframes meanwhile)", event.device, event.message);
      progress_.device_gaps.fetch_add(1);
    } else {
      log_->info("camera {}: frames again after {:.0f} ms ({} failed reads)", event.device, event.gap_ms,
                 event.errors);
    }
    events_.write(to_json_line(event));
  }

  // A model file replaced, rewritten or removed on disk under the run (a package upgrade, a `cp`
  // onto it): the run goes on with the model it loaded, which it holds in memory (models/model_file.h),
  // since a new place model's descriptors would not match the database's; a `device` event and the
  // log say so once per file, and a restart loads the new one (docs/reliability.md).
  void watch_model_files(std::vector<WatchedModelFile>* files) { model_files_ = files; }

  FrameRead read_frame(drivers::Camera& camera, drivers::Frame& frame) {
    check_model_files();
    const auto r = camera.read(frame, kPollNs);
    if (r.status == ReadStatus::kEndOfStream) return FrameRead::kEnd;
    if (r.status == ReadStatus::kOk) {
      if (const auto closed = gaps_.on_frame(frame.sequence, frame.t_capture_ns)) {
        DeviceEvent event{frame.t_capture_ns, camera.name(), options_.camera, "back", {}, 0, closed->errors};
        event.gap_ms = closed->gap_ms;
        log_->info("camera {}: frames again after {:.0f} ms ({} failed reads)", camera.name(), event.gap_ms,
                   closed->errors);
        events_.write(to_json_line(event));
      }
      return FrameRead::kFrame;
    }
    if (r.status == ReadStatus::kError) {
      log_->warn("camera {}: {} (skipped)", camera.name(), r.message);
      if (gaps_.on_error()) {
        progress_.device_gaps.fetch_add(1);
        events_.write(to_json_line(
            DeviceEvent{platform::now_ns(), camera.name(), options_.camera, "lost", r.message, 0, 0}));
      }
    }
    return FrameRead::kNone;
  }

  void check_model_files() {
    const TimeNs now = platform::now_ns();
    if (model_files_ == nullptr || now < next_model_check_ns_) return;
    next_model_check_ns_ = now + platform::kNsPerSecond;
    for (auto& file : *model_files_) {
      if (file.reported) continue;
      const platform::FileIdentity on_disk = platform::file_identity(file.path);
      if (on_disk == file.loaded) continue;
      file.reported = true;
      const std::string message =
          fmt::format("{}: the {} model file was {} on disk since it was loaded; this run goes on with the model "
                      "it loaded, a restart loads the new one",
                      file.path, file.role, platform::describe_change(file.loaded, on_disk));
      log_->warn("{}", message);
      events_.write(to_json_line(DeviceEvent{now, "model:" + file.role, -1, "changed", message, 0, 0}));
    }
  }

  // --- The stages in between ---

  std::optional<EncodedKeyframe> encode(KeyframeJob job) {
    auto encoded = encode_.process(std::move(job));
    if (!encoded) {
      ++encode_errors_;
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
  // After the last keyframe has been matched.
  EndOfStream finish_match() {
    StageStamps stamps;
    stamps.capture = stamps.match_start = stamps.match_end = platform::now_ns();
    return {match_.finish(stamps)};
  }
  MatchStage& match_stage() { return match_; }
  EncodeStage& encode_stage() { return encode_; }

  // --- Sink side: regress + sinks, the last stage, one thread ---

  void regress_and_emit(RegressItem item) {
    if (auto* keyframe = std::get_if<MatchedKeyframe>(&item)) {
      emit(*keyframe, true);
    } else {
      emit(std::get<EndOfStream>(item).settled, false);
    }
  }

  // After the last item: the final stats event, the sinks flushed, the summary completed.
  void finish(TimeNs last_t_ns) {
    summary_.frames = frames_.load();
    summary_.keyframes = keyframes_.load();
    summary_.frame_errors = gaps_.frame_errors();
    summary_.encode_errors = encode_errors_;
    summary_.dropped = dropped();
    summary_.camera_dropped = gaps_.camera_dropped();
    summary_.device_gaps = progress_.device_gaps.load();
    if (auto health = map_.finish()) events_.write(to_json_line(*health));
    events_.write(to_json_line(stats_event(last_t_ns)));
    const EventEmitter::Counts sinks = events_.flush();
    summary_.sink_failures += sinks.failures;
    summary_.events_written_late = sinks.written_late;
    summary_.events_lost = sinks.lost + sinks.pending;  // what still waits at the end is lost with the run
    const WriterHealth map = map_.health();
    summary_.map_failures = map.failed_writes;
    summary_.map_written_late = map.written_late;
    summary_.map_lost = map.lost;
    summary_.latency = profile_.report();
    memory_.sample(summary_.keyframes_emitted);
    summary_.memory = memory_.report();
    summary_.database_bytes_per_keyframe = match_.bytes_per_keyframe();
  }

  // Before the first frame (models loaded, map preloaded): the baseline of the memory report.
  void sample_memory_at_start() { memory_.sample(0); }

  // Keyframes are committed from the match stage (MatchStage::on_keyframe_added), loop closures
  // from the sink side.
  void attach_map(MapStore& map) {
    map_.attach(map);
    match_.on_keyframe_added([this](const EncodedKeyframe& kf, std::span<const MatchStage::AddedRow> rows) {
      // rows[0] is the keyframe camera's; the rest are a rig's further views (docs/rigs.md).
      std::vector<std::vector<std::uint8_t>> geometry;
      for (const auto& row : rows) geometry.push_back(serialise(*row.geometry));
      std::vector<ViewRecord> views;
      for (std::size_t i = 1; i < rows.size(); ++i) {
        views.push_back({rows[i].camera, rows[i].codes, rows[i].scale, geometry[i]});
      }
      KeyframeRecord record{{kf.ref.keyframe, kf.ref.session, kf.ref.s_m, kf.ref.t_ns, kf.ref.camera},
                            rows[0].codes,
                            rows[0].scale,
                            kf.branch,
                            kf.thumbnail_jpeg,
                            geometry[0],
                            views,
                            rows[0].odometry};
      report_map(map_.add_keyframe(record));
    });
  }

  RunSummary& summary() { return summary_; }
  platform::LatencyProfile& profile() { return profile_; }
  // Names the calling thread in the trace and gives it its role's [realtime] CPUs and priority.
  // create() checked that they may be applied; a refusal now (the system changed) is logged, and
  // the run goes on as it can.
  void enter_thread(std::string_view name, std::string_view role) {
    if (trace_ != nullptr) trace_->name_thread(name);
    if (auto applied = platform::apply_to_this_thread(options_.realtime, role); !applied) {
      log_->warn("thread {}: {}", name, applied.message());
    }
  }
  // Items the queues between the stages dropped so far (none stepped), from any thread.
  void set_dropped_source(std::function<std::uint64_t()> dropped) { dropped_source_ = std::move(dropped); }
  void keep_records(bool keep) { keep_records_ = keep; }

 private:
  std::uint64_t dropped() const { return dropped_source_ ? dropped_source_() : 0; }

  std::vector<WatchedModelFile>* model_files_ = nullptr;  // the capture thread's
  TimeNs next_model_check_ns_ = 0;

  void span(std::string_view name, TimeNs start, TimeNs end, std::uint64_t keyframe) {
    if (trace_ != nullptr && start > 0 && end >= start) trace_->complete(name, start, end - start, keyframe);
  }

  void emit(MatchedKeyframe& keyframe, bool is_keyframe) {
    for (const auto& error : regress_.process(keyframe)) log_->warn("pose regression: {}", error.message);
    if (is_keyframe)
      span("regress", keyframe.stamps.regress_start, keyframe.stamps.regress_end, keyframe.ref.keyframe);
    const auto latency = latency_breakdown(keyframe.stamps);
    if (is_keyframe) emit_keyframe(keyframe.ref, latency);
    for (auto& closure : keyframe.closures) emit_closure(closure, latency);
    if (is_keyframe) after_keyframe(keyframe.ref.t_ns);
  }

  void emit_keyframe(const KeyframeRef& ref, const std::map<std::string, double>& latency) {
    record_latency(latency);
    if (latency.at("total") > options_.latency_budget_ms) ++summary_.deadline_misses;
    ++summary_.keyframes_emitted;
    if (keep_records_) summary_.keyframe_refs.push_back(ref);
    if (options_.events.keyframes) {
      KeyframeEvent event;
      event.keyframe = ref;
      event.camera = options_.camera;
      if (options_.cameras.size() > 1)
        event.views.assign(options_.cameras.begin() + 1, options_.cameras.end());
      event.latency_ms = latency;
      events_.write(to_json_line(event));
    }
  }

  // A change of the map's health is an event; its backlog and losses are live counters (the
  // service's STATUS= line).
  void report_map(const std::optional<WriterHealth>& health) {
    if (health) events_.write(to_json_line(*health));
    if (!map_.attached()) return;
    const WriterHealth now = map_.health();
    progress_.map_pending.store(now.pending);
    progress_.map_lost.store(now.lost);
  }

  void emit_closure(LoopClosureEvent& closure, const std::map<std::string, double>& latency) {
    closure.latency_ms = latency;
    report_map(map_.add_loop_closure(closure));
    events_.write(to_json_line(closure));
    ++(closure.accepted ? summary_.closures_accepted : summary_.closures_rejected);
    if (closure.accepted)
      ++summary_.closures_accepted_by_direction.at(static_cast<std::size_t>(closure.direction));
    if (keep_records_) summary_.closures.push_back(closure);
  }

  // Periodic stats, the keyframe's progress, a memory sample every kMemorySampleKeyframes.
  void after_keyframe(TimeNs t_ns) {
    if (stats_timer_.due(t_ns)) events_.write(to_json_line(stats_event(t_ns)));
    progress_.keyframes_done.fetch_add(1);
    const std::uint64_t emitted = summary_.keyframes_emitted;
    if (emitted % kMemorySampleKeyframes == 0) memory_.sample(emitted);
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
    stats.dropped = dropped();
    stats.camera_dropped = gaps_.camera_dropped();
    stats.deadline_misses = summary_.deadline_misses;
    stats.loop_closures_accepted = summary_.closures_accepted;
    stats.loop_closures_rejected = summary_.closures_rejected;
    return stats;
  }

  const PipelineOptions& options_;
  // The stages.
  KeyframeSelector selector_;
  EncodeStage encode_;
  MatchStage match_;
  RegressStage regress_;
  // Shared by the threads, each with its own mutex.
  EventEmitter events_;
  MapWriter map_;
  // Capture side.
  CameraGapTracker gaps_;
  bool odometry_ok_ = true;
  std::uint64_t next_keyframe_ = 0;
  // Written by the capture thread, read by the sink side's stats events.
  std::atomic<std::uint64_t> frames_{0};
  std::atomic<std::uint64_t> keyframes_{0};
  // Encode stage.
  std::uint64_t encode_errors_ = 0;
  // Sink side (and the caller, before and after).
  RunSummary summary_;
  StatsTimer stats_timer_;
  platform::MemorySampler memory_;
  bool keep_records_ = true;
  std::shared_ptr<spdlog::logger> log_;
  platform::LatencyProfile profile_;
  platform::TraceWriter* trace_;
  std::function<std::uint64_t()> dropped_source_;
  ProgressCounters& progress_;
};

// What both runners drive: the run, its inputs and the shared odometry and stereo partner.
struct RunLoop {
  Run& run;
  const RunInputs& inputs;
  const PipelineOptions& options;
  drivers::Camera& camera;
  OdometrySource& odometry;
  SyncedCamera& partner;
  std::vector<SyncedCamera>& views;  // the rig's other keyframe cameras
  const std::atomic<bool>& stop;
  ProgressCounters& progress;
};

// Stepped: one thread, in time order. Before each frame, CAN is fed until the speed signal covers it.
void run_stepped(const RunLoop& loop) {
  Run& run = loop.run;
  const RunInputs& inputs = loop.inputs;
  drivers::Camera& camera = loop.camera;
  OdometrySource& odometry = loop.odometry;
  SyncedCamera& partner = loop.partner;
  const std::atomic<bool>& stop = loop.stop;
  std::vector<bool> bus_open(inputs.buses.size(), true);
  std::vector<TimeNs> bus_time(inputs.buses.size(), INT64_MIN);
  auto feed_until = [&](TimeNs t_ns) {
    for (std::size_t i = 0; i < inputs.buses.size(); ++i) {
      while (bus_open[i] && bus_time[i] < t_ns && !stop.load()) {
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
  TimeNs last_t_ns = 0;
  while (!stop.load()) {
    drivers::Frame frame;
    const auto got = run.read_frame(camera, frame);
    if (got == FrameRead::kEnd) break;
    if (got == FrameRead::kNone) continue;
    last_t_ns = frame.t_sensor_ns;
    // Feed one frame past the camera frame so interpolation has both neighbours.
    feed_until(frame.t_sensor_ns + 1);
    partner.advance_to(frame.t_sensor_ns);
    for (auto& view : loop.views) view.advance_to(frame.t_sensor_ns);
    auto job = run.select(std::move(frame), odometry, 0, partner, loop.views);
    if (!job) continue;
    auto encoded = run.encode(std::move(*job));
    if (!encoded) continue;
    run.regress_and_emit(run.match(std::move(*encoded)));
  }
  run.regress_and_emit(run.finish_match());
  feed_until(INT64_MAX);
  run.finish(last_t_ns);
}

// The queues between the threaded stages.
class StageQueues {
 public:
  StageQueues(std::size_t capacity, platform::QueuePolicy policy)
      : encode(capacity, policy), match(capacity, policy), regress(capacity, policy) {}

  // Items the drop-oldest queues let go, all three together (the one place they are summed).
  std::uint64_t dropped() const { return encode.dropped() + match.dropped() + regress.dropped(); }

  platform::BoundedQueue<KeyframeJob> encode;
  platform::BoundedQueue<EncodedKeyframe> match;
  platform::BoundedQueue<RegressItem> regress;
};

// Threaded: a thread per CAN bus, then capture, encode, match and regress+sinks joined by the
// queues, each closing the next queue when its input ends (the match stage after its EndOfStream).
void run_threaded(const RunLoop& loop) {
  Run& run = loop.run;
  const RunInputs& inputs = loop.inputs;
  const PipelineOptions& options = loop.options;
  drivers::Camera& camera = loop.camera;
  OdometrySource& odometry = loop.odometry;
  SyncedCamera& partner = loop.partner;
  const std::atomic<bool>& stop = loop.stop;
  ProgressCounters& progress = loop.progress;
  const auto policy = queue_policy(options.queue_mode, inputs.as_fast_as_possible);
  const auto capacity = static_cast<std::size_t>(options.queue_capacity);
  StageQueues queues(capacity, policy);
  run.set_dropped_source([&] { return queues.dropped(); });
  std::atomic<TimeNs> last_frame_t{0};
  // Hands an item to the next stage and samples that queue's depth for the latency report.
  auto forward = [&](auto& queue, std::string_view name, auto item) {
    queue.push(std::move(item));
    run.profile().record_queue_depth(name, queue.size());
    // Keyframes a drop-oldest queue let go have left the pipeline too (Progress); the sum only grows.
    const std::uint64_t dropped = queues.dropped();
    std::uint64_t seen = progress.keyframes_dropped.load();
    while (dropped > seen && !progress.keyframes_dropped.compare_exchange_weak(seen, dropped)) {
    }
  };
  {
    std::vector<std::jthread> threads;
    for (const auto& [interface, bus] : inputs.buses) {
      threads.emplace_back([&, interface = interface, bus = bus] {
        run.enter_thread("can " + interface, "can");
        drivers::CanFrame can;
        while (!stop.load()) {
          const auto r = bus->read(can, kPollNs);
          if (r.status == ReadStatus::kEndOfStream) break;
          if (r.status == ReadStatus::kOk) odometry.add(can, interface);
        }
        odometry.finish_input();
      });
    }
    threads.emplace_back([&] {  // capture + keyframe selection
      run.enter_thread("capture", "capture");
      while (!stop.load()) {
        drivers::Frame frame;
        const auto got = run.read_frame(camera, frame);
        if (got == FrameRead::kEnd) break;
        if (got == FrameRead::kNone) continue;
        last_frame_t.store(frame.t_sensor_ns);
        // Live, odometry lags a frame by at most a CAN period; replaying fast, the CAN thread may
        // be anywhere, and waiting for it is what keeps the run reproducible.
        const TimeNs wait = inputs.as_fast_as_possible ? -1 : options.odometry.options.stale_timeout_ns;
        partner.advance_to(frame.t_sensor_ns);
        for (auto& view : loop.views) view.advance_to(frame.t_sensor_ns);
        if (auto job = run.select(std::move(frame), odometry, wait, partner, loop.views)) {
          forward(queues.encode, "encode", std::move(*job));
        }
      }
      queues.encode.close();
    });
    threads.emplace_back([&] {
      run.enter_thread("encode", "encode");
      while (auto job = queues.encode.pop()) {
        if (auto encoded = run.encode(std::move(*job))) forward(queues.match, "match", std::move(*encoded));
      }
      queues.match.close();
    });
    threads.emplace_back([&] {
      run.enter_thread("match", "match");
      while (auto encoded = queues.match.pop()) {
        forward(queues.regress, "regress", RegressItem{run.match(std::move(*encoded))});
      }
      queues.regress.push(run.finish_match());
      queues.regress.close();
    });
    threads.emplace_back([&] {
      run.enter_thread("regress+sinks", "regress");
      while (auto item = queues.regress.pop()) run.regress_and_emit(std::move(*item));
    });
  }  // all threads joined
  run.profile().count_drop("encode", queues.encode.dropped());
  run.profile().count_drop("match", queues.match.dropped());
  run.profile().count_drop("regress", queues.regress.dropped());
  run.finish(last_frame_t.load());
  auto& stats = run.summary().queues;
  for (const auto& [name, high, dropped] :
       {std::tuple{"encode", queues.encode.high_water(), queues.encode.dropped()},
        std::tuple{"match", queues.match.high_water(), queues.match.dropped()},
        std::tuple{"regress", queues.regress.high_water(), queues.regress.dropped()}}) {
    stats.push_back(
        {.name = name, .capacity = capacity, .policy = policy, .high_water = high, .dropped = dropped});
  }
  // After the join the dropped-items source must not outlive the queues.
  run.set_dropped_source([dropped = queues.dropped()] { return dropped; });
}

}  // namespace

bool made_progress(const Progress& before, const Progress& now) {
  return now.frames > before.frames && now.keyframes_settled >= before.keyframes_selected;
}

void ProgressCounters::reset() {
  for (auto* counter :
       {&frames, &keyframes_selected, &keyframes_done, &keyframes_dropped, &device_gaps, &map_pending, &map_lost}) {
    counter->store(0);
  }
}

Progress Pipeline::progress() const {
  const ProgressCounters& p = impl_->progress;
  return {p.frames.load(), p.keyframes_selected.load(), p.keyframes_done.load() + p.keyframes_dropped.load(),
          p.device_gaps.load(), p.map_pending.load(), p.map_lost.load()};
}

platform::Status undistort_fisheye_cameras(const drivers::UndistortOptions& lens,
                                           drivers::recording::RecordingInfo& info, RunInputs& inputs) {
  if (lens.mode == "none") return {};
  for (std::size_t i = 0; i < info.cameras.size() && i < inputs.cameras.size(); ++i) {
    if (!drivers::is_fisheye(info.cameras[i])) continue;
    auto undistorter = drivers::Undistorter::create(info.cameras[i], lens);
    if (!undistorter) return undistorter.error();
    platform::logger("pipeline")
        ->info("camera '{}': fisheye {:.0f} deg undistorted to a {}x{} pinhole of {:.0f} deg ([lens])",
               info.cameras[i].name, drivers::horizontal_fov_rad(info.cameras[i]) * 180.0 / std::numbers::pi,
               undistorter->pinhole().width, undistorter->pinhole().height, lens.hfov_deg);
    info.cameras[i] = undistorter->pinhole();
    auto wrapper = std::make_shared<drivers::UndistortedCamera>(*inputs.cameras[i], std::move(*undistorter));
    inputs.cameras[i] = wrapper.get();
    inputs.undistorted.push_back(std::move(wrapper));
  }
  return {};
}

std::string use_recording_rig(const drivers::recording::RecordingInfo& info, int camera, RunInputs& inputs) {
  if (camera < 0 || camera >= static_cast<int>(info.cameras.size())) return "no such camera";
  const auto& left = info.cameras[static_cast<std::size_t>(camera)];
  inputs.rig.clear();
  for (std::size_t i = 0; i < info.cameras.size(); ++i) {
    const auto& c = info.cameras[i];
    if (drivers::is_fisheye(c)) continue;
    inputs.rig.push_back(
        {static_cast<int>(i), PinholeCamera{c.fx, c.fy, c.cx, c.cy, c.distortion}, c.T_vehicle_cam});
  }
  inputs.up_cam = models::up_in_camera(left.T_vehicle_cam);
  inputs.stereo_partner = -1;
  if (drivers::is_fisheye(left)) {
    inputs.camera_model.reset();
    return fmt::format("camera '{}' is a fisheye used without undistortion ([lens] undistort = \"none\")",
                       left.name);
  }
  inputs.camera_model = PinholeCamera{left.fx, left.fy, left.cx, left.cy, left.distortion};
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
                                           int camera, const drivers::UndistortOptions& lens,
                                           RunInputs& inputs) {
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
  if (auto s = undistort_fisheye_cameras(lens, live, inputs); !s) return s.error();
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
  if (auto permitted = platform::check_realtime(o.realtime, "realtime."); !permitted) return permitted.error();
  // Taken before loading: a file changed while it loads is a change too.
  pipeline->impl_->model_files.push_back({"place", o.models.place, platform::file_identity(o.models.place)});
  if (!o.models.pose.empty())
    pipeline->impl_->model_files.push_back({"pose", o.models.pose, platform::file_identity(o.models.pose)});
  auto place = load_model(o.models.place, o.models.engine, "place");
  if (!place) return place.error();
  if (place->file->network().head_kind == models::HeadKind::kPoseRegressor) {
    return platform::make_error("place model {}: is a pose regressor; expected a place-recognition model",
                                o.models.place);
  }
  pipeline->impl_->place = std::move(*place);
  if (!o.models.pose.empty()) {
    auto pose = load_model(o.models.pose, o.models.engine, "pose");
    if (!pose) return pose.error();
    if (pose->file->network().head_kind != models::HeadKind::kPoseRegressor) {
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
  impl_->progress.reset();
  if (options_.camera >= static_cast<int>(inputs.cameras.size())) {
    return platform::make_error("pipeline.camera = {}: the input has {} camera(s)", options_.camera,
                                inputs.cameras.size());
  }
  for (std::size_t i = 1; i < options_.cameras.size(); ++i) {
    const int index = options_.cameras[i];
    if (index >= static_cast<int>(inputs.cameras.size()) || index == inputs.stereo_partner) {
      return platform::make_error(
          "pipeline.cameras: camera {} {}", index,
          index == inputs.stereo_partner
              ? "is the keyframe camera's stereo partner"
              : fmt::format("is not an input (the input has {} camera(s))", inputs.cameras.size()));
    }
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
  std::vector<std::optional<platform::PlanarPose>> earlier_odometry;
  std::size_t preloaded_keyframes = 0;  // keyframes, not rows: a rig's keyframe has a row per view
  if (!options_.map.empty()) {
    auto opened = MapStore::open(options_.map);
    if (!opened) return opened.error();
    map.emplace(std::move(*opened));
    auto id = map->begin_session(inputs.name, "", "place model " + impl_->place.file->label());
    if (!id) return platform::make_error("map {}: {}", options_.map, id.message());
    session = *id;
    auto loaded = map->load_keyframes(earlier, {session}, &earlier_branches, &earlier_geometry, &earlier_odometry);
    if (!loaded) return platform::make_error("map {}: {}", options_.map, loaded.message());
    preloaded_keyframes = loaded->total;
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
  Run run(options_, *impl_->place.engine, place_file.metadata().preprocessing,
          impl_->pose ? impl_->pose->engine.get() : nullptr,
          impl_->pose ? impl_->pose->regress_engine.get() : nullptr,
          pose_file != nullptr ? &pose_file->metadata().preprocessing : nullptr,
          pose_file != nullptr ? pose_file->metadata().pose_scaling : std::nullopt, impl_->sinks, session,
          trace.get(), impl_->progress, rig, inputs.up_cam);
  run.keep_records(inputs.keep_records);
  run.summary().preloaded_keyframes = preloaded_keyframes;
  run.summary().engines = describe_engines();
  run.match_stage().preload(earlier, std::move(earlier_branches), std::move(earlier_geometry),
                            std::move(earlier_odometry));
  if (map) run.attach_map(*map);
  // Replaying fast, a synced camera's frame is always there to read; live, it arrives within a few ms.
  const TimeNs synced_wait = inputs.as_fast_as_possible ? kPollNs : 20 * platform::kNsPerMs;
  const auto report = [&run](const DeviceEvent& event) { run.report_device(event); };
  SyncedCamera partner;
  if (rig && rig->baseline_m > 0) {
    partner = SyncedCamera(inputs.cameras[static_cast<std::size_t>(inputs.stereo_partner)],
                           inputs.stereo_partner, inputs.stereo_max_skew_ns, synced_wait, report);
  }
  // The rig's other keyframe cameras, read alongside the keyframe camera like its stereo partner.
  std::vector<SyncedCamera> views;
  for (std::size_t i = 1; i < options_.cameras.size(); ++i) {
    const int index = options_.cameras[i];
    views.emplace_back(inputs.cameras[static_cast<std::size_t>(index)], index, inputs.stereo_max_skew_ns,
                       synced_wait, report);
  }
  run.match_stage().set_rig(inputs.rig);
  run.encode_stage().set_rig(inputs.rig);
  run.encode_stage().set_side_thread_start([&run] { run.enter_thread("structure", "structure"); });
  run.watch_model_files(&impl_->model_files);
  // After the models and the map are loaded; MCL_FUTURE locks what the run maps from here on.
  if (auto locked = platform::lock_memory(options_.realtime, "realtime."); !locked) return locked.error();
  drivers::Camera& camera = *inputs.cameras[static_cast<std::size_t>(options_.camera)];
  run.sample_memory_at_start();
  const RunLoop loop{run, inputs, options_, camera, odometry, partner, views, stop_, impl_->progress};
  if (mode == RunMode::kStepped) {
    run_stepped(loop);
  } else {
    run_threaded(loop);
  }
  run.summary().distance_m = odometry.total_distance_m();
  if (partner.active()) run.summary().rig_cameras.push_back(partner.counts());
  for (const auto& view : views) run.summary().rig_cameras.push_back(view.counts());
  if (trace) {
    if (auto status = trace->close(); !status) return status.error();
  }
  return std::move(run.summary());
}

}  // namespace retrace::pipeline
