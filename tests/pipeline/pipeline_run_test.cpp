// The pipeline end to end: config loading, and whole runs on the synthetic forest-small recording
// (stepped and threaded), with a seeded random place model so the test does not depend on training.
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <memory>
#include <optional>
#include <set>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "drivers/recording/recording.h"
#include "drivers/replay/replay_devices.h"
#include "models/model_file.h"
#include "models/random_model.h"
#include "pipeline/map_store.h"
#include "pipeline/pipeline.h"
#include "pipeline/pipeline_config.h"
#include "tests/pipeline/pipeline_fixture.h"
#include "tests/support/test_support.h"

namespace retrace::pipeline {
namespace {

namespace fs = std::filesystem;
using testing::ScratchDir;

// --- Config ---------------------------------------------------------------------------------------

TEST(PipelineConfig, DefaultsWhenSectionsAreAbsent) {
  auto options = parse_pipeline_config("[models]\nplace = \"m.safetensors\"\n", "v.toml", "/etc/retrace");
  ASSERT_TRUE(options) << options.message();
  EXPECT_EQ(options->models.place, "/etc/retrace/m.safetensors");  // relative to the file's folder
  EXPECT_EQ(options->keyframes.spacing_m, KeyframeOptions{}.spacing_m);
  EXPECT_EQ(options->match.min_database, MatchOptions{}.min_database);
  EXPECT_EQ(options->queue_mode, QueueMode::kAuto);
  EXPECT_TRUE(options->map.empty());
}

// What the vehicle runs is int8 fixed point (issue 30): every shipped config names the int8 files
// of models/shipped (made by tools/setup/quantize-shipped-models.sh), and they are int8 models of the
// fp32 networks beside them.
TEST(PipelineConfig, EveryShippedConfigRunsTheShippedInt8Models) {
  const fs::path source(RETRACE_SOURCE_DIR);
  std::size_t configs = 0;
  for (const auto& entry : fs::directory_iterator(source / "config")) {
    const std::string name = entry.path().filename().string();
    if (entry.path().extension() != ".toml" || name.rfind("stress", 0) == 0 || name.rfind("mine", 0) == 0)
      continue;  // the stress configs run random full-size VGG16s; the mining configs run no model
    auto options = load_pipeline_config(entry.path().string());
    ASSERT_TRUE(options) << options.message();
    if (options->models.place.empty()) continue;
    ++configs;
    for (const std::string* path : {&options->models.place, &options->models.pose}) {
      const fs::path file(*path);
      EXPECT_TRUE(file.filename().string().ends_with("-int8.safetensors")) << name << ": " << *path;
      // vehicle.toml names the installed copy; the file is the one in models/shipped.
      const fs::path shipped = source / "models" / "shipped" / file.filename();
      auto model = models::ModelFile::open(shipped.string());
      ASSERT_TRUE(model) << name << ": " << model.message();
      EXPECT_TRUE(model->metadata().is_int8()) << shipped;
    }
  }
  EXPECT_GE(configs, 6U) << "replay, replay-ground, replay-rig, replay-rig-fisheye, aravis-fake, vehicle";
}

TEST(PipelineConfig, ErrorsNameFileLineAndKey) {
  auto bad_type = parse_pipeline_config("[keyframes]\n\nspacing_m = \"two\"\n", "v.toml", ".");
  ASSERT_FALSE(bad_type);
  EXPECT_NE(bad_type.message().find("v.toml:3"), std::string::npos) << bad_type.message();
  EXPECT_NE(bad_type.message().find("keyframes.spacing_m"), std::string::npos) << bad_type.message();

  auto unknown = parse_pipeline_config("[match]\nmin_databse = 3\n", "v.toml", ".");
  ASSERT_FALSE(unknown);
  EXPECT_NE(unknown.message().find("min_databse"), std::string::npos) << unknown.message();

  auto range = parse_pipeline_config("[pipeline]\nqueue_policy = \"sometimes\"\n", "v.toml", ".");
  ASSERT_FALSE(range);
  EXPECT_NE(range.message().find("v.toml:2"), std::string::npos) << range.message();
  EXPECT_NE(range.message().find("drop-oldest"), std::string::npos) << range.message();

  auto udp = parse_pipeline_config("[events]\nudp = \"localhost\"\n", "v.toml", ".");
  ASSERT_FALSE(udp);
  EXPECT_NE(udp.message().find("host:port"), std::string::npos) << udp.message();
  for (const char* bad : {"host:0", "host:70000", "host:99999999999999", "host:12a", ":9000"}) {
    auto port = parse_pipeline_config(std::string("[events]\nudp = \"") + bad + "\"\n", "v.toml", ".");
    EXPECT_FALSE(port) << bad;
  }
  auto good = parse_pipeline_config("[events]\nudp = \"127.0.0.1:9000\"\n", "v.toml", ".");
  ASSERT_TRUE(good) << good.message();
  EXPECT_EQ(good->events.udp_host, "127.0.0.1");
  EXPECT_EQ(good->events.udp_port, 9000);

  auto engine = parse_pipeline_config("[models]\nengine = \"gpu\"\n", "v.toml", ".");
  ASSERT_FALSE(engine);
  EXPECT_NE(engine.message().find("models.engine"), std::string::npos) << engine.message();
}

TEST(PipelineConfig, RealtimeIsOffByDefaultAndItsErrorsNameTheKey) {
  auto defaults = parse_pipeline_config("", "v.toml", ".");
  ASSERT_TRUE(defaults) << defaults.message();
  EXPECT_FALSE(defaults->realtime.any());

  auto good = parse_pipeline_config(
      "[realtime]\nlock_memory = true\npriority = 20\n[realtime.cpus]\nencode = [1]\nmatch = [0, 1]\n", "v.toml", ".");
  ASSERT_TRUE(good) << good.message();
  EXPECT_TRUE(good->realtime.lock_memory);
  EXPECT_EQ(good->realtime.priority, 20);
  EXPECT_EQ(good->realtime.cpus.at("encode"), std::vector<int>{1});
  EXPECT_EQ(good->realtime.cpus.at("match"), (std::vector<int>{0, 1}));

  for (const auto& [text, expected] :
       {std::pair{"[realtime]\npriority = 120\n", "v.toml:2: key 'realtime.priority'"},
        std::pair{"[realtime.cpus]\ngpu = [0]\n", "v.toml:2: key 'realtime.cpus.gpu': no such thread"},
        std::pair{"[realtime.cpus]\n\nencode = [0.5]\n", "v.toml:3: key 'realtime.cpus.encode'"},
        std::pair{"[realtime.cpus]\nencode = []\n", "realtime.cpus.encode"},
        std::pair{"[realtime]\nlock = true\n", "lock"}}) {
    auto refused = parse_pipeline_config(text, "v.toml", ".");
    ASSERT_FALSE(refused) << text;
    EXPECT_NE(refused.message().find(expected), std::string::npos) << refused.message();
  }
}

drivers::recording::CameraCalibration camera_640x480(const char* name, double f) {
  drivers::recording::CameraCalibration c;
  c.name = name;
  c.width = 640;
  c.height = 480;
  c.fx = c.fy = f;
  c.cx = 319.5;
  c.cy = 239.5;
  return c;
}

TEST(PipelineConfig, ALiveRigFileGivesVerificationItsCalibrationByCameraName) {
  ScratchDir dir("rig-file");
  drivers::recording::RecordingInfo info;
  info.name = "rig";
  for (const char* name : {"left", "right", "rear"}) info.cameras.push_back(camera_640x480(name, 400));
  info.cameras[1].T_vehicle_cam.t = Eigen::Vector3d(0, -0.3, 0);  // 0.3 m to the right of "left"
  for (auto& c : info.cameras) {
    // Cameras looking forward along vehicle x: camera z = vehicle x, camera x = -vehicle y.
    c.T_vehicle_cam.q = Eigen::Quaterniond(Eigen::AngleAxisd(-M_PI / 2, Eigen::Vector3d::UnitZ()) *
                                           Eigen::AngleAxisd(-M_PI / 2, Eigen::Vector3d::UnitX()));
  }
  info.stereo.push_back({"left", "right", 0.3});
  const std::string path = dir.file("rig.yaml");
  testing::write_text(path, drivers::recording::format_recording_yaml(info));

  // The live cameras come in another order than the file's.
  RunInputs inputs;
  auto why = use_rig_file(path, {"rear", "right", "left"}, 2, {}, inputs);
  ASSERT_TRUE(why) << why.message();
  EXPECT_EQ(*why, "");
  ASSERT_TRUE(inputs.camera_model);
  EXPECT_EQ(inputs.camera_model->fx, 400);
  EXPECT_EQ(inputs.stereo_partner, 1) << "the partner is found by name, at its live index";
  EXPECT_NEAR(inputs.stereo_baseline_m, 0.3, 1e-9);

  RunInputs rear;
  auto mono = use_rig_file(path, {"rear", "right", "left"}, 0, {}, rear);
  ASSERT_TRUE(mono) << mono.message();
  EXPECT_NE(mono->find("no stereo partner"), std::string::npos) << *mono;
  EXPECT_EQ(rear.stereo_partner, -1);

  RunInputs missing;
  auto unknown = use_rig_file(path, {"left", "roof"}, 0, {}, missing);
  ASSERT_FALSE(unknown);
  EXPECT_NE(unknown.message().find("roof"), std::string::npos) << unknown.message();
  EXPECT_NE(unknown.message().find(path), std::string::npos) << unknown.message();

  auto options = parse_pipeline_config("[pipeline]\nrig = \"rig.yaml\"\n[models]\nplace = \"m\"\n", "v.toml",
                                       "/etc/retrace");
  ASSERT_TRUE(options) << options.message();
  EXPECT_EQ(options->rig, "/etc/retrace/rig.yaml");
}

// A camera that is never read: what undistort_fisheye_cameras wraps.
class IdleCamera final : public drivers::Camera {
 public:
  std::string name() const override { return "idle"; }
  int width() const override { return 640; }
  int height() const override { return 480; }
  drivers::PixelFormat format() const override { return drivers::PixelFormat::kBgr8; }
  drivers::ReadResult read(drivers::Frame&, platform::TimeNs) override {
    return {drivers::ReadStatus::kEndOfStream, {}};
  }
};

// A fisheye stereo pair and a pinhole rear camera: with [lens] undistort = "pinhole" (the default)
// the pair becomes a rectified pinhole pair of the configured field of view that verification can
// use; with "none" nothing changes and the fisheye keyframe camera gets no camera model.
TEST(PipelineConfig, FisheyeCamerasGoThroughTheUndistortionStepTheLensSectionChooses) {
  drivers::recording::RecordingInfo info;
  for (const char* name : {"left", "right"}) {
    info.cameras.push_back(camera_640x480(name, 203.7));
    info.cameras.back().distortion_model = "equidistant";
    info.cameras.back().distortion = {0, 0, 0, 0};
  }
  info.cameras.push_back(camera_640x480("rear", 400));
  info.cameras[1].T_vehicle_cam.t = Eigen::Vector3d(0.3, 0, 0);  // along the left camera's x
  info.stereo.push_back({"left", "right", 0.3});
  IdleCamera left, right, rear;

  auto options = parse_pipeline_config("[lens]\nhfov_deg = 100\nwidth = 500\n", "v.toml", ".");
  ASSERT_TRUE(options) << options.message();
  RunInputs inputs;
  inputs.cameras = {&left, &right, &rear};
  auto undistorted = info;
  ASSERT_TRUE(undistort_fisheye_cameras(options->lens, undistorted, inputs).ok());
  EXPECT_EQ(inputs.undistorted.size(), 2u);
  EXPECT_NE(inputs.cameras[0], &left);
  EXPECT_EQ(inputs.cameras[0]->width(), 500);
  EXPECT_EQ(inputs.cameras[2], &rear) << "a pinhole camera is left as it is";
  EXPECT_EQ(undistorted.cameras[0].distortion_model, "radtan");
  EXPECT_NEAR(undistorted.cameras[0].fx, 250 / std::tan(50 * M_PI / 180), 1e-9);
  EXPECT_EQ(use_recording_rig(undistorted, 0, inputs), "") << "the undistorted pair is rectified";
  ASSERT_TRUE(inputs.camera_model);
  EXPECT_NEAR(inputs.camera_model->fx, undistorted.cameras[0].fx, 1e-12);
  EXPECT_EQ(inputs.stereo_partner, 1);
  EXPECT_EQ(inputs.rig.size(), 3u);

  auto none = parse_pipeline_config("[lens]\nundistort = \"none\"\n", "v.toml", ".");
  ASSERT_TRUE(none) << none.message();
  RunInputs raw;
  raw.cameras = {&left, &right, &rear};
  auto kept = info;
  ASSERT_TRUE(undistort_fisheye_cameras(none->lens, kept, raw).ok());
  EXPECT_TRUE(raw.undistorted.empty());
  EXPECT_EQ(raw.cameras[0], &left);
  EXPECT_NE(use_recording_rig(kept, 0, raw).find("fisheye used without undistortion"), std::string::npos);
  EXPECT_FALSE(raw.camera_model) << "no verification of raw fisheye views";
  ASSERT_EQ(raw.rig.size(), 1u);
  EXPECT_EQ(raw.rig[0].camera, 2) << "only the pinhole camera is in the rig";

  for (const char* bad :
       {"[lens]\nundistort = \"cylinder\"\n", "[lens]\nhfov_deg = 180\n", "[lens]\nfov = 90\n"}) {
    auto refused = parse_pipeline_config(bad, "v.toml", ".");
    ASSERT_FALSE(refused) << bad;
    EXPECT_NE(refused.message().find("v.toml:2"), std::string::npos) << refused.message();
    EXPECT_NE(refused.message().find("lens."), std::string::npos) << refused.message();
  }
}

TEST(PipelineConfig, QueuePolicyFollowsTheMode) {
  EXPECT_EQ(queue_policy(QueueMode::kAuto, true), platform::QueuePolicy::kBlock);
  EXPECT_EQ(queue_policy(QueueMode::kAuto, false), platform::QueuePolicy::kDropOldest);
  EXPECT_EQ(queue_policy(QueueMode::kBlock, false), platform::QueuePolicy::kBlock);
  EXPECT_EQ(queue_policy(QueueMode::kDropOldest, true), platform::QueuePolicy::kDropOldest);
}

TEST(PipelineCreate, RefusesMissingAndWrongModels) {
  PipelineOptions options;
  auto none = Pipeline::create(options);
  ASSERT_FALSE(none);
  EXPECT_NE(none.message().find("place model"), std::string::npos);

  ScratchDir dir("pipeline-create");
  options.models.place = dir.file("absent.safetensors");
  auto absent = Pipeline::create(options);
  ASSERT_FALSE(absent);
  EXPECT_NE(absent.message().find("absent.safetensors"), std::string::npos) << absent.message();

  // A pose regressor given as the place model is refused by kind.
  auto network = models::network_preset("pose_regressor:vgg16-w1/16@32");
  ASSERT_TRUE(network) << network.message();
  const auto path = dir.file("pose.safetensors");
  ASSERT_TRUE(models::write_model_file(path, models::default_metadata(*network),
                                       models::to_tensor_data(*network, models::random_weights(*network))));
  options.models.place = path;
  auto wrong = Pipeline::create(options);
  ASSERT_FALSE(wrong);
  EXPECT_NE(wrong.message().find("pose regressor"), std::string::npos) << wrong.message();
}

// --- Whole runs -------------------------------------------------------------------------------------

struct RunOutput {
  RunSummary summary;
  std::vector<std::string> lines;
};

RunOutput run_on(const std::string& recording_dir, PipelineOptions options, RunMode mode,
                 bool keep_records = true, bool calibrated = false) {
  RunOutput out;
  auto recording = drivers::recording::Recording::open(recording_dir);
  EXPECT_TRUE(recording) << recording.message();
  if (!recording) return out;
  auto pipeline = Pipeline::create(options);
  EXPECT_TRUE(pipeline) << pipeline.message();
  if (!pipeline) return out;
  (*pipeline)->add_sink(std::make_unique<MemorySink>(out.lines));
  drivers::replay::ReplayOptions replay;
  replay.mode = drivers::ReplayClock::Mode::kAsFastAsPossible;
  drivers::replay::ReplayDevices devices(*recording, replay);
  RunInputs inputs;
  for (auto& camera : devices.cameras()) inputs.cameras.push_back(camera.get());
  for (auto& bus : devices.buses()) inputs.buses.emplace_back(bus.interface, bus.bus.get());
  inputs.signals = recording->info().can_signals;
  inputs.as_fast_as_possible = true;
  inputs.keep_records = keep_records;
  // With the recording's calibration the match stage verifies candidates geometrically.
  if (calibrated) {
    EXPECT_EQ(use_recording_rig(recording->info(), options.camera, inputs), "");
  }
  auto summary = (*pipeline)->run(inputs, mode);
  EXPECT_TRUE(summary) << summary.message();
  if (summary) out.summary = std::move(*summary);
  return out;
}

PipelineOptions small_options(const Models& m) {
  PipelineOptions options;
  options.models.place = m.place;
  options.models.pose = m.pose;
  options.models.engine.kind = "reference";
  // A random network scores everything alike; a low tau makes sure candidates flow through
  // confidence sharing and regression, which is what these tests exercise.
  options.confidence.tau = 0.0;
  options.confidence.tau_strong = 0.999;
  options.match.min_database = 5;
  options.match.exclude_recent_m = 10;
  return options;
}

// What must be identical between two runs: every keyframe and loop-closure event, but for its
// latency. (Stats events are snapshots of counters taken while the capture thread runs ahead.)
std::vector<std::string> without_latency(const std::vector<std::string>& lines) {
  std::vector<std::string> out;
  for (const auto& line : lines) {
    auto j = nlohmann::json::parse(line);
    if (j["type"] == "stats") continue;
    j.erase("latency_ms");
    out.push_back(j.dump());
  }
  return out;
}

class PipelineRun : public ::testing::Test {
 protected:
  ScratchDir dir{"pipeline-run"};
  Models models = write_models(dir);
};

TEST_F(PipelineRun, SteppedRunSelectsKeyframesByDistanceAndEmitsValidEvents) {
  auto options = small_options(models);
  auto out = run_on(testing::forest_small_dir(), options, RunMode::kStepped);
  const auto& s = out.summary;
  ASSERT_GT(s.keyframes, 20U);
  EXPECT_EQ(s.keyframes, s.keyframe_refs.size());
  EXPECT_EQ(s.frame_errors, 0U);
  EXPECT_EQ(s.encode_errors, 0U);
  // Consecutive keyframes are at least spacing_m apart in odometry, and not much more: forest-small
  // drives at most 3 m/s at 5 frames/s, i.e. 0.6 m per frame.
  for (std::size_t i = 1; i < s.keyframe_refs.size(); ++i) {
    const double gap = s.keyframe_refs[i].s_m - s.keyframe_refs[i - 1].s_m;
    EXPECT_GE(gap, options.keyframes.spacing_m - 1e-9) << "keyframe " << i;
    EXPECT_LE(gap, options.keyframes.spacing_m + 0.7) << "keyframe " << i;
  }
  EXPECT_NEAR(s.keyframe_refs.back().s_m, s.distance_m, options.keyframes.spacing_m + 0.7);

  std::size_t keyframe_events = 0, closure_events = 0, stats_events = 0;
  std::set<std::pair<std::uint64_t, std::uint64_t>> closures;
  for (const auto& line : out.lines) {
    auto j = nlohmann::json::parse(line);
    const auto type = j.at("type").get<std::string>();
    if (type == "keyframe") ++keyframe_events;
    if (type == "stats") ++stats_events;
    if (type != "loop_closure") continue;
    ++closure_events;
    EXPECT_TRUE(closures.emplace(j["query"]["keyframe"], j["match"]["keyframe"]).second) << "one verdict each";
    // The match is always older than the query and outside the excluded recent travel.
    EXPECT_LT(j["match"]["keyframe"].get<std::uint64_t>(), j["query"]["keyframe"].get<std::uint64_t>());
    EXPECT_GE(j["query"]["s_m"].get<double>() - j["match"]["s_m"].get<double>(), options.match.exclude_recent_m);
    EXPECT_GE(j["score"].get<double>(), options.confidence.tau);
    if (j["accepted"].get<bool>()) {
      ASSERT_TRUE(j.contains("relative_pose")) << line;
      const auto q = j["relative_pose"]["q"];
      const double norm = std::sqrt(q[0].get<double>() * q[0].get<double>() + q[1].get<double>() * q[1].get<double>() +
                                    q[2].get<double>() * q[2].get<double>() + q[3].get<double>() * q[3].get<double>());
      EXPECT_NEAR(norm, 1.0, 1e-6);
    } else {
      EXPECT_FALSE(j["reason"].get<std::string>().empty()) << line;
    }
  }
  EXPECT_EQ(keyframe_events, s.keyframes);
  EXPECT_EQ(closure_events, s.closures.size());
  EXPECT_GT(closure_events, 0U) << "tau = 0: every keyframe past min_database has a candidate";
  EXPECT_GE(stats_events, 1U);
}

TEST_F(PipelineRun, ALiveRunKeepsCountsNotRecordsAndEmitsTheSameEvents) {
  const auto options = small_options(models);
  auto kept = run_on(testing::forest_small_dir(), options, RunMode::kStepped);
  auto counted = run_on(testing::forest_small_dir(), options, RunMode::kStepped, /*keep_records=*/false);
  ASSERT_FALSE(kept.summary.closures.empty());
  EXPECT_TRUE(counted.summary.closures.empty());
  EXPECT_TRUE(counted.summary.keyframe_refs.empty());
  EXPECT_EQ(counted.summary.keyframes_emitted, kept.summary.keyframe_refs.size());
  std::uint64_t accepted = 0;
  for (const auto& c : kept.summary.closures) accepted += c.accepted ? 1 : 0;
  EXPECT_EQ(counted.summary.closures_accepted, accepted);
  EXPECT_EQ(counted.summary.closures_rejected, kept.summary.closures.size() - accepted);
  EXPECT_EQ(kept.summary.closures_accepted, accepted);
  // accepted(direction) and rejected() come from the counters, so they are the same either way.
  std::uint64_t by_direction = 0;
  for (const Direction d : {Direction::kUnknown, Direction::kSame, Direction::kOpposite}) {
    SCOPED_TRACE(std::string(to_string(d)));
    const auto in_records = static_cast<std::uint64_t>(std::ranges::count_if(
        kept.summary.closures, [&](const auto& c) { return c.accepted && c.direction == d; }));
    EXPECT_EQ(kept.summary.accepted(d), in_records);
    EXPECT_EQ(counted.summary.accepted(d), in_records);
    by_direction += in_records;
  }
  EXPECT_EQ(by_direction, accepted);
  EXPECT_GT(counted.summary.rejected(), 0U) << "tau = 0: many candidates are rejected";
  EXPECT_EQ(counted.summary.rejected(), kept.summary.closures.size() - accepted);
  EXPECT_EQ(kept.summary.rejected(), counted.summary.rejected());
  EXPECT_EQ(without_latency(counted.lines), without_latency(kept.lines));
  // The last stats event counts every closure either way. Deadline misses depend on how busy the
  // machine was (wall-clock latency), so they are left out of the comparison.
  auto last_stats = [](const std::vector<std::string>& lines) {
    nlohmann::json last;
    for (const auto& line : lines) {
      auto j = nlohmann::json::parse(line);
      if (j["type"] == "stats") last = j;
    }
    last.erase("deadline_misses");
    return last;
  };
  EXPECT_EQ(last_stats(counted.lines)["loop_closures_accepted"], accepted);
  EXPECT_EQ(last_stats(counted.lines), last_stats(kept.lines));
}

TEST_F(PipelineRun, ThreadedFastReplayGivesTheSameEventsAsSteppedAndAsItself) {
  auto options = small_options(models);
  auto stepped = run_on(testing::forest_small_dir(), options, RunMode::kStepped);
  auto threaded_a = run_on(testing::forest_small_dir(), options, RunMode::kThreaded);
  auto threaded_b = run_on(testing::forest_small_dir(), options, RunMode::kThreaded);
  ASSERT_GT(stepped.lines.size(), 20U);
  EXPECT_EQ(threaded_a.summary.dropped, 0U);
  EXPECT_EQ(without_latency(threaded_a.lines), without_latency(threaded_b.lines));
  EXPECT_EQ(without_latency(stepped.lines), without_latency(threaded_a.lines));
}

TEST_F(PipelineRun, ACorruptKeyframeImageIsCountedAndSkipped) {
  // Copy the recording and break one left image in the middle of the run.
  const fs::path copy = dir.path() / "corrupt";
  fs::copy(testing::forest_small_dir(), copy, fs::copy_options::recursive);
  auto recording = drivers::recording::Recording::open(copy.string());
  ASSERT_TRUE(recording) << recording.message();
  std::string victim;
  std::size_t left_seen = 0;
  for (const auto& frame : recording->frames()) {
    if (frame.camera == 0 && ++left_seen == 100) victim = (copy / frame.file).string();
  }
  ASSERT_FALSE(victim.empty());
  std::ofstream(victim, std::ios::trunc) << "not an image";

  auto options = small_options(models);
  auto clean = run_on(testing::forest_small_dir(), options, RunMode::kStepped);
  auto broken = run_on(copy.string(), options, RunMode::kStepped);
  EXPECT_EQ(broken.summary.frame_errors, 1U);
  EXPECT_EQ(broken.summary.frames + 1, clean.summary.frames);
  // The run went on to the end.
  EXPECT_NEAR(broken.summary.distance_m, clean.summary.distance_m, 1e-9);
  EXPECT_GE(broken.summary.keyframes + 1, clean.summary.keyframes);
}

TEST_F(PipelineRun, ASecondSessionRelocalisesAgainstTheFirstThroughTheMap) {
  auto options = small_options(models);
  options.map = dir.file("map.sqlite");
  auto first = run_on(testing::forest_small_dir(), options, RunMode::kStepped);
  auto second = run_on(testing::forest_small_dir(), options, RunMode::kStepped);
  ASSERT_GT(first.summary.keyframes, 20U);
  EXPECT_EQ(first.summary.preloaded_keyframes, 0U);
  EXPECT_EQ(second.summary.preloaded_keyframes, first.summary.keyframes);
  EXPECT_GT(second.summary.session, first.summary.session);
  EXPECT_EQ(second.summary.map_failures, 0U);

  // The same drive again: each keyframe's nearest neighbour is itself in the first session (same
  // image, same int8 codes through the map), so the relocalised match has the same sensor time.
  std::size_t relocalised = 0;
  for (const auto& c : second.summary.closures) {
    if (c.accepted && c.match.session == first.summary.session && c.match.t_ns == c.query.t_ns) ++relocalised;
  }
  EXPECT_GE(relocalised + 3, second.summary.keyframes) << "all but the bootstrapping keyframes";

  // The map holds both sessions, every keyframe, and the closures.
  auto map = MapStore::open(options.map);
  ASSERT_TRUE(map) << map.message();
  auto sessions = map->sessions();
  ASSERT_TRUE(sessions) << sessions.message();
  ASSERT_EQ(sessions->size(), 2U);
  EXPECT_EQ((*sessions)[0].keyframes, first.summary.keyframes);
  EXPECT_EQ((*sessions)[1].keyframes, second.summary.keyframes);
  auto closures = map->loop_closures(second.summary.session);
  ASSERT_TRUE(closures) << closures.message();
  EXPECT_EQ(closures->size(), second.summary.closures.size());
}

// The map keeps what verification needs (each keyframe's features and stereo points), so a second
// session verifies its closures against the first one's keyframes with PnP.
TEST_F(PipelineRun, TheMapKeepsEachKeyframesGeometryForTheNextSessionToVerifyAgainst) {
  auto options = small_options(models);
  options.map = dir.file("map-geometry.sqlite");
  auto first = run_on(testing::forest_small_dir(), options, RunMode::kStepped, true, /*calibrated=*/true);
  ASSERT_GT(first.summary.keyframes, 20U);
  {
    auto map = MapStore::open(options.map);
    ASSERT_TRUE(map) << map.message();
    auto network = models::network_preset("netvlad:vgg16-w1/16@64");  // write_models' place network
    ASSERT_TRUE(network) << network.message();
    std::vector<KeyframeGeometry> geometry;
    std::vector<std::optional<platform::PlanarPose>> odometry;
    KeyframeDatabase database(static_cast<int>(network->output_size()));
    auto summary = map->load_keyframes(database, {}, nullptr, &geometry, &odometry);
    ASSERT_TRUE(summary) << summary.message();
    ASSERT_EQ(geometry.size(), first.summary.keyframes);
    std::size_t with_depth = 0;
    for (const auto& g : geometry) with_depth += g.with_depth >= VerificationOptions{}.min_inliers ? 1 : 0;
    EXPECT_GE(with_depth, geometry.size() * 3 / 4) << "stereo points of most keyframes are in the map";
    // And each keyframe's dead-reckoned pose (the pose prior's across sessions): the session's
    // frame starts at its first keyframe with a heading, and consecutive keyframes lie a chord of
    // the travelled distance between them apart (no shorter than 0.9 of it at the 2 m spacing).
    // The recording's first frame (t = 0) comes 25 ms before its first yaw-rate frame, so the first
    // keyframe has no heading and no pose (docs/verification.md, "Candidates").
    ASSERT_EQ(odometry.size(), geometry.size());
    EXPECT_FALSE(odometry[0]);
    for (std::size_t row = 1; row < odometry.size(); ++row)
      ASSERT_TRUE(odometry[row]) << "row " << row << ": a keyframe with CAN odometry has a pose";
    EXPECT_NEAR(std::hypot(odometry[1]->x, odometry[1]->y), 0.0, 1e-9);
    for (std::size_t row = 2; row < odometry.size(); ++row) {
      const double travelled = database.info(row).s_m - database.info(row - 1).s_m;
      const double chord = std::hypot(odometry[row]->x - odometry[row - 1]->x, odometry[row]->y - odometry[row - 1]->y);
      EXPECT_LE(chord, travelled + 1e-6) << "row " << row;
      EXPECT_GE(chord, 0.9 * travelled) << "row " << row;
    }
  }
  auto second = run_on(testing::forest_small_dir(), options, RunMode::kStepped, true, /*calibrated=*/true);
  std::size_t verified_against_first = 0;
  for (const auto& c : second.summary.closures) {
    if (c.accepted && c.match.session == first.summary.session && c.pose_source == "pnp")
      ++verified_against_first;
  }
  EXPECT_GE(verified_against_first, second.summary.keyframes / 2)
      << "the same drive again verifies against the map";
}

}  // namespace
}  // namespace retrace::pipeline
