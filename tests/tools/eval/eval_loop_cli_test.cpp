// `retrace eval loop`, `retrace eval drift` and `retrace report` end to end on the synthetic
// forest-small run (out and back) with events scripted from its ground truth: a keyframe every
// second, a loop closure with the true relative pose for every earlier keyframe within 3 m (and
// 20 s) that faces the same or the opposite way within 30 deg (a true revisit by the view-overlap
// rule), and one wrong accepted loop closure. Checks the outputs and that the numbers follow.
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iostream>

#include <fmt/format.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "drivers/recording/recording.h"
#include "tests/support/test_support.h"

namespace retrace::tools::eval {
namespace {

nlohmann::json read_json(const std::string& path) {
  std::ifstream f(path);
  EXPECT_TRUE(f) << path;
  return f ? nlohmann::json::parse(f) : nlohmann::json{};
}

std::string pose_json(const platform::Pose& p) {
  return fmt::format(R"({{"t":[{},{},{}],"q":[{},{},{},{}]}})", p.t.x(), p.t.y(), p.t.z(), p.q.w(), p.q.x(), p.q.y(),
                     p.q.z());
}

TEST(EvalLoopCommand, ScriptedEventsOnForestSmall) {
  const std::string binary = testing::retrace_binary();
  if (binary.empty()) GTEST_SKIP() << "RETRACE_BIN not set (run through ctest)";
  const std::string rec_dir = testing::forest_small_dir();
  auto recording = drivers::recording::Recording::open(rec_dir);
  ASSERT_TRUE(recording) << recording.message();
  const auto& gt = recording->groundtruth();
  ASSERT_GT(gt.size(), 100U);

  // Keyframes: one a second, from 1 s in (the odometry starts with the first CAN frame).
  std::vector<platform::StampedPose> keyframes;
  for (platform::TimeNs t = platform::kNsPerSecond; t <= gt.samples().back().t_ns; t += platform::kNsPerSecond) {
    auto p = gt.at(t);
    ASSERT_TRUE(p) << p.message();
    keyframes.push_back({t, *p});
  }
  testing::ScratchDir dir("eval_loop_cli");
  std::string events;
  int true_closures = 0;
  for (std::size_t q = 0; q < keyframes.size(); ++q) {
    events += fmt::format(R"({{"type":"keyframe","keyframe":{},"t_ns":{},"s_m":0,"session":0,"camera":0}})", q,
                          keyframes[q].t_ns) + "\n";
    for (std::size_t m = 0; m + 20 < q; ++m) {
      const platform::Pose& Q = keyframes[q].pose;
      const platform::Pose& M = keyframes[m].pose;
      if ((Q.t - M.t).norm() >= 3.0) continue;
      const Eigen::Vector2d hq = (Q.q * Eigen::Vector3d::UnitZ()).head<2>().normalized();
      const Eigen::Vector2d hm = (M.q * Eigen::Vector3d::UnitZ()).head<2>().normalized();
      const bool opposite = hq.dot(hm) < 0;
      if (std::abs(hq.dot(hm)) < std::cos(30.0 * M_PI / 180.0)) continue;  // side-on in the turning loop
      events += fmt::format(
          R"({{"type":"loop_closure","query":{{"keyframe":{},"t_ns":{},"s_m":0}},"match":{{"keyframe":{},"t_ns":{},"s_m":0,"session":0}},"score":0.9,"direction":"{}","accepted":true,"reason":"scripted","relative_pose":{}}})",
          q, keyframes[q].t_ns, m, keyframes[m].t_ns, opposite ? "opposite" : "same", pose_json(M.inverse() * Q)) + "\n";
      ++true_closures;
    }
  }
  ASSERT_GT(true_closures, 0) << "forest-small is out and back: the way back passes the way out";
  // One wrong accepted closure: the last keyframe "seen" from the middle one, with a made-up pose.
  events += fmt::format(
      R"({{"type":"loop_closure","query":{{"keyframe":{},"t_ns":{},"s_m":0}},"match":{{"keyframe":{},"t_ns":{},"s_m":0}},"score":0.5,"direction":"same","accepted":true,"reason":"wrong","relative_pose":{{"t":[0,0,5],"q":[1,0,0,0]}}}})",
      keyframes.size() - 1, keyframes.back().t_ns, keyframes.size() / 2, keyframes[keyframes.size() / 2].t_ns) + "\n";
  const std::string events_path = dir.file("events.jsonl");
  testing::write_text(events_path, events);

  std::string output;
  const std::string loop_out = dir.file("loop");
  ASSERT_EQ(testing::run_command(binary + " eval loop '" + events_path + "' '" + rec_dir + "' --out '" + loop_out + "'",
                                 &output),
            0)
      << output;
  std::cout << output;
  const auto loop = read_json(loop_out + "/loop_eval.json");
  EXPECT_NE(loop["command"].get<std::string>().find("retrace eval loop"), std::string::npos);
  // Both rules are printed and recorded.
  EXPECT_NE(output.find("pose rule: 1.5 m / 10 deg (opposite regressed: 3 m / 10 deg)"), std::string::npos)
      << output;
  EXPECT_NE(output.find("view-overlap rule: same direction within 5 m"), std::string::npos) << output;
  EXPECT_EQ(loop["rules"]["pose"], "pose rule: 1.5 m / 10 deg (opposite regressed: 3 m / 10 deg)");
  // The scripted closures carry the true pose: correct by the pose rule too, the wrong one is not;
  // their labels follow ground truth.
  const auto& levels = loop["accepted"]["all"];
  EXPECT_EQ(levels["accepted"].get<int>(), true_closures + 1);
  EXPECT_EQ(levels["view_overlap"]["correct"].get<int>(), true_closures);
  EXPECT_EQ(levels["pose"]["correct"].get<int>(), true_closures);
  EXPECT_GE(levels["direction_label"]["agrees"].get<int>(), true_closures);
  EXPECT_NEAR(levels["errors_of_overlap_correct"]["median_translation_m"].get<double>(), 0.0, 1e-3);
  EXPECT_GT(loop["accepted"]["opposite"]["pose"]["correct"].get<int>(), 0);
  EXPECT_TRUE(std::filesystem::exists(loop_out + "/loop_levels.csv"));
  const auto& after = loop["stages"][1];
  EXPECT_EQ(after["stage"], "after");
  // Every scripted closure is within 3 m of a 5 m radius, with the true direction: valid. The wrong
  // one is not. So precision = n / (n + 1).
  EXPECT_EQ(after["all"]["candidates"].get<int>(), true_closures + 1);
  EXPECT_EQ(after["all"]["valid"].get<int>(), true_closures);
  EXPECT_GT(after["opposite"]["valid"].get<int>(), 0);
  EXPECT_EQ(after["outcomes"]["no_match"].get<int>() + after["outcomes"]["single_valid"].get<int>() +
                after["outcomes"]["multiple_valid"].get<int>() +
                after["outcomes"]["valid_with_false_positives"].get<int>() + after["outcomes"]["invalid"].get<int>(),
            static_cast<int>(keyframes.size()));
  EXPECT_TRUE(std::filesystem::exists(loop_out + "/loop_eval.csv"));
  EXPECT_TRUE(std::filesystem::exists(loop_out + "/loop.png")) << output;

  const std::string drift_out = dir.file("drift");
  ASSERT_EQ(testing::run_command(binary + " eval drift '" + events_path + "' '" + rec_dir + "' --out '" + drift_out +
                                     "'",
                                 &output),
            0)
      << output;
  std::cout << output;
  const auto drift = read_json(drift_out + "/drift_eval.json");
  EXPECT_EQ(drift["counts"]["nodes"].get<std::size_t>(), keyframes.size());
  EXPECT_EQ(drift["counts"]["loop_closures"].get<int>(), true_closures + 1);
  ASSERT_GE(drift["estimates"].size(), 1U);
  const double odometry_ate = drift["estimates"][0]["ate_rmse_m"].get<double>();
  EXPECT_TRUE(std::isfinite(odometry_ate));
  EXPECT_GT(odometry_ate, 0.0);  // the synthetic odometry has noise, slip and a yaw-rate bias
  if (drift["estimates"].size() > 1) {  // built with Ceres: dead reckoning, the robust back end, plain
    ASSERT_EQ(drift["estimates"].size(), 3U);
    const double with_loops = drift["estimates"][1]["ate_rmse_m"].get<double>();
    EXPECT_EQ(drift["estimates"][1]["back_end"], "robust");  // --robust on is the default
    EXPECT_LT(with_loops, odometry_ate) << "true loop closures (and one rejected wrong one) must help";
    const double plain = drift["ate_rmse_m"]["plain"].get<double>();
    const double robust = drift["ate_rmse_m"]["robust"].get<double>();
    EXPECT_DOUBLE_EQ(robust, with_loops);
    EXPECT_LE(robust, plain) << "the wrong closure must not bend the robust estimate more than least squares";
    // The wrong closure is the last loop edge; the chi-square gate drops it.
    const auto rejected = drift["back_ends"]["robust"]["rejected_loops"].get<std::vector<int>>();
    EXPECT_NE(std::find(rejected.begin(), rejected.end(), true_closures), rejected.end())
        << drift["back_ends"].dump();
    EXPECT_NE(output.find("ATE RMSE: dead reckoning"), std::string::npos) << output;
  }
  EXPECT_TRUE(std::filesystem::exists(drift_out + "/drift.png")) << output;

  const std::string report_out = dir.file("report");
  ASSERT_EQ(testing::run_command(binary + " report --out '" + report_out + "' '" + loop_out + "' '" + drift_out + "'",
                                 &output),
            0)
      << output;
  std::ifstream page(report_out + "/index.html");
  ASSERT_TRUE(page);
  const std::string html((std::istreambuf_iterator<char>(page)), std::istreambuf_iterator<char>());
  EXPECT_NE(html.find("Causal loop closure"), std::string::npos);
  EXPECT_NE(html.find("Drift reduction"), std::string::npos);
  EXPECT_NE(html.find("retrace eval drift"), std::string::npos);  // the command from the JSON
  EXPECT_NE(html.find("<img src=\"fig01_loop.png\""), std::string::npos);
  EXPECT_TRUE(std::filesystem::exists(report_out + "/fig02_drift.png"));
  // A folder without eval outputs is refused.
  EXPECT_NE(testing::run_command(binary + " report --out '" + report_out + "' '" + dir.file("none") + "'", &output), 0);
}

}  // namespace
}  // namespace retrace::tools::eval
