// `retrace synth` end to end: byte-identical output for a seed, different output for another seed, a
// recording the reader accepts, ground truth that agrees with the images (marker spheres projected
// through groundtruth.tum and recording.yaml land on the markers in both cameras), and world-file
// errors that name the file, line and key.
#include <filesystem>
#include <fstream>
#include <numeric>
#include <sstream>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>

#include "drivers/camera/undistortion.h"
#include "drivers/can/odometry/j1939.h"
#include "drivers/recording/recording.h"
#include "tests/support/test_support.h"
#include "tests/tools/synth/marker_support.h"
#include "tools/synth/world.h"
#include "tools/synth/world_params.h"

namespace retrace::tools::synth {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;

std::string read_bytes(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

std::vector<fs::path> files_of(const fs::path& dir) {
  std::vector<fs::path> out;
  for (const auto& e : fs::recursive_directory_iterator(dir)) {
    if (e.is_regular_file()) out.push_back(fs::relative(e.path(), dir));
  }
  std::sort(out.begin(), out.end());
  return out;
}

// Runs retrace synth; skips the test when the binary or a GL driver is missing.
int synth(const std::string& args, std::string* output) {
  const std::string bin = retrace::testing::retrace_binary();
  if (bin.empty()) return -100;
  return retrace::testing::run_command(bin + " --log-level warn synth " + args, output);
}

#define SYNTH_OR_SKIP(args, output)                                                     \
  do {                                                                                  \
    const int rc_ = synth(args, output);                                                \
    if (rc_ == -100) GTEST_SKIP() << "RETRACE_BIN is not set";                          \
    if (rc_ != 0 && (output)->find("renderer") != std::string::npos &&                  \
        (output)->find("EGL") != std::string::npos)                                      \
      GTEST_SKIP() << "no OpenGL ES renderer: " << *(output);                           \
    ASSERT_EQ(rc_, 0) << *(output);                                                      \
  } while (false)

TEST(SynthCli, SameSeedGivesByteIdenticalOutputOtherSeedDiffers) {
  retrace::testing::ScratchDir dir("synth-determinism");
  std::string out;
  const std::string common = " --preset forest-small --frames 6 --out ";
  SYNTH_OR_SKIP("--seed 3" + common + dir.file("a"), &out);
  SYNTH_OR_SKIP("--seed 3" + common + dir.file("b"), &out);
  SYNTH_OR_SKIP("--seed 4" + common + dir.file("c"), &out);
  const auto files = files_of(dir.path() / "a");
  ASSERT_EQ(files, files_of(dir.path() / "b"));
  ASSERT_EQ(files, files_of(dir.path() / "c"));
  EXPECT_GE(files.size(), 6u * 2 + 4);
  int differing_images = 0;
  for (const auto& f : files) {
    const std::string a = read_bytes(dir.path() / "a" / f);
    EXPECT_EQ(a, read_bytes(dir.path() / "b" / f)) << f << " differs between two runs with the same seed";
    if (f.extension() == ".png" && a != read_bytes(dir.path() / "c" / f)) ++differing_images;
  }
  EXPECT_EQ(differing_images, 12) << "another seed must give another world";
  EXPECT_NE(read_bytes(dir.path() / "a" / "groundtruth.tum"), read_bytes(dir.path() / "c" / "groundtruth.tum"));
}

TEST(SynthCli, WritesARecordingTheReaderAccepts) {
  retrace::testing::ScratchDir dir("synth-recording");
  std::string out;
  SYNTH_OR_SKIP("--preset forest-small --seed 9 --frames 10 --jpeg --out " + dir.file("rec"), &out);
  auto rec = drivers::recording::Recording::open(dir.file("rec"));
  ASSERT_TRUE(rec.ok()) << rec.message();
  const auto& info = rec->info();
  ASSERT_EQ(info.cameras.size(), 2u);
  EXPECT_EQ(info.cameras[0].name, "left");
  EXPECT_EQ(info.cameras[1].name, "right");
  EXPECT_EQ(info.groundtruth_frame, "left");
  EXPECT_EQ(info.cameras[0].distortion, (std::vector<double>{0, 0, 0, 0, 0}));
  ASSERT_EQ(info.stereo.size(), 1u);
  EXPECT_DOUBLE_EQ(info.stereo[0].baseline_m, 0.3);
  EXPECT_EQ(rec->frames().size(), 20u);
  EXPECT_TRUE(rec->has_groundtruth());
  EXPECT_EQ(rec->groundtruth().size(), 10u);
  auto image = rec->load_image(rec->frames()[0]);
  ASSERT_TRUE(image.ok()) << image.message();
  EXPECT_EQ(image->cols, 640);
  EXPECT_EQ(image->rows, 480);
  int ccvs = 0, vdc2 = 0;
  for (const auto& f : rec->can_frames()) {
    if (auto v = drivers::j1939::decode_ccvs_speed_mps(f)) {
      ++ccvs;
      EXPECT_LE(*v, 3.5);
    }
    if (drivers::j1939::decode_vdc2_yaw_rate(f)) ++vdc2;
  }
  // 10 frames at 5 fps span 1.8 s: CAN at 20 Hz each.
  EXPECT_GE(ccvs, 36);
  EXPECT_GE(vdc2, 35);
}

const char* kMarkerWorld = R"(name = "markers"
[terrain]
margin_m = 40
[road]
main_length_m = 50
[forest]
tree_density = 0.01
undergrowth_density = 0
rock_density = 0
stump_density = 0
log_pile_spacing_m = 0
landmark_spacing_m = 0
clearance_m = 8
[markers]
count = 30
radius_m = 0.15
[camera]
fps = 10
jitter_deg = 0.5
)";

TEST(SynthCli, GroundTruthAgreesWithTheImagesInBothCameras) {
  retrace::testing::ScratchDir dir("synth-groundtruth");
  retrace::testing::write_text(dir.path() / "markers.toml", kMarkerWorld);
  std::string out;
  SYNTH_OR_SKIP("--world " + dir.file("markers.toml") + " --seed 5 --frames 8 --out " + dir.file("rec"), &out);
  auto rec = drivers::recording::Recording::open(dir.file("rec"));
  ASSERT_TRUE(rec.ok()) << rec.message();
  auto params = load_world_file(dir.file("markers.toml"));
  ASSERT_TRUE(params.ok()) << params.message();
  auto world = World::generate(*params, 5);
  ASSERT_TRUE(world.ok()) << world.message();
  const auto& cams = rec->info().cameras;
  const platform::Pose T_left_right = cams[0].T_vehicle_cam.inverse() * cams[1].T_vehicle_cam;
  int measured = 0;
  double sum = 0;
  for (const auto& entry : rec->frames()) {
    const auto& cam = cams[static_cast<std::size_t>(entry.camera)];
    auto image = rec->load_image(entry);
    ASSERT_TRUE(image.ok()) << image.message();
    auto left_pose = rec->groundtruth().at(entry.t_ns);
    ASSERT_TRUE(left_pose.ok()) << left_pose.message();
    const platform::Pose T_world_cam = entry.camera == 0 ? *left_pose : *left_pose * T_left_right;
    const auto blobs = testing::find_magenta_blobs(*image);
    for (const Eigen::Vector3d& m : world->markers) {
      const auto p = testing::project_sphere(T_world_cam.inverse() * m, params->markers.radius_m, cam.fx, cam.fy, cam.cx, cam.cy);
      if (!p.in_front || p.radius_px < 3) continue;
      const double margin = p.radius_px + 3;
      if (p.centre.x() < margin || p.centre.y() < margin || p.centre.x() > cam.width - margin ||
          p.centre.y() > cam.height - margin) {
        continue;
      }
      const testing::Blob* best = nullptr;
      for (const auto& b : blobs) {
        if (best == nullptr || (b.centre - p.centre).norm() < (best->centre - p.centre).norm()) best = &b;
      }
      if (best == nullptr || best->area < 0.8 * 3.14159 * p.radius_px * p.radius_px) continue;
      const double e = (best->centre - p.centre).norm();
      if (e > p.radius_px) continue;  // another marker, or this one hidden
      EXPECT_LT(e, 1.0) << cam.name << " frame at " << entry.t_ns << " ns";
      sum += e;
      ++measured;
    }
  }
  ASSERT_GE(measured, 30);
  EXPECT_LT(sum / measured, 0.3);
}

// The marker world through a 180-degree equidistant fisheye front pair.
std::string fisheye_marker_world() {
  std::string world = kMarkerWorld;
  world.replace(world.find("[camera]\n"), 9, "[camera]\nlens = \"fisheye\"\nhfov_deg = 180\n");
  return world;
}

// Every marker whose image lies inside the frame and is not hidden: the distance from its blob's
// centre to where `project` puts it. `project` returns false for a marker it cannot place.
template <typename Project>
std::vector<double> marker_errors(const cv::Mat& image, const std::vector<Eigen::Vector3d>& markers_cam,
                                  double radius_m, Project project) {
  const auto blobs = testing::find_magenta_blobs(image);
  std::vector<double> errors;
  for (const Eigen::Vector3d& m : markers_cam) {
    Eigen::Vector2d centre;
    double radius_px = 0;
    if (!project(m, radius_m, centre, radius_px) || radius_px < 3) continue;
    const double margin = radius_px + 3;
    if (centre.x() < margin || centre.y() < margin || centre.x() > image.cols - margin ||
        centre.y() > image.rows - margin) {
      continue;
    }
    const testing::Blob* best = nullptr;
    for (const auto& b : blobs) {
      if (best == nullptr || (b.centre - centre).norm() < (best->centre - centre).norm()) best = &b;
    }
    if (best == nullptr || best->area < 0.6 * 3.14159 * radius_px * radius_px || best->touches_border)
      continue;
    const double e = (best->centre - centre).norm();
    if (e < radius_px) errors.push_back(e);  // farther: another marker, or this one hidden
  }
  return errors;
}

// A fisheye rig's calibration goes through recording.yaml in cv::fisheye's form (K and k1..k4), and
// cv::fisheye::projectPoints with it puts every marker on its image; the undistortion step
// (drivers/camera/undistortion.h) then gives a pinhole image whose calibration does the same.
TEST(SynthCli, FisheyeCalibrationRoundTripsThroughRecordingYamlAndUndistorts) {
  retrace::testing::ScratchDir dir("synth-fisheye");
  retrace::testing::write_text(dir.path() / "markers.toml", fisheye_marker_world());
  std::string out;
  SYNTH_OR_SKIP("--world " + dir.file("markers.toml") + " --seed 5 --frames 6 --out " + dir.file("rec"),
                &out);
  auto rec = drivers::recording::Recording::open(dir.file("rec"));
  ASSERT_TRUE(rec.ok()) << rec.message();
  const auto& cams = rec->info().cameras;
  ASSERT_EQ(cams[0].distortion_model, "equidistant");
  ASSERT_EQ(cams[0].distortion, (std::vector<double>{0, 0, 0, 0}));
  EXPECT_NEAR(drivers::horizontal_fov_rad(cams[0]) * 180 / M_PI, 180.0, 1e-9);
  auto params = load_world_file(dir.file("markers.toml"));
  ASSERT_TRUE(params.ok()) << params.message();
  auto world = World::generate(*params, 5);
  ASSERT_TRUE(world.ok()) << world.message();

  drivers::UndistortOptions lens;
  lens.hfov_deg = 100;
  auto undistorter = drivers::Undistorter::create(cams[0], lens);
  ASSERT_TRUE(undistorter.ok()) << undistorter.message();
  const auto& pinhole = undistorter->pinhole();
  EXPECT_EQ(pinhole.distortion_model, "radtan");
  EXPECT_NEAR(drivers::horizontal_fov_rad(pinhole) * 180 / M_PI, 100.0, 1e-9);

  const cv::Matx33d K(cams[0].fx, 0, cams[0].cx, 0, cams[0].fy, cams[0].cy, 0, 0, 1);
  const cv::Vec4d D(cams[0].distortion[0], cams[0].distortion[1], cams[0].distortion[2],
                    cams[0].distortion[3]);
  auto fisheye_projection = [&](const Eigen::Vector3d& p, double radius, Eigen::Vector2d& centre,
                                double& radius_px) {
    if (p.norm() <= radius || std::acos(p.z() / p.norm()) > 0.5 * M_PI * 1.2) return false;
    std::vector<cv::Point3d> in{{p.x(), p.y(), p.z()}};
    std::vector<cv::Point2d> image;
    cv::fisheye::projectPoints(in, image, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), K, D);
    centre = {image[0].x, image[0].y};
    radius_px = cams[0].fx * std::asin(radius / p.norm());  // equidistant: angle times f
    return true;
  };
  auto pinhole_projection = [&](const Eigen::Vector3d& p, double radius, Eigen::Vector2d& centre,
                                double& radius_px) {
    const auto s = testing::project_sphere(p, radius, pinhole.fx, pinhole.fy, pinhole.cx, pinhole.cy);
    centre = s.centre;
    radius_px = s.radius_px;
    return s.in_front;
  };
  std::vector<double> fisheye_errors, pinhole_errors;
  int wide = 0;  // markers seen more than 60 degrees off the axis: only a fisheye sees them
  for (const auto& entry : rec->frames()) {
    if (entry.camera != 0) continue;
    auto image = rec->load_image(entry);
    ASSERT_TRUE(image.ok()) << image.message();
    auto T_world_cam = rec->groundtruth().at(entry.t_ns);
    ASSERT_TRUE(T_world_cam.ok()) << T_world_cam.message();
    std::vector<Eigen::Vector3d> markers_cam;
    for (const Eigen::Vector3d& m : world->markers) markers_cam.push_back(T_world_cam->inverse() * m);
    const auto f = marker_errors(*image, markers_cam, params->markers.radius_m, fisheye_projection);
    fisheye_errors.insert(fisheye_errors.end(), f.begin(), f.end());
    for (const auto& p : markers_cam) wide += std::acos(p.z() / p.norm()) > M_PI / 3 ? 1 : 0;
    cv::Mat undistorted;
    undistorter->apply(*image, undistorted);
    ASSERT_EQ(undistorted.cols, pinhole.width);
    const auto u = marker_errors(undistorted, markers_cam, params->markers.radius_m, pinhole_projection);
    pinhole_errors.insert(pinhole_errors.end(), u.begin(), u.end());
  }
  ASSERT_GE(fisheye_errors.size(), 15u);
  ASSERT_GE(pinhole_errors.size(), 10u);
  EXPECT_GT(wide, 0);
  auto mean = [](const std::vector<double>& v) {
    return std::accumulate(v.begin(), v.end(), 0.0) / v.size();
  };
  EXPECT_LT(*std::max_element(fisheye_errors.begin(), fisheye_errors.end()), 1.5);
  EXPECT_LT(mean(fisheye_errors), 0.5);
  EXPECT_LT(*std::max_element(pinhole_errors.begin(), pinhole_errors.end()), 1.5);
  EXPECT_LT(mean(pinhole_errors), 0.5);
}

