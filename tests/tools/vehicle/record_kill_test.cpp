// Crash consistency of `retrace record` (issue 33, docs/reliability.md): SIGKILLed at seeded random
// moments while it records Aravis' fake camera and the looped CAN log of config/aravis-fake.toml.
// After each kill the recording must open and read back up to its last complete frame: every frame
// it lists decodes to an image of its camera's size, and a replay of it runs to its end.
//
// CTest runs a handful of trials; RETRACE_KILL_TRIALS=N runs N (docs/reliability.md has the
// 100-trial figures).
#include <csignal>
#include <cstdlib>
#include <filesystem>
#include <random>
#include <string>
#include <thread>

#include <fmt/format.h>
#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>

#include "drivers/recording/recording.h"
#include "tests/support/child_process.h"
#include "tests/support/test_support.h"

namespace retrace::tools {
namespace {

int trials() {
  const char* env = std::getenv("RETRACE_KILL_TRIALS");
  return env != nullptr && std::atoi(env) > 0 ? std::atoi(env) : 3;
}

TEST(KillRecord, ARecordingKilledAnywhereOpensWithEveryListedFrameWholeAndReplays) {
  const std::string binary = testing::retrace_binary();
  if (binary.empty()) GTEST_SKIP() << "RETRACE_BIN not set";
  testing::ScratchDir dir("kill_record");
  std::mt19937 rng(20261225);
  // The fake camera opens within about a second; kills before that find no recording yet.
  std::uniform_int_distribution<int> kill_after_ms(300, 4500);
  int opened = 0, not_started = 0;
  std::size_t frames_checked = 0, can_frames = 0;
  std::string last_with_frames;
  for (int trial = 0; trial < trials(); ++trial) {
    const std::string out = dir.file(fmt::format("rec-{}", trial));
    const int after_ms = kill_after_ms(rng);
    {
      testing::Child child({binary, "--log-level", "warn", "record", "--config",
                            std::string(RETRACE_SOURCE_DIR) + "/config/aravis-fake.toml", "--out", out},
                           dir.file(fmt::format("rec-{}.log", trial)));
      ASSERT_TRUE(child.spawned());
      std::this_thread::sleep_for(std::chrono::milliseconds(after_ms));
      ASSERT_TRUE(child.running()) << "the recorder stopped by itself within " << after_ms << " ms";
      child.signal(SIGKILL);
      child.wait(std::chrono::seconds(10));
    }
    if (!std::filesystem::exists(out + "/recording.yaml")) {
      ++not_started;
      continue;
    }
    auto recording = drivers::recording::Recording::open(out);
    ASSERT_TRUE(recording) << "trial " << trial << ", killed after " << after_ms << " ms: " << recording.message();
    ++opened;
    for (const auto& frame : recording->frames()) {
      const cv::Mat image = cv::imread(out + "/" + frame.file, cv::IMREAD_UNCHANGED);
      const auto& camera = recording->info().cameras[static_cast<std::size_t>(frame.camera)];
      ASSERT_FALSE(image.empty()) << "trial " << trial << ": " << frame.file << " does not decode";
      ASSERT_EQ(image.cols, camera.width) << frame.file;
      ASSERT_EQ(image.rows, camera.height) << frame.file;
      ++frames_checked;
    }
    can_frames += recording->can_frames().size();
    if (!recording->frames().empty()) last_with_frames = out;
  }
  std::printf("KillRecord: %d trials, %d recordings opened (%d killed before the recording existed), %zu "
              "frames decoded whole, %zu CAN frames, 0 bad\n",
              trials(), opened, not_started, frames_checked, can_frames);
  ASSERT_FALSE(last_with_frames.empty()) << "no trial was killed after its first frame";
  std::string output;
  EXPECT_EQ(testing::run_command(binary + " --log-level warn replay '" + last_with_frames + "' --fast", &output), 0)
      << output;
}

}  // namespace
}  // namespace retrace::tools
