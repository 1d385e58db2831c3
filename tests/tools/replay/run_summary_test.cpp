// The summary `retrace replay` and `retrace run` print at the end (format_run_summary,
// tools/retrace/pipeline_setup.h): scripts read its lines (tools/setup/*.sh, docs/evaluation.md),
// so the text is pinned here line by line on a summary with every part filled in.
#include <string>

#include <gtest/gtest.h>

#include "tools/retrace/pipeline_setup.h"

namespace retrace::tools {
namespace {

pipeline::LoopClosureEvent closure(pipeline::Direction direction, bool accepted) {
  pipeline::LoopClosureEvent c;
  c.direction = direction;
  c.accepted = accepted;
  return c;
}

TEST(RunSummaryText, EveryPartInItsFixedWording) {
  pipeline::RunSummary s;
  s.frames = 120;
  s.frame_errors = 2;
  s.odometry_unavailable = 3;
  s.device_gaps = 1;
  s.rig_cameras.push_back(
      {.camera = 1, .name = "right", .frame_errors = 4, .camera_dropped = 5, .keyframes_without = 6});
  s.distance_m = 12.34;
  s.keyframes = 7;
  s.preloaded_keyframes = 8;
  s.encode_errors = 9;
  s.closures = {closure(pipeline::Direction::kSame, true), closure(pipeline::Direction::kSame, false),
                closure(pipeline::Direction::kOpposite, false)};
  s.deadline_misses = 10;
  s.dropped = 11;
  s.camera_dropped = 12;
  s.sink_failures = 13;
  s.queues.push_back({.name = "encode",
                      .capacity = 4,
                      .policy = platform::QueuePolicy::kDropOldest,
                      .high_water = 3,
                      .dropped = 2});
  const TruthFunction truth = [](const pipeline::LoopClosureEvent&) {
    return TruthCheck{.known = true,
                      .agrees = true,
                      .has_pose = true,
                      .pose_ok = false,
                      .direction_labelled = true,
                      .direction_label_ok = true};
  };
  const std::string text = format_run_summary(s, 2.04, truth, {"the rule"});
  const std::string head =
      "frames: 120 (2 unreadable, 3 without odometry)\n"
      "camera gaps: 1 (see the \"device\" events)\n"
      "camera 1 (right), read alongside: 4 unreadable, 5 dropped, missing from 6 keyframes\n"
      "travelled distance: 12.3 m\n"
      "keyframes: 7 (8 from earlier sessions in the map, 9 failed to encode)\n"
      "loop closures (candidates above tau, after verification and neighbour confidence sharing):\n"
      "  the rule\n"
      "  opposite  accepted 0, rejected 1\n"
      "  same      accepted 1, rejected 1; 1 of 1 accepted agree with ground truth (view-overlap rule), 0 by "
      "the pose rule (1 with a pose); direction label right for 1 of 1\n"
      "deadline misses: 10, dropped: 11, camera dropped: 12, sink failures: 13\n"
      "queue encode: capacity 4, policy drop-oldest, high water 3, dropped 2\n"
      "latency per keyframe:\n";
  EXPECT_EQ(text.substr(0, head.size()), head);
  EXPECT_TRUE(text.ends_with("\nran for 2.0 s\n")) << text;
}

TEST(RunSummaryText, ALiveRunWithoutRecordsGivesTheCountsAndAnEmptyOneNone) {
  pipeline::RunSummary live;
  live.closures_accepted = 2;
  live.closures_rejected = 5;
  EXPECT_NE(format_run_summary(live, 0).find(
                "\n  accepted 2, rejected 5 (per direction: see the loop_closure events)\n"),
            std::string::npos);
  EXPECT_NE(format_run_summary(pipeline::RunSummary{}, 0).find("sharing):\n  none\n"), std::string::npos);
}

}  // namespace
}  // namespace retrace::tools
