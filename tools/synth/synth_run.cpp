#include "tools/synth/synth_run.h"

#include <chrono>
#include <cmath>
#include <optional>
#include <thread>
#include <vector>

#include "platform/bounded_queue.h"
#include "platform/log.h"
#include "tools/synth/fisheye.h"
#include "tools/synth/meshes.h"
#include "tools/synth/renderer.h"
#include "tools/synth/sensors.h"
#include "tools/synth/textures.h"
#include "tools/synth/world.h"

namespace retrace::tools::synth {

using drivers::recording::RecordingInfo;
using drivers::recording::RecordingWriter;
using platform::make_error;
using platform::Result;
using platform::Status;
using platform::TimeNs;

namespace {

double seconds_since(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

struct FrameJob {
  TimeNs t_ns = 0;
  int frame = 0;
  double speed_mps = 0;
  platform::Pose T_world_left;
  std::vector<std::uint8_t> left, right;  // RGBA, bottom row first
  std::vector<std::vector<std::uint8_t>> extra;  // the rig's extra cameras, in StereoRig::extra order
};

// Owns the RecordingWriter; every write happens on its thread, in the order jobs arrive.
class WriterThread {
 public:
  WriterThread(RecordingWriter writer, std::vector<drivers::CanFrame> can, int width, int height,
               SensorParams sensor, std::uint64_t seed)
      : writer_(std::move(writer)),
        can_(std::move(can)),
        width_(width),
        height_(height),
        sensor_(sensor),
        seed_(seed),
        jobs_(4, platform::QueuePolicy::kBlock),
        spare_(8, platform::QueuePolicy::kDropOldest),
        thread_([this] { run(); }) {}

  ~WriterThread() {
    jobs_.close();
    if (thread_.joinable()) thread_.join();
  }

  // Blocks while the writer is four frames behind. False once the writer has failed.
  bool push(FrameJob job) { return jobs_.push(std::move(job)); }
  // A buffer to render into, recycled from written frames when there is one.
  std::vector<std::uint8_t> buffer() { return spare_.try_pop().value_or(std::vector<std::uint8_t>{}); }

  // Writes the remaining CAN frames up to `end_ns`, closes the files. Joins the thread first.
  Status finish(TimeNs end_ns) {
    jobs_.close();
    if (thread_.joinable()) thread_.join();
    if (!status_.ok()) return status_;
    if (auto s = write_can_until(end_ns); !s.ok()) return s;
    return writer_.finish();
  }

 private:
  void run() {
    while (auto job = jobs_.pop()) {
      if (!status_.ok()) continue;  // drain after a failure; finish() reports it
      status_ = write(*job);
      if (!status_.ok()) {
        jobs_.close();
        continue;
      }
      spare_.push(std::move(job->left));
      spare_.push(std::move(job->right));
      for (auto& image : job->extra) spare_.push(std::move(image));
    }
  }

  // The camera's image as the sensor delivers it ([sensor] effects, none by default).
  cv::Mat image(const std::vector<std::uint8_t>& rgba, const FrameJob& job, int camera) const {
    cv::Mat bgr = rgba_bottom_up_to_bgr(rgba.data(), width_, height_);
    apply_sensor_effects(sensor_, job.speed_mps, seed_, job.frame, camera, bgr);
    return bgr;
  }

  Status write(const FrameJob& job) {
    if (auto s = write_can_until(job.t_ns); !s.ok()) return s;
    if (auto s = writer_.add_frame(0, job.t_ns, image(job.left, job, 0)); !s.ok()) return s;
    if (auto s = writer_.add_frame(1, job.t_ns, image(job.right, job, 1)); !s.ok()) return s;
    for (std::size_t i = 0; i < job.extra.size(); ++i) {
      const int camera = static_cast<int>(2 + i);
      if (auto s = writer_.add_frame(camera, job.t_ns, image(job.extra[i], job, camera)); !s.ok()) return s;
    }
    return writer_.add_groundtruth(job.t_ns, job.T_world_left);
  }

  Status write_can_until(TimeNs t_ns) {
    while (next_can_ < can_.size() && can_[next_can_].t_ns <= t_ns) {
      if (auto s = writer_.add_can_frame(can_[next_can_]); !s.ok()) return s;
      ++next_can_;
    }
    return {};
  }

  RecordingWriter writer_;
  std::vector<drivers::CanFrame> can_;
  std::size_t next_can_ = 0;
  int width_, height_;
  SensorParams sensor_;
  std::uint64_t seed_;
  Status status_;
  platform::BoundedQueue<FrameJob> jobs_;
  platform::BoundedQueue<std::vector<std::uint8_t>> spare_;
  std::thread thread_;  // last: starts after everything it uses exists
};

RecordingInfo recording_info(const SynthOptions& options, const StereoRig& rig) {
  RecordingInfo info;
  info.name = options.world.name;
  info.created_by = options.created_by.empty() ? fmt::format("retrace synth ({}) --seed {}", options.world.source, options.seed)
                                               : options.created_by;
  info.cameras = calibrations(rig);
  info.stereo.push_back({"left", "right", rig.baseline_m});
  info.can_signals.push_back({"wheel_speed", "j1939_ccvs", static_cast<std::uint8_t>(options.world.odometry.ccvs_source), "can0"});
  info.can_signals.push_back({"yaw_rate", "j1939_vdc2", static_cast<std::uint8_t>(options.world.odometry.vdc2_source), "can0"});
  info.groundtruth_frame = "left";
  return info;
}

}  // namespace

Result<SynthReport> run_synth(const SynthOptions& options) {
  const auto log = platform::logger("synth");
  const auto start = std::chrono::steady_clock::now();
  SynthReport report;
  const WorldParams& params = options.world;
  log->info("world '{}' from {}, seed {}:\n{}", params.name, params.source, options.seed, describe(params));

  auto world = World::generate(params, options.seed);
  if (!world.ok()) return world.error();
  const Route& route = world->route;
  report.route_length_m = route.length_m();
  report.route_duration_s = route.duration_s();
  report.passes = static_cast<int>(route.passes().size());
  for (std::size_t k = 0; k < route.passes().size(); ++k) {
    const Pass& p = route.passes()[k];
    log->info("pass {}: {} -> {}, {:.0f} m, {:.0f} s, sun elevation {:.0f} deg azimuth {:.0f} deg, fog {:.4f}/m, exposure {:.2f}",
              k, p.from, p.to, p.s_end - p.s_begin, p.t_end - p.t_begin, world->environments[k].sun_elevation_deg,
              world->environments[k].sun_azimuth_deg, world->environments[k].fog_density, world->environments[k].exposure);
  }
  log->info("route {:.0f} m in {:.0f} s; {} objects; terrain {}x{} vertices", route.length_m(), route.duration_s(),
            world->objects.size(), world->terrain.nx(), world->terrain.ny());

  const StereoRig rig = make_rig(params.camera, params.extra_cameras);
  const double fps = params.camera.fps;
  auto frame_time = [fps](int k) { return static_cast<TimeNs>(std::llround(k * 1e9 / fps)); };
  const int route_frames = static_cast<int>(std::floor(route.duration_s() * fps)) + 1;
  const int first = options.first_frame;
  if (first < 0 || first >= route_frames) {
    return make_error("first frame {} is outside the route's {} frames", first, route_frames);
  }
  int frames = route_frames - first;
  const int cap = options.max_frames > 0 ? options.max_frames : params.camera.max_frames;
  if (cap > 0) frames = std::min(frames, cap);
  const int last = first + frames - 1;
  const double end_s = static_cast<double>(frame_time(last)) * 1e-9;

  // Fisheye lenses are drawn through cube faces (fisheye.h); the framebuffers fit the largest view.
  std::optional<CubeFisheye> stereo_fisheye;
  if (rig.fisheye) stereo_fisheye.emplace(rig.intrinsics);
  std::vector<std::optional<CubeFisheye>> extra_fisheye(rig.extra.size());
  int max_width = rig.intrinsics.width, max_height = rig.intrinsics.height;
  auto fit = [&](const PinholeCamera& c) {
    max_width = std::max(max_width, c.width);
    max_height = std::max(max_height, c.height);
  };
  if (stereo_fisheye) fit(stereo_fisheye->face_camera());
  for (std::size_t i = 0; i < rig.extra.size(); ++i) {
    fit(rig.extra[i].intrinsics);
    if (rig.extra[i].fisheye) fit(extra_fisheye[i].emplace(rig.extra[i].intrinsics).face_camera());
  }

  const MeshLibrary meshes = build_meshes(options.seed);
  const TextureSet textures = generate_textures(options.seed);
  auto renderer = GlRenderer::create(max_width, max_height);
  if (!renderer.ok()) return renderer.error();
  if (auto s = (*renderer)->load(*world, meshes, textures); !s.ok()) return s.error();
  report.renderer = (*renderer)->description();
  log->info("renderer: {}", report.renderer);

  std::optional<WriterThread> writer;
  if (!options.render_only) {
    auto created = RecordingWriter::create(options.out_dir, recording_info(options, rig), options.encoding,
                                           options.jpeg_quality);
    if (!created.ok()) return created.error();
    // Simulated from the route's start whatever the first frame, so a preview's CAN data are the
    // same frames as in the full recording.
    auto can = simulate_odometry(route, params.odometry, end_s, Rng(options.seed, kStreamOdometry));
    std::erase_if(can, [&](const drivers::CanFrame& f) { return f.t_ns < frame_time(first); });
    writer.emplace(std::move(*created), std::move(can), rig.intrinsics.width, rig.intrinsics.height,
                   params.sensor, options.seed);
  }
  const Jitter jitter(params.camera, Rng(options.seed, kStreamJitter));
  report.setup_seconds = seconds_since(start);
  log->info("setup {:.1f} s; rendering {} stereo frames at {} fps ({:.0f} s of driving)", report.setup_seconds, frames, fps, end_s);

  std::vector<std::vector<std::uint8_t>> face_images;
  // One fisheye view: each face culled and drawn on its own, then sampled into the lens's image.
  auto render_fisheye = [&](const platform::Pose& T_world_cam, const CubeFisheye& lens,
                            std::vector<std::uint8_t>& rgba) -> Status {
    face_images.resize(lens.faces().size());
    for (std::size_t f = 0; f < lens.faces().size(); ++f) {
      const platform::Pose T_world_face = T_world_cam * lens.faces()[f].T_cam_face;
      (*renderer)->prepare(T_world_face, lens.face_camera(), 0.0);
      if (auto s = (*renderer)->render(T_world_face, lens.face_camera(), face_images[f]); !s.ok()) return s;
    }
    lens.compose(face_images, rgba);
    return {};
  };

  const auto loop_start = std::chrono::steady_clock::now();
  std::vector<std::uint8_t> scratch_left, scratch_right;
  std::vector<std::vector<std::uint8_t>> scratch_extra(rig.extra.size());
  for (int k = first; k <= last; ++k) {
    const TimeNs t_ns = frame_time(k);
    const double t = static_cast<double>(t_ns) * 1e-9;
    const VehicleState state = route.state_at(t);
    FrameJob job;
    job.t_ns = t_ns;
    job.frame = k;
    job.speed_mps = state.speed;
    job.T_world_left = state.T_world_vehicle * rig.T_vehicle_left * jitter.at(t, state.speed);
    const platform::Pose T_world_right = job.T_world_left * rig.T_left_right;
    (*renderer)->set_environment(world->environment_at(t));
    if (writer) {
      job.left = writer->buffer();
      job.right = writer->buffer();
    }
    std::vector<std::uint8_t>& left = writer ? job.left : scratch_left;
    std::vector<std::uint8_t>& right = writer ? job.right : scratch_right;
    if (stereo_fisheye) {
      if (auto s = render_fisheye(job.T_world_left, *stereo_fisheye, left); !s.ok()) return s.error();
      if (auto s = render_fisheye(T_world_right, *stereo_fisheye, right); !s.ok()) return s.error();
    } else {
      (*renderer)->prepare(job.T_world_left, rig.intrinsics, rig.baseline_m);
      if (auto s = (*renderer)->render_pair(job.T_world_left, T_world_right, rig.intrinsics, left, right);
          !s.ok()) {
        return s.error();
      }
    }
    if (writer) job.extra.resize(rig.extra.size());
    for (std::size_t i = 0; i < rig.extra.size(); ++i) {
      const platform::Pose T_world_cam = job.T_world_left * rig.extra[i].T_left_cam;
      if (writer) job.extra[i] = writer->buffer();
      std::vector<std::uint8_t>& image = writer ? job.extra[i] : scratch_extra[i];
      if (extra_fisheye[i]) {
        if (auto s = render_fisheye(T_world_cam, *extra_fisheye[i], image); !s.ok()) return s.error();
        continue;
      }
      (*renderer)->prepare(T_world_cam, rig.extra[i].intrinsics, 0.0);
      if (auto s = (*renderer)->render(T_world_cam, rig.extra[i].intrinsics, image); !s.ok())
        return s.error();
    }
    if (writer && !writer->push(std::move(job))) break;  // the writer failed; finish() says why
    const RenderStats& stats = (*renderer)->stats();
    report.triangles_per_view += static_cast<double>(stats.triangles);
    if ((k - first) % 200 == 0 && k > first) {
      log->info("frame {}/{} ({:.1f} frames/s, {} instances, {} chunks, {} triangles per view)", k - first, frames,
                (k - first) / seconds_since(loop_start), stats.instances, stats.chunks, stats.triangles);
    }
  }
  if (writer) {
    if (auto s = writer->finish(frame_time(last)); !s.ok()) return s.error();
  }
  report.frames = frames;
  report.triangles_per_view /= std::max(1, frames);
  report.render_seconds = seconds_since(loop_start);
  report.total_seconds = seconds_since(start);
  return report;
}

}  // namespace retrace::tools::synth
