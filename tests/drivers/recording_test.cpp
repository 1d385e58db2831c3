// Recording format v1: the writer and reader agree, output is deterministic, and every kind of
// broken recording is refused with a message naming the file and the line (and field).
#include "drivers/recording/recording.h"

#include <filesystem>
#include <fstream>

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>

#include "platform/text.h"
#include "tests/drivers/recording_fixture.h"
#include "tests/support/test_support.h"

namespace retrace::drivers::recording {
namespace {

namespace fs = std::filesystem;
using retrace::testing::ScratchDir;
using retrace::testing::write_text;

std::string read(const fs::path& path) { return platform::read_file(path.string()).value_or(""); }

// Replaces the first occurrence of `from` in a file.
void edit(const fs::path& path, const std::string& from, const std::string& to) {
  std::string text = read(path);
  const auto at = text.find(from);
  ASSERT_NE(at, std::string::npos) << from << " not in " << path;
  text.replace(at, from.size(), to);
  write_text(path, text);
}

#define EXPECT_CONTAINS(text, part) EXPECT_NE(std::string(text).find(part), std::string::npos) << (text)

class RecordingTest : public ::testing::Test {
 protected:
  RecordingTest() : scratch_("recording") {}
  void SetUp() override {
    const auto status = retrace::testing::write_tiny_recording(dir());
    ASSERT_TRUE(status) << status.message();
  }
  std::string dir() const { return scratch_.file("rec"); }
  fs::path file(const std::string& name) const { return fs::path(dir()) / name; }
  // Opens the recording expecting failure; returns the message.
  std::string open_error() const {
    auto recording = Recording::open(dir());
    EXPECT_FALSE(recording) << "opened a broken recording";
    return recording ? std::string() : recording.message();
  }

