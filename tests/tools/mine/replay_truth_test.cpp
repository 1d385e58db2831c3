// The method end to end, as a user replays a run: `retrace replay --stepped` with the bundled models
// and config/replay.toml on a forest run with same-direction revisits (config/worlds/
// forest-small-twice.toml, a seed no model or threshold was made from). Every accepted loop closure
// must be right by the pose rule (tools/eval/closure_truth.h: its published relative pose within
// 1.5 m / 10 deg of ground truth), its direction label must agree with ground truth, and the
// replay's own summary must count the same.
#include <cmath>
#include <filesystem>
#include <fstream>
#include <regex>
#include <sstream>
#include <string>

#include <gtest/gtest.h>

#include "drivers/recording/recording.h"
#include "tests/support/test_support.h"
#include "tools/eval/closure_truth.h"
#include "tools/eval/loop_eval.h"

namespace retrace::tools::eval {
namespace {

namespace fs = std::filesystem;

TEST(ShippedModels, SteppedReplayAcceptsOnlyClosuresWhosePoseGroundTruthConfirms) {
  const std::string binary = testing::retrace_binary();
  ASSERT_FALSE(binary.empty()) << "RETRACE_BIN is not set";
  const fs::path source = fs::path(testing::test_data_dir()) / ".." / "..";
  testing::ScratchDir dir("replay_truth");
  const std::string run = dir.file("run");
  std::string output;
  ASSERT_EQ(testing::run_command(binary + " --log-level warn synth --world '" +
                                     (source / "config" / "worlds" / "forest-small-twice.toml").string() +
                                     "' --seed 3 --out '" + run + "'",
                                 &output),
            0)
      << output;
  const std::string events_file = dir.file("events.jsonl");
  output.clear();
  ASSERT_EQ(testing::run_command(binary + " --log-level warn replay '" + run + "' --config '" +
                                     (source / "config" / "replay.toml").string() + "' --stepped --events '" +
                                     events_file + "'",
                                 &output),
            0)
      << output;

  auto recording = drivers::recording::Recording::open(run);
  ASSERT_TRUE(recording) << recording.message();
  auto hfov = groundtruth_hfov(recording->info());
  ASSERT_TRUE(hfov) << hfov.message();
  std::ifstream in(events_file);
  std::stringstream text;
  text << in.rdbuf();
  auto log = parse_event_log(text.str(), events_file);
  ASSERT_TRUE(log) << log.message();

  const ClosureTruthOptions options;
  int accepted = 0;
  int same_accepted = 0;
  int pose_right = 0;
  for (const auto& closure : log->loop_closures) {
    if (!closure.accepted) continue;
    ++accepted;
    same_accepted += closure.direction == pipeline::Direction::kSame;
    const ClosureTruth truth = judge_closure(closure, recording->groundtruth(), *hfov, options);
    ASSERT_TRUE(truth.has_truth);
    EXPECT_TRUE(truth.pose_ok) << "query " << closure.query.keyframe << " match " << closure.match.keyframe
                               << ": pose " << truth.translation_error_m << " m, " << truth.rotation_error_deg
                               << " deg off (" << closure.pose_source << ", " << closure.reason << ")";
    EXPECT_TRUE(truth.direction_label_ok) << "query " << closure.query.keyframe;
    pose_right += truth.pose_ok;
  }
  // The second pass in the first pass's direction revisits most of the road: geometry must find it.
  EXPECT_GE(same_accepted, 8) << output;
  EXPECT_EQ(pose_right, accepted);

  // The replay's summary counts the same closures by the same rule.
  std::smatch m;
  ASSERT_TRUE(std::regex_search(
      output, m, std::regex(R"(same +accepted (\d+), rejected \d+;.*?(\d+) by the pose rule)")))
      << output;
  EXPECT_EQ(std::stoi(m[1]), same_accepted);
  EXPECT_EQ(std::stoi(m[2]), same_accepted);
}

// A rig (the forest-rig preset: a front stereo pair and a rear camera) driven out and back: every
// revisit is an opposite-direction one for the vehicle. With `pipeline.cameras = [0, 2]`
// (config/replay-rig.toml) the rear camera now matches the front pair then: each accepted closure
// must be right by the pose rule between the two cameras that took the views, say that the views
// face the same way while the vehicle drove the other way, and carry the pose between the two
// vehicle poses. The front camera alone accepts nothing wrong.
TEST(ShippedModels, ARigsRearCameraClosesTheReturnPassAgainstTheFrontCameraWithVehiclePoses) {
  const std::string binary = testing::retrace_binary();
  ASSERT_FALSE(binary.empty()) << "RETRACE_BIN is not set";
  const fs::path source = fs::path(testing::test_data_dir()) / ".." / "..";
  testing::ScratchDir dir("replay_truth_rig");
  const std::string run = dir.file("run");
  std::string output;
  ASSERT_EQ(testing::run_command(
                binary + " --log-level warn synth --preset forest-rig --seed 3 --out '" + run + "'", &output),
            0)
      << output;
  auto recording = drivers::recording::Recording::open(run);
  ASSERT_TRUE(recording) << recording.message();
  ASSERT_EQ(recording->info().cameras.size(), 3u);
  auto hfov = groundtruth_hfov(recording->info());
  ASSERT_TRUE(hfov) << hfov.message();
  auto rig = cameras_in_groundtruth_frame(recording->info());
  ASSERT_TRUE(rig) << rig.message();
  const platform::Pose T_vehicle_gt = recording->info().cameras[0].T_vehicle_cam;

  auto replay = [&](const std::string& config, const std::string& name) {
    const std::string events_file = dir.file(name + ".jsonl");
    std::string out;
    EXPECT_EQ(testing::run_command(binary + " --log-level warn replay '" + run + "' --config '" +
                                       (source / "config" / config).string() + "' --stepped --events '" +
                                       events_file + "'",
                                   &out),
              0)
        << out;
    std::ifstream in(events_file);
    std::stringstream text;
    text << in.rdbuf();
    auto log = parse_event_log(text.str(), events_file);
    EXPECT_TRUE(log) << log.message();
    return log ? *log : EventLog{};
  };

  const ClosureTruthOptions options;
  const EventLog with_rig = replay("replay-rig.toml", "rig");
  int rear_to_front = 0;
  for (const auto& closure : with_rig.loop_closures) {
    if (!closure.accepted) continue;
    const ClosureTruth truth =
        judge_closure(closure, recording->groundtruth(), *hfov, options, pipeline::Direction::kUnknown, *rig);
    ASSERT_TRUE(truth.has_truth);
    EXPECT_TRUE(truth.pose_ok) << "query " << closure.query.keyframe << " (camera " << closure.query.camera
                               << ") match " << closure.match.keyframe << " (camera " << closure.match.camera
                               << "): " << truth.translation_error_m << " m, " << truth.rotation_error_deg
                               << " deg off";
    EXPECT_TRUE(truth.direction_label_ok) << "query " << closure.query.keyframe;
    if (closure.query.camera == closure.match.camera) continue;
    ++rear_to_front;
    EXPECT_EQ(closure.view, pipeline::Direction::kSame);
    EXPECT_EQ(closure.direction, pipeline::Direction::kOpposite);
    // The pose between the vehicles against ground truth: T_world_vehicle = T_world_gt · T_vehicle_gt⁻¹.
    ASSERT_TRUE(closure.relative_pose_vehicle);
    auto q = recording->groundtruth().at(closure.query.t_ns);
    auto m = recording->groundtruth().at(closure.match.t_ns);
    ASSERT_TRUE(q && m);
    const platform::Pose truth_vehicle =
        (*m * T_vehicle_gt.inverse()).inverse() * (*q * T_vehicle_gt.inverse());
    EXPECT_LT((closure.relative_pose_vehicle->t - truth_vehicle.t).norm(), 0.5)
        << "query " << closure.query.keyframe;
    EXPECT_LT(platform::rotation_angle(closure.relative_pose_vehicle->q, truth_vehicle.q), 2.0 * M_PI / 180.0)
        << "query " << closure.query.keyframe;
  }
  // Most of the return pass sees the out pass through the rear camera (13 closures at this seed).
  EXPECT_GE(rear_to_front, 8);

  const EventLog front_only = replay("replay.toml", "front");
  for (const auto& closure : front_only.loop_closures) {
    if (!closure.accepted) continue;
    const ClosureTruth truth = judge_closure(closure, recording->groundtruth(), *hfov, options);
    EXPECT_TRUE(truth.pose_ok) << "front camera alone, query " << closure.query.keyframe;
  }
}

}  // namespace
}  // namespace retrace::tools::eval
