// `retrace record` end to end: Aravis' fake camera in-process (its frames filled with known images
// through the fill-pattern callback) and a CAN log through the candump bus, recorded; then
// `retrace replay` of the recording gives the same frames, timestamps, images (within JPEG
// tolerance) and travelled distance. Also the stops: the free-disk guard (through its seam) and
// SIGINT to the real binary, each leaving a valid recording.
#include "tools/retrace/record.h"

#include <regex>

#include <arv.h>
#include <gtest/gtest.h>
#include <opencv2/imgproc.hpp>

#include "drivers/camera/aravis/aravis_camera.h"
#include "drivers/recording/recording.h"
#include "tests/drivers/vehicle/aravis_feed.h"
#include "tests/tools/vehicle/vehicle_fixture.h"

namespace retrace::tools {
namespace {

using testing::ScratchDir;

constexpr int kWidth = 320;
constexpr int kHeight = 240;

// Images the fake sensor shows in turn: smooth (JPEG keeps them well), far apart from each other.
std::vector<cv::Mat> feed_images() {
  std::vector<cv::Mat> images;
  for (int k = 0; k < 4; ++k) {
    cv::Mat image(kHeight, kWidth, CV_8UC1);
    for (int y = 0; y < kHeight; ++y) {
      for (int x = 0; x < kWidth; ++x) {
        const double phase = k == 0 ? x : k == 1 ? y : k == 2 ? x + y : kWidth - x;
        image.at<std::uint8_t>(y, x) = static_cast<std::uint8_t>(40 + k * 40 + 30 * std::sin(phase / 25.0));
      }
    }
    images.push_back(image);
  }
  return images;
}

double mean_abs_difference(const cv::Mat& a, const cv::Mat& b) {
  cv::Mat diff;
  cv::absdiff(a, b, diff);
  return cv::mean(diff)[0];
}

std::string number_after(const std::string& text, const std::string& label) {
  std::smatch m;
  if (!std::regex_search(text, m, std::regex(label + "([0-9.]+)"))) return "";
  return m[1];
}

class Record : public ::testing::Test {
 protected:
  void SetUp() override {
    feed_.images = feed_images();
    testing::write_log(dir_.path() / "drive.log", log_);
    config_ = dir_.file("vehicle.toml");
    testing::write_text(config_, testing::fake_camera_config(kWidth, kHeight, 20, "drive.log"));
    hooks_.devices = [this](drivers::device::DeviceConfig& devices) {
      for (auto& camera : devices.cameras) {
        if (auto* options = camera.options_as<drivers::aravis::AravisOptions>()) {
          options->on_open = [this](ArvCamera* arv) { testing::feed_fake_camera(arv, &feed_); };
        }
      }
    };
  }