  ScratchDir scratch_;
};

TEST_F(RecordingTest, ReadsWhatTheWriterWrote) {
  auto recording = Recording::open(dir());
  ASSERT_TRUE(recording) << recording.message();
  const RecordingInfo& info = recording->info();
  const RecordingInfo expected = retrace::testing::tiny_info();
  EXPECT_EQ(info.format_version, 1);
  EXPECT_EQ(info.name, "tiny");
  EXPECT_EQ(info.created_by, "driver tests");
  ASSERT_EQ(info.cameras.size(), 2u);
  for (std::size_t i = 0; i < 2; ++i) {
    EXPECT_EQ(info.cameras[i].name, expected.cameras[i].name);
    EXPECT_EQ(info.cameras[i].width, 32);
    EXPECT_EQ(info.cameras[i].height, 24);
    EXPECT_EQ(info.cameras[i].fx, 20.0);
    EXPECT_EQ(info.cameras[i].cx, 15.5);
    EXPECT_EQ(info.cameras[i].distortion, expected.cameras[i].distortion);
    EXPECT_TRUE(info.cameras[i].T_vehicle_cam.t.isApprox(expected.cameras[i].T_vehicle_cam.t));
    EXPECT_LT(platform::rotation_angle(info.cameras[i].T_vehicle_cam.q, expected.cameras[i].T_vehicle_cam.q),
              1e-9);
  }
  ASSERT_EQ(info.stereo.size(), 1u);
  EXPECT_EQ(info.stereo[0].baseline_m, 0.3);
  ASSERT_EQ(info.can_signals.size(), 2u);
  EXPECT_EQ(info.can_signals[1].role, "yaw_rate");
  EXPECT_EQ(info.can_signals[1].source_address, 0x0B);
  EXPECT_EQ(info.groundtruth_frame, "left");

  ASSERT_EQ(recording->frames().size(), 10u);
  for (std::size_t i = 0; i < recording->frames().size(); ++i) {
    const FrameEntry& entry = recording->frames()[i];
    EXPECT_EQ(entry.camera, static_cast<int>(i % 2)) << "merged in time order";
    if (i > 0) {
      EXPECT_GT(entry.t_ns, recording->frames()[i - 1].t_ns);
    }
  }
  EXPECT_EQ(recording->frames()[0].file, "left/000000.png");
  EXPECT_EQ(recording->frames()[0].t_ns, platform::kNsPerSecond);
  EXPECT_EQ(recording->camera_index("right"), 1);
  EXPECT_EQ(recording->camera_index("middle"), -1);

  EXPECT_EQ(recording->can_frames().size(), 2u * 13u);
  ASSERT_EQ(recording->can_interfaces().size(), 1u);
  EXPECT_EQ(recording->can_interfaces()[0], "can0");
  EXPECT_EQ(recording->can_frames()[0], j1939::encode_ccvs(900 * platform::kNsPerMs, 2.0, 0));

  ASSERT_TRUE(recording->has_groundtruth());
  ASSERT_EQ(recording->groundtruth().size(), 5u);
  EXPECT_EQ(recording->groundtruth().samples()[2].t_ns, 1'200'000'000);
  EXPECT_NEAR(recording->groundtruth().samples()[2].pose.t.x(), 0.4, 1e-9);

  auto image = recording->load_image(recording->frames()[3]);  // right, index 1
  ASSERT_TRUE(image) << image.message();
  EXPECT_EQ(image->at<cv::Vec3b>(5, 5)[0], retrace::testing::tiny_pixel(1, 1));
}

TEST_F(RecordingTest, OutputIsByteIdentical) {
  const std::string again = scratch_.file("again");
  ASSERT_TRUE(retrace::testing::write_tiny_recording(again));
  std::vector<std::string> names;
  for (const auto& entry : fs::recursive_directory_iterator(dir())) {
    if (entry.is_regular_file()) names.push_back(fs::relative(entry.path(), dir()).string());
  }
  EXPECT_EQ(names.size(), 4u + 10u);
  for (const auto& name : names) {
    EXPECT_EQ(read(fs::path(dir()) / name), read(fs::path(again) / name)) << name;
  }
  EXPECT_EQ(read(file("frames.csv")).substr(0, 42), "timestamp_ns,camera,file\n1000000000,left,l");
  EXPECT_CONTAINS(read(file("groundtruth.tum")), "\n1.200000000 0.400000000 ");
}

TEST_F(RecordingTest, JpegRecordingOpens) {
  const std::string jpeg = scratch_.file("jpeg");
  retrace::testing::TinyRecordingSpec spec;
  spec.encoding = ImageEncoding::kJpeg;
  ASSERT_TRUE(retrace::testing::write_tiny_recording(jpeg, spec));
  auto recording = Recording::open(jpeg);
  ASSERT_TRUE(recording) << recording.message();
  EXPECT_EQ(recording->frames()[0].file, "left/000000.jpg");
  auto image = recording->load_image(recording->frames()[0]);
  ASSERT_TRUE(image) << image.message();
  EXPECT_NEAR(image->at<cv::Vec3b>(5, 5)[1], retrace::testing::tiny_pixel(0, 0), 2);
}

TEST_F(RecordingTest, WriterRefusesBadInput) {
  EXPECT_FALSE(RecordingWriter::create(dir(), retrace::testing::tiny_info())) << "folder not empty";
  auto writer = RecordingWriter::create(scratch_.file("w"), retrace::testing::tiny_info());
  ASSERT_TRUE(writer) << writer.message();
  const cv::Mat good(24, 32, CV_8UC3, cv::Scalar::all(1));
  EXPECT_TRUE(writer->add_frame(0, 100, good));
  EXPECT_FALSE(writer->add_frame(0, 100, good)) << "same time";
  EXPECT_FALSE(writer->add_frame(2, 200, good)) << "no such camera";
  EXPECT_FALSE(writer->add_frame(0, 200, cv::Mat(10, 10, CV_8UC3))) << "wrong size";
  EXPECT_TRUE(writer->add_groundtruth(5, platform::Pose()));
  EXPECT_FALSE(writer->add_groundtruth(5, platform::Pose())) << "same time";
  CanFrame bad;
  bad.id = 0x800;
  EXPECT_FALSE(writer->add_can_frame(bad)) << "standard id out of range";

  RecordingInfo info = retrace::testing::tiny_info();
  info.stereo[0].baseline_m = 0.5;
  auto wrong = RecordingWriter::create(scratch_.file("x"), info);
  ASSERT_FALSE(wrong);
  EXPECT_CONTAINS(wrong.message(), "baseline_m");
}

// A writer killed before finish() (retrace record under SIGKILL: tests/tools/vehicle) leaves a
// recording that opens with every frame it listed.
TEST_F(RecordingTest, AnUnfinishedWriterLeavesARecordingOfItsCompleteFrames) {
  const std::string unfinished = scratch_.file("unfinished");
  {
    auto writer = RecordingWriter::create(unfinished, retrace::testing::tiny_info());
    ASSERT_TRUE(writer);
    ASSERT_TRUE(writer->add_frame(0, 1, cv::Mat(24, 32, CV_8UC3, cv::Scalar::all(0))));
    ASSERT_TRUE(writer->add_frame(0, 2, cv::Mat(24, 32, CV_8UC3, cv::Scalar::all(9))));
  }
  auto recording = Recording::open(unfinished);
  ASSERT_TRUE(recording) << recording.message();
  EXPECT_EQ(recording->frames().size(), 2u);
}

// The last line of frames.csv, can.log or groundtruth.tum cut off by a kill (no line end) is
// ignored; the same text with its line end is an error as before.
TEST_F(RecordingTest, ALastLineCutOffByAKillIsIgnoredAndTheRestReads) {
  const std::string dir = scratch_.file("cut-off");
  {
    auto writer = RecordingWriter::create(dir, retrace::testing::tiny_info());
    ASSERT_TRUE(writer);
    ASSERT_TRUE(writer->add_frame(0, 1000, cv::Mat(24, 32, CV_8UC3, cv::Scalar::all(0))));
    ASSERT_TRUE(writer->add_frame(0, 2000, cv::Mat(24, 32, CV_8UC3, cv::Scalar::all(9))));
    CanFrame can;
    can.t_ns = 1500;
    can.id = 0x123;
    can.length = 2;
    ASSERT_TRUE(writer->add_can_frame(can));
    ASSERT_TRUE(writer->finish());
  }
  auto append = [&](const char* file, const std::string& text) {
    std::ofstream(dir + "/" + file, std::ios::app) << text;
  };
  const std::string camera = retrace::testing::tiny_info().cameras[0].name;
  for (const auto& [file, tail] : {std::pair{"frames.csv", std::string("3000,") + camera.substr(0, 1)},
                                   std::pair{"frames.csv", "3000," + camera + "," + camera + "/0000"},
                                   std::pair{"can.log", std::string("(0.000002000) can0 12")}}) {
    const std::string before = retrace::platform::read_file(dir + "/" + file).value();
    append(file, tail);
    auto recording = Recording::open(dir);
    ASSERT_TRUE(recording) << file << " + '" << tail << "': " << recording.message();
    EXPECT_EQ(recording->frames().size(), 2u) << tail;
    EXPECT_EQ(recording->can_frames().size(), 1u) << tail;
    append(file, "\n");  // a whole line that does not parse is an error, as before
    EXPECT_FALSE(Recording::open(dir)) << file << " + '" << tail << "\\n'";
    std::ofstream(dir + "/" + file, std::ios::trunc) << before;
  }
}

// Broken recordings: each message names the file and the line.

TEST_F(RecordingTest, MissingRecordingYaml) {
  fs::remove(file("recording.yaml"));
  // No line to name: the file itself is missing.
  EXPECT_CONTAINS(open_error(), file("recording.yaml").string() + ": cannot read");
}

TEST_F(RecordingTest, YamlSyntaxErrorNamesLine) {
  edit(file("recording.yaml"), "    height: 24\n", "    height: [24\n");
  const std::string message = open_error();
  EXPECT_CONTAINS(message, "recording.yaml:");
  EXPECT_CONTAINS(message, "not valid YAML");
}

constexpr const char* kHandWritten = R"(format_version: 1
name: hand
cameras:
  - name: left
    width: 32
    height: 24
    fx: 20
    fy: 20.0
    cx: 15.5
    cy: 11.5
    T_vehicle_cam: {translation: [0, 0.15, 0], quaternion_xyzw: [0, 0, 0, 1]}
  - name: right
    width: 32
    height: 24
    fx: 20
    fy: 20
    cx: 15.5
    cy: 11.5
    distortion: [0, 0, 0, 0, 0]
    T_vehicle_cam:
      translation: [0, -0.15, 0]
      quaternion_xyzw: [0, 0, 0, 2]
stereo:
  - {left: left, right: right, baseline_m: 0.3}
can:
  signals:
    - {role: wheel_speed, kind: j1939_ccvs, source_address: 0}
)";

struct YamlCase {
  const char* from;
  const char* to;
  const char* where;  // "recording.yaml:<line>: field '<path>'"
  const char* what;
};

void PrintTo(const YamlCase& c, std::ostream* os) { *os << c.where; }

class RecordingYamlFields : public ::testing::TestWithParam<YamlCase> {};

TEST_P(RecordingYamlFields, NameLineAndField) {
  std::string text = kHandWritten;
  const auto at = text.find(GetParam().from);
  ASSERT_NE(at, std::string::npos);
  text.replace(at, std::string(GetParam().from).size(), GetParam().to);
  auto info = parse_recording_yaml(text, "recording.yaml");
  ASSERT_FALSE(info);
  EXPECT_CONTAINS(info.message(), GetParam().where);
  EXPECT_CONTAINS(info.message(), GetParam().what);
}

INSTANTIATE_TEST_SUITE_P(
    Cases, RecordingYamlFields,
    ::testing::Values(
        YamlCase{"format_version: 1", "format_version: 2", "recording.yaml:1: field 'format_version'",
                 "unsupported format version 2"},
        YamlCase{"format_version: 1", "format_version: one", "recording.yaml:1: field 'format_version'",
                 "integer"},
        YamlCase{"    fy: 20.0", "    fy: abc", "recording.yaml:8: field 'cameras[0].fy'",
                 "expected a number"},
        YamlCase{"    fy: 20.0", "    fy: \"20\"", "recording.yaml:8: field 'cameras[0].fy'",
                 "quoted string"},
        YamlCase{"    fy: 20.0", "    fy: -1", "recording.yaml:8: field 'cameras[0].fy'", "positive"},
        YamlCase{"    fy: 20.0", "    fyy: 20.0", "recording.yaml:8: field 'cameras[0].fyy'", "unknown key"},
        YamlCase{"    fy: 20.0\n", "", "recording.yaml:4: field 'cameras[0].fy'", "missing"},
        YamlCase{"    width: 32\n    height: 24\n    fx: 20\n    fy: 20\n",
                 "    width: 32.5\n    height: 24\n    fx: 20\n    fy: 20\n",
                 "recording.yaml:13: field 'cameras[1].width'", "integer"},
        YamlCase{"distortion: [0, 0, 0, 0, 0]", "distortion: [0, 0, 0]",
                 "recording.yaml:19: field 'cameras[1].distortion'", "list of 5 numbers"},
        YamlCase{"distortion: [0, 0, 0, 0, 0]",
                 "distortion_model: equidistant\n    distortion: [0, 0, 0, 0, 0]",
                 "recording.yaml:20: field 'cameras[1].distortion'", "list of 4 numbers"},
        YamlCase{"distortion: [0, 0, 0, 0, 0]", "distortion_model: kannala\n    distortion: [0, 0, 0, 0]",
                 "recording.yaml:19: field 'cameras[1].distortion_model'",
                 "'radtan' (plumb-bob) or 'equidistant'"},
        YamlCase{"[0, 0, 0, 2]", "[0, 0, 0, 0]",
                 "recording.yaml:22: field 'cameras[1].T_vehicle_cam.quaternion_xyzw'", "non-zero norm"},
        YamlCase{"  - name: right", "  - name: left", "recording.yaml:12: field 'cameras[1].name'",
                 "listed twice"},
        YamlCase{"baseline_m: 0.3", "baseline_m: 0.5", "recording.yaml:24: field 'stereo[0].baseline_m'",
                 "distance between"},
        YamlCase{"right: right,", "right: middle,", "recording.yaml:24: field 'stereo[0].right'",
                 "name of a camera"},
        YamlCase{"kind: j1939_ccvs", "kind: j1939_vdc2", "recording.yaml:27: field 'can.signals[0].kind'",
                 "'j1939_ccvs' for role"},
        YamlCase{"source_address: 0", "source_address: 255",
                 "recording.yaml:27: field 'can.signals[0].source_address'", "[0, 253]"},
        YamlCase{"name: hand", "name: hand\ngroundtruth: {frame: centre}",
                 "recording.yaml:3: field 'groundtruth.frame'", "name of a camera"}));

// A fisheye's calibration in cv::fisheye's form: distortion_model equidistant with k1..k4, which
// round-trips through the writer; without coefficients they default to four zeros.
TEST(RecordingYaml, AnEquidistantFisheyeRoundTripsWithItsFourCoefficients) {
  std::string text = kHandWritten;
  text.replace(text.find("    distortion: [0, 0, 0, 0, 0]\n"), 32,
               "    distortion_model: equidistant\n    distortion: [0.01, -0.002, 0.0003, -0.00004]\n");
  auto info = parse_recording_yaml(text, "recording.yaml");
  ASSERT_TRUE(info) << info.message();
  EXPECT_EQ(info->cameras[1].distortion_model, "equidistant");
  EXPECT_EQ(info->cameras[1].distortion, (std::vector<double>{0.01, -0.002, 0.0003, -0.00004}));
  auto again = parse_recording_yaml(format_recording_yaml(*info), "again.yaml");
  ASSERT_TRUE(again) << again.message();
  EXPECT_EQ(again->cameras[1].distortion_model, "equidistant");
  EXPECT_EQ(again->cameras[1].distortion, info->cameras[1].distortion);
  EXPECT_EQ(again->cameras[0].distortion_model, "radtan");

  std::string bare = kHandWritten;
  bare.replace(bare.find("    distortion: [0, 0, 0, 0, 0]\n"), 32, "    distortion_model: equidistant\n");
  auto defaults = parse_recording_yaml(bare, "recording.yaml");
  ASSERT_TRUE(defaults) << defaults.message();
  EXPECT_EQ(defaults->cameras[1].distortion, (std::vector<double>{0, 0, 0, 0}));
}

TEST(RecordingYaml, HandWrittenParsesWithDefaults) {
  auto info = parse_recording_yaml(kHandWritten, "recording.yaml");
  ASSERT_TRUE(info) << info.message();
  EXPECT_EQ(info->cameras[0].distortion, (std::vector<double>{0, 0, 0, 0, 0}));
  EXPECT_EQ(info->cameras[0].distortion_model, "radtan");
  EXPECT_DOUBLE_EQ(info->cameras[1].T_vehicle_cam.q.w(), 1.0) << "normalised";
  EXPECT_EQ(info->can_signals[0].interface, "can0");
  EXPECT_EQ(info->groundtruth_frame, "left");
  auto empty = parse_recording_yaml("", "recording.yaml");
  ASSERT_FALSE(empty);
  EXPECT_CONTAINS(empty.message(), "recording.yaml:1:");
}

TEST_F(RecordingTest, UnknownFormatVersion) {
  edit(file("recording.yaml"), "format_version: 1", "format_version: 7");
  const std::string message = open_error();
  EXPECT_CONTAINS(message, "recording.yaml:2: field 'format_version': unsupported format version 7");
}

TEST_F(RecordingTest, FramesCsvWrongColumnCount) {
  edit(file("frames.csv"), "1000000000,left,left/000000.png", "1000000000,left,left/000000.png,extra");
  const std::string message = open_error();
  EXPECT_CONTAINS(message, "frames.csv:2: expected 3 columns");
}

TEST_F(RecordingTest, FramesCsvImageMissing) {
  fs::remove(file("right/000002.png"));
  const std::string message = open_error();
  // Line 7: header, then left/right pairs; right/000002 is the 6th entry.
  EXPECT_CONTAINS(message, "frames.csv:7: field 'file': image 'right/000002.png' does not exist");
}

TEST_F(RecordingTest, FramesCsvNonMonotonicTime) {
  edit(file("frames.csv"), "1200000000,left", "1050000000,left");
  const std::string message = open_error();
  EXPECT_CONTAINS(message, "frames.csv:6: field 'timestamp_ns'");
  EXPECT_CONTAINS(message, "not after the previous frame of camera 'left'");
}

TEST_F(RecordingTest, FramesCsvBadFields) {
  edit(file("frames.csv"), "1100000000,left", "11x0000000,left");
  EXPECT_CONTAINS(open_error(), "frames.csv:4: field 'timestamp_ns'");
}

TEST_F(RecordingTest, FramesCsvUnknownCamera) {
  edit(file("frames.csv"), "1100000000,left", "1100000000,centre");
  EXPECT_CONTAINS(open_error(), "frames.csv:4: field 'camera': 'centre' is not a camera");
}

TEST_F(RecordingTest, CanLogBadLine) {
  edit(file("can.log"), "(0000000001.000000) can0 18FEF100#", "(0000000001.000000) can0 18FEF100#0");
  const std::string message = open_error();
  EXPECT_CONTAINS(message, "can.log:5: ");
  EXPECT_CONTAINS(message, "odd number");
}

TEST_F(RecordingTest, TumBadLine) {
  edit(file("groundtruth.tum"), "1.100000000 ", "1.1x0000000 ");
  EXPECT_CONTAINS(open_error(), "groundtruth.tum:3: field 't'");
}

TEST_F(RecordingTest, TumNonMonotonicTime) {
  edit(file("groundtruth.tum"), "1.300000000 ", "1.100000000 ");
  EXPECT_CONTAINS(open_error(), "groundtruth.tum:5: field 't'");
}

TEST(Tum, ParsesCommentsExactTimesAndNormalises) {
  auto trajectory = parse_tum(
      "# evo-style header\n\n1.000000001 1 2 3 0 0 0 2\n  # indented comment\n2.5 0 0 0 0 0 1 1\n3 0 0 0 0 0 "
      "0 1\n"
      "4.0000000005 0 0 0 0 0 0 1\n5e0 0 0 0 0 0 0 1\n",
      "gt.tum");
  ASSERT_TRUE(trajectory) << trajectory.message();
  ASSERT_EQ(trajectory->size(), 5u);
  EXPECT_EQ(trajectory->samples()[0].t_ns, 1'000'000'001);
  EXPECT_EQ(trajectory->samples()[1].t_ns, 2'500'000'000);
  EXPECT_EQ(trajectory->samples()[2].t_ns, 3'000'000'000);
  EXPECT_EQ(trajectory->samples()[3].t_ns, 4'000'000'001) << "rounded to the nanosecond";
  EXPECT_EQ(trajectory->samples()[4].t_ns, 5'000'000'000);
  EXPECT_DOUBLE_EQ(trajectory->samples()[0].pose.q.w(), 1.0);
  EXPECT_NEAR(trajectory->samples()[1].pose.q.z(), std::sqrt(0.5), 1e-12);
}

TEST(Tum, MalformedLinesNameLineAndField) {
  struct Case {
    const char* text;
    const char* says;
  };
  for (const Case& c : {Case{"1 0 0 0 0 0 0\n", "gt.tum:1: expected 8 fields"},
                        Case{"# c\n1 0 0 0 0 0 0 1 9\n", "gt.tum:2: expected 8 fields"},
                        Case{"-1 0 0 0 0 0 0 1\n", "gt.tum:1: field 't'"},
                        Case{"1 0 nan 0 0 0 0 1\n", "gt.tum:1: field 'ty'"},
                        Case{"1 0 0 0 0 0 0 x\n", "gt.tum:1: field 'qw'"},
                        Case{"1 0 0 0 0 0 0 0\n", "gt.tum:1: fields 'qx qy qz qw'"},
                        Case{"2 0 0 0 0 0 0 1\n2 0 0 0 0 0 0 1\n", "gt.tum:2: field 't'"}}) {
    auto trajectory = parse_tum(c.text, "gt.tum");
    ASSERT_FALSE(trajectory) << c.text;
    EXPECT_CONTAINS(trajectory.message(), c.says);
  }
}

TEST(FramesCsv, HeaderAndPathsAreChecked) {
  const auto cameras = retrace::testing::tiny_info().cameras;
  auto no_header = parse_frames_csv("1,left,a.png\n", "frames.csv", cameras);
  ASSERT_FALSE(no_header);
  EXPECT_CONTAINS(no_header.message(), "frames.csv:1: expected the header");
  auto empty = parse_frames_csv("", "frames.csv", cameras);
  ASSERT_FALSE(empty);
  EXPECT_CONTAINS(empty.message(), "frames.csv:1:");
  for (const char* path : {"/etc/passwd", "../x.png", "left/../../x.png", ""}) {
    auto escaped = parse_frames_csv(std::string("timestamp_ns,camera,file\n1,left,") + path + "\n",
                                    "frames.csv", cameras);
    ASSERT_FALSE(escaped) << path;
    EXPECT_CONTAINS(escaped.message(), "frames.csv:2: field 'file'");
  }
  auto ok = parse_frames_csv("timestamp_ns,camera,file\r\n5,right,b.png\r\n3,left,a.png\r\n", "frames.csv",
                             cameras);
  ASSERT_TRUE(ok) << ok.message();
  ASSERT_EQ(ok->size(), 2u);
  EXPECT_EQ((*ok)[0].file, "a.png") << "ordered by time";
  EXPECT_EQ((*ok)[0].line, 3);
}

}  // namespace
}  // namespace retrace::drivers::recording