// Revisits that differ: the [environment] appearance draws and the [sensor] effects change the
// images, the same seed gives the same bytes with them on, and at 0 they change nothing (which
// keeps every fixture byte-identical). Ground truth and CAN do not depend on them.
TEST(SynthCli, AppearanceAndSensorEffectsChangeTheImagesDeterministicallyAndAreOffAtZero) {
  retrace::testing::ScratchDir dir("synth-appearance");
  const std::string base = "name = \"look\"\n[road]\nmain_length_m = 40\n";
  retrace::testing::write_text(dir.path() / "plain.toml", base);
  retrace::testing::write_text(dir.path() / "zero.toml",
                               base +
                                   "[environment]\nsnow = [0, 0]\nautumn = [0, 0]\nwetness = [0, 0]\n"
                                   "[sensor]\nnoise_sigma = 0\nblur_px_per_mps = 0\njpeg_quality = 0\n");
  retrace::testing::write_text(
      dir.path() / "look.toml",
      base +
          "[environment]\nsnow = [0.3, 0.6]\nautumn = [0.5, 1]\nwetness = [0.4, 0.8]\n"
          "[sensor]\nnoise_sigma = 3\nblur_px_per_mps = 0.4\njpeg_quality = 60\n");
  std::string out;
  const std::string common = " --seed 5 --first-frame 40 --frames 3 --out ";
  for (const char* name : {"plain", "zero", "look"}) {
    SYNTH_OR_SKIP("--world " + dir.file(std::string(name) + ".toml") + common + dir.file(name), &out);
  }
  SYNTH_OR_SKIP("--world " + dir.file("look.toml") + common + dir.file("look-again"), &out);
  const auto files = files_of(dir.path() / "plain");
  int images = 0;
  double changed = 0;
  for (const auto& f : files) {
    const std::string plain = read_bytes(dir.path() / "plain" / f);
    const std::string look = read_bytes(dir.path() / "look" / f);
    if (f.extension() == ".png") {
      EXPECT_EQ(plain, read_bytes(dir.path() / "zero" / f)) << f << ": zero must be off";
      EXPECT_EQ(look, read_bytes(dir.path() / "look-again" / f))
          << f << ": the same seed must give the same image";
      const cv::Mat a = cv::imread((dir.path() / "plain" / f).string()),
                    b = cv::imread((dir.path() / "look" / f).string());
      ASSERT_FALSE(a.empty() || b.empty()) << f;
      cv::Mat diff;
      cv::absdiff(a, b, diff);
      changed += cv::mean(diff)[0];
      ++images;
    } else if (f == "groundtruth.tum" || f == "can.log") {
      EXPECT_EQ(plain, look) << f << " must not depend on appearance";
    }
  }
  EXPECT_EQ(images, 6);
  EXPECT_GT(changed / images, 10.0) << "snow, autumn and wet roads must change the images clearly";
}