  ScratchDir dir_{"record"};
  testing::AravisFeed feed_;
  std::vector<drivers::CanFrame> log_ = testing::wheel_speed_log();
  std::string config_;
  RecordHooks hooks_;
};

TEST_F(Record, ReplayOfTheRecordingGivesTheSameFramesImagesAndDistance) {
  RecordOptions options;
  options.config = config_;
  options.out = dir_.file("rec");
  options.duration_s = 2.0;  // longer than the 1 s CAN log: all of it is recorded
  options.min_free_mb = 0;
  std::atomic<bool> stop{false};
  auto summary = record(options, stop, hooks_);
  ASSERT_TRUE(summary) << summary.message();
  EXPECT_EQ(summary->stop_reason, "duration reached");
  ASSERT_EQ(summary->cameras.size(), 1U);
  ASSERT_GT(summary->cameras[0].frames, 5U);
  EXPECT_EQ(summary->cameras[0].faults, 0U);
  ASSERT_EQ(summary->buses.size(), 1U);
  EXPECT_EQ(summary->buses[0].frames, log_.size());
  const double log_distance = testing::distance_of(log_);
  ASSERT_GT(log_distance, 1.0);
  EXPECT_NEAR(summary->distance_m, log_distance, 1e-6);

  // What was written: every frame, with the times the recorder saw, and the fed images.
  auto recording = drivers::recording::Recording::open(options.out);
  ASSERT_TRUE(recording) << recording.message();
  ASSERT_EQ(recording->frames().size(), summary->cameras[0].frames);
  ASSERT_EQ(recording->frames().size(), summary->frame_times.size());
  for (std::size_t i = 0; i < recording->frames().size(); ++i) {
    EXPECT_EQ(recording->frames()[i].t_ns, summary->frame_times[i]) << i;
    auto image = recording->load_image(recording->frames()[i]);
    ASSERT_TRUE(image) << image.message();
    cv::Mat grey;
    cv::cvtColor(*image, grey, cv::COLOR_BGR2GRAY);
    std::vector<double> errors;
    for (const auto& fed : feed_.images) errors.push_back(mean_abs_difference(grey, fed));
    std::sort(errors.begin(), errors.end());
    // One fed image within JPEG tolerance, the others far off: the frame is that image.
    EXPECT_LT(errors[0], 2.0) << "frame " << i;
    EXPECT_GT(errors[1], 20.0) << "frame " << i;
  }
  EXPECT_EQ(recording->can_frames().size(), log_.size());
  ASSERT_EQ(recording->info().can_signals.size(), 1U);
  EXPECT_EQ(recording->info().can_signals[0].kind, "j1939_ccvs");

  // `retrace replay` of it, the command a user runs on the bench.
  const std::string binary = testing::retrace_binary();
  if (binary.empty()) GTEST_SKIP() << "RETRACE_BIN not set";
  std::string output;
  ASSERT_EQ(testing::run_command(binary + " replay --fast " + options.out, &output), 0) << output;
  EXPECT_EQ(number_after(output, "camera left: "), std::to_string(summary->cameras[0].frames)) << output;
  EXPECT_NEAR(std::stod(number_after(output, "travelled distance: ")), log_distance, 1e-3) << output;
}

TEST_F(Record, TheDiskGuardStopsCleanlyWithAValidRecording) {
  RecordOptions options;
  options.config = config_;
  options.out = dir_.file("rec");
  options.min_free_mb = 100;
  // Plenty of space at the start, then 1 MB: the guard's second look stops the recording.
  std::atomic<int> checks{0};
  hooks_.free_bytes = [&](const std::string&) -> std::uint64_t {
    return checks++ == 0 ? std::uint64_t{10} << 30 : std::uint64_t{1} << 20;
  };
  std::atomic<bool> stop{false};
  auto summary = record(options, stop, hooks_);
  ASSERT_TRUE(summary) << summary.message();
  EXPECT_GE(checks.load(), 2);
  EXPECT_NE(summary->stop_reason.find("free disk space 1 MB below --min-free-mb 100"), std::string::npos)
      << summary->stop_reason;
  EXPECT_NE(format_summary(*summary, options.out).find("stopped: free disk space"), std::string::npos);
  auto recording = drivers::recording::Recording::open(options.out);
  ASSERT_TRUE(recording) << recording.message();
  EXPECT_EQ(recording->frames().size(), summary->cameras[0].frames);
}

TEST_F(Record, TooLittleFreeSpaceAtTheStartIsAnError) {
  RecordOptions options;
  options.config = config_;
  options.out = dir_.file("rec");
  options.min_free_mb = 100;
  hooks_.free_bytes = [](const std::string&) -> std::uint64_t { return 0; };
  std::atomic<bool> stop{false};
  auto summary = record(options, stop, hooks_);
  ASSERT_FALSE(summary);
  EXPECT_NE(summary.message().find("below --min-free-mb 100"), std::string::npos) << summary.message();
}

TEST_F(Record, SigintMidRecordLeavesAValidRecording) {
  const std::string binary = testing::retrace_binary();
  if (binary.empty()) GTEST_SKIP() << "RETRACE_BIN not set";
  // The real binary: its own process, its own fake camera (default pattern), a real signal.
  const std::string out = dir_.file("rec");
  testing::Child child({binary, "record", "--config", config_, "--out", out, "--min-free-mb", "0"},
                       dir_.file("record.out"));
  ASSERT_TRUE(child.spawned());
  // Mid-record: some frames are on disk, and the recording already opens with them (recording.yaml
  // is written at the start, each frame's line after its image: docs/recording-format.md).
  ASSERT_TRUE(testing::eventually([&] { return testing::count_lines(out + "/frames.csv") > 10 || !child.running(); },
                                  std::chrono::seconds(60)));
  ASSERT_TRUE(child.running()) << platform::read_file(dir_.file("record.out")).value_or("");
  auto so_far = drivers::recording::Recording::open(out);
  ASSERT_TRUE(so_far) << so_far.message();
  EXPECT_GE(so_far->frames().size(), 10U);
  child.signal(SIGINT);
  EXPECT_EQ(child.wait(std::chrono::seconds(60)), 0);
  const std::string printed = platform::read_file(dir_.file("record.out")).value_or("");
  EXPECT_NE(printed.find("stopped: stop requested"), std::string::npos) << printed;
  auto recording = drivers::recording::Recording::open(out);
  ASSERT_TRUE(recording) << recording.message();
  EXPECT_GT(recording->frames().size(), 10U);
  EXPECT_EQ(number_after(printed, "camera left: "), std::to_string(recording->frames().size())) << printed;
}

// A full disk (issue 33, docs/deployment.md): a recorder has nothing to go on for, so it stops at
// the first refused write with the recording valid up to its last complete frame, and says so by
// its exit status (3). No file may grow past 12 blocks here (`ulimit -f`, SIGXFSZ ignored, so a write
// fails with EFBIG as on a full disk): the first image already does not fit.
TEST_F(Record, AFullDiskStopsTheRecordingValidWithExitStatus3) {
  const std::string binary = testing::retrace_binary();
  if (binary.empty()) GTEST_SKIP() << "RETRACE_BIN not set";
  const std::string out = dir_.file("rec");
  std::string printed;
  const int rc = testing::run_command(
      "trap '' XFSZ; ulimit -f 12; exec '" + binary + "' --log-level warn record --config '" + config_ +
          "' --out '" + out + "' --duration-s 20 --min-free-mb 0",
      &printed);
  EXPECT_EQ(rc, 3) << printed;
  EXPECT_NE(printed.find("stopped: write failed"), std::string::npos) << printed;
  auto recording = drivers::recording::Recording::open(out);
  ASSERT_TRUE(recording) << recording.message();
  for (const auto& frame : recording->frames()) EXPECT_TRUE(std::filesystem::exists(out + "/" + frame.file));
}

}  // namespace
}  // namespace retrace::tools