TEST(SynthCli, BadWorldFileNamesFileLineAndKey) {
  retrace::testing::ScratchDir dir("synth-bad-world");
  retrace::testing::write_text(dir.path() / "bad.toml", "[road]\nmain_length_m = 50\ncurvyness = 0.3\n");
  std::string out;
  const int rc = synth("--world " + dir.file("bad.toml") + " --out " + dir.file("rec"), &out);
  if (rc == -100) GTEST_SKIP() << "RETRACE_BIN is not set";
  EXPECT_EQ(rc, 1) << out;
  EXPECT_THAT(out, HasSubstr("bad.toml:3"));
  EXPECT_THAT(out, HasSubstr("road.curvyness"));
  EXPECT_FALSE(fs::exists(dir.path() / "rec" / "recording.yaml"));
}

TEST(SynthCli, HelpAndUsageErrors) {
  std::string out;
  const int help = synth("--help", &out);
  if (help == -100) GTEST_SKIP() << "RETRACE_BIN is not set";
  EXPECT_EQ(help, 0);
  EXPECT_THAT(out, HasSubstr("--preset"));
  EXPECT_THAT(out, HasSubstr("--seed"));
  out.clear();
  EXPECT_EQ(synth("--seed 1 --out /tmp/nowhere", &out), 2) << out;  // neither --preset nor --world
  out.clear();
  EXPECT_EQ(synth("--print-preset forest-small", &out), 0);
  EXPECT_THAT(out, HasSubstr("[road]"));
}

}  // namespace
}  // namespace retrace::tools::synth
