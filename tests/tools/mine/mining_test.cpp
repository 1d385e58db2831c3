// Training-data selection: the geometric rules of the backward case and the stereo validation of
// the forward case on a scene whose geometry is known exactly (a textured wall facing the camera).
#include "tools/mine/mining.h"

#include <gtest/gtest.h>
#include <opencv2/imgproc.hpp>

#include "tests/support/test_support.h"

namespace retrace::tools::mine {
namespace {

using platform::Pose;

constexpr double kFx = 320, kCx = 319.5, kCy = 239.5;
constexpr int kW = 640, kH = 480;

drivers::recording::CameraCalibration calibration() {
  drivers::recording::CameraCalibration c;
  c.name = "left";
  c.width = kW;
  c.height = kH;
  c.fx = c.fy = kFx;
  c.cx = kCx;
  c.cy = kCy;
  return c;
}

// Camera frame: x right, y down, z forward. Heading yaw about the world z axis (up).
Pose camera_at(double x, double y, double yaw_rad) {
  // A camera looking along world +x when yaw = 0: z_cam = x_world, x_cam = -y_world, y_cam = -z_world.
  Eigen::Matrix3d look;
  look << 0, 0, 1, -1, 0, 0, 0, -1, 0;
  Pose p;
  p.q = Eigen::Quaterniond(Eigen::AngleAxisd(yaw_rad, Eigen::Vector3d::UnitZ()) * Eigen::Matrix3d(look));
  p.t = Eigen::Vector3d(x, y, 2.0);
  return p;
}

TEST(BackwardRule, AcceptsOppositeHeadingInsideTheWindowAndFieldOfView) {
  MineOptions options;  // window 2-11 m, heading tolerance 30°
  const double hfov = 2 * std::atan(kW / (2 * kFx));  // 90°
  const Pose query = camera_at(0, 0, 0);
  EXPECT_EQ(backward_rejection(query, camera_at(6, 0, M_PI), hfov, options), "");
  EXPECT_EQ(backward_rejection(query, camera_at(10.5, 1.0, M_PI + 0.3), hfov, options), "");
  EXPECT_EQ(backward_rejection(query, camera_at(6, 0, 0), hfov, options), "backward: heading not opposite");
  EXPECT_EQ(backward_rejection(query, camera_at(1.5, 0, M_PI), hfov, options),
            "backward: behind or closer than the window");
  EXPECT_EQ(backward_rejection(query, camera_at(-5, 0, M_PI), hfov, options),
            "backward: behind or closer than the window");
  EXPECT_EQ(backward_rejection(query, camera_at(12, 0, M_PI), hfov, options), "backward: farther than the window");
  EXPECT_EQ(backward_rejection(query, camera_at(3, 4, M_PI), hfov, options), "backward: outside the field of view");
  options.backward_min_m = 1.0;
  EXPECT_EQ(backward_rejection(query, camera_at(1.5, 0, M_PI), hfov, options), "");
}

TEST(ClosureTruth, JudgesEachDirectionAsTheTrainingDataIsChosen) {
  const MineOptions options;
  const double hfov = 2 * std::atan(kW / (2 * kFx));
  const Pose query = camera_at(0, 0, 0);
  using D = ClosureDirection;
  EXPECT_EQ(closure_rejection(query, camera_at(3, 2, 0.2), D::kSame, hfov, options), "");
  EXPECT_EQ(closure_rejection(query, camera_at(6, 0, 0), D::kSame, hfov, options), "same: farther than 5 m");
  EXPECT_EQ(closure_rejection(query, camera_at(1, 0, M_PI), D::kSame, hfov, options), "same: heading not the same");
  // Opposite: facing back at the same place, or at one ahead inside the backward window.
  EXPECT_EQ(closure_rejection(query, camera_at(-1, 0, M_PI), D::kOpposite, hfov, options), "");
  EXPECT_EQ(closure_rejection(query, camera_at(9, 0, M_PI), D::kOpposite, hfov, options), "");
  EXPECT_EQ(closure_rejection(query, camera_at(-9, 0, M_PI), D::kOpposite, hfov, options),
            "backward: behind or closer than the window");
  EXPECT_EQ(closure_rejection(query, camera_at(1, 0, 0), D::kOpposite, hfov, options),
            "opposite: heading not opposite");
  // Direction not known yet: either will do, and both reasons are given when neither holds.
  EXPECT_EQ(closure_rejection(query, camera_at(1, 0, 0), D::kUnknown, hfov, options), "");
  EXPECT_EQ(closure_rejection(query, camera_at(9, 0, M_PI), D::kUnknown, hfov, options), "");
  EXPECT_EQ(closure_rejection(query, camera_at(20, 0, 0), D::kUnknown, hfov, options),
            "same: farther than 5 m; opposite: heading not opposite");
}

// Views of a fronto-parallel textured wall at depth `wall_z` in front of a camera that has moved
// (dx, dz) in its own frame: the image is the wall image scaled about the principal point and shifted.
cv::Mat view_of_wall(const cv::Mat& texture, double wall_z, double dx, double dz) {
  const double scale = wall_z / (wall_z - dz);
  const double shift = -kFx * dx / (wall_z - dz);
  cv::Mat m = (cv::Mat_<double>(2, 3) << scale, 0, (1 - scale) * kCx + shift, 0, scale, (1 - scale) * kCy);
  cv::Mat out;
  cv::warpAffine(texture, out, m, texture.size(), cv::INTER_LINEAR, cv::BORDER_REFLECT);
  return out;
}

class ForwardValidation : public ::testing::Test {
 protected:
  void SetUp() override {
    auto rng = testing::seeded_rng(31);
    cv::Mat noise(kH / 8, kW / 8, CV_8UC1);
    std::uniform_int_distribution<int> v(0, 255);
    for (int r = 0; r < noise.rows; ++r) {
      for (int c = 0; c < noise.cols; ++c) noise.at<unsigned char>(r, c) = static_cast<unsigned char>(v(rng));
    }
    cv::resize(noise, texture_, cv::Size(kW, kH), 0, 0, cv::INTER_CUBIC);
    cv::GaussianBlur(texture_, texture_, cv::Size(3, 3), 0);
  }
  cv::Mat texture_;
  const double wall_z_ = 15.0;
  const double baseline_ = 0.3;
};

TEST_F(ForwardValidation, TruePoseReprojectsAndAWrongPoseIsRejected) {
  const cv::Mat left = view_of_wall(texture_, wall_z_, 0, 0);
  const cv::Mat right = view_of_wall(texture_, wall_z_, baseline_, 0);
  const cv::Mat ahead = view_of_wall(texture_, wall_z_, 0, 2.0);
  MineOptions options;
  Pose truth;  // the positive is 2 m straight ahead
  truth.t = Eigen::Vector3d(0, 0, 2.0);
  const Validation good = validate_forward(left, right, ahead, calibration(), baseline_, truth, options);
  EXPECT_TRUE(good.accepted) << good.reason << " error " << good.median_error_px2;
  EXPECT_GE(good.tracked, options.min_tracked_points);
  EXPECT_LT(good.median_error_px2, options.max_reprojection_px2);

  // The same images with a deliberately wrong relative pose (1 m sideways): rejected.
  Pose wrong = truth;
  wrong.t.x() = 1.0;
  const Validation bad = validate_forward(left, right, ahead, calibration(), baseline_, wrong, options);
  EXPECT_FALSE(bad.accepted);
  EXPECT_GT(bad.median_error_px2, options.max_reprojection_px2);
  EXPECT_EQ(bad.reason, "forward: reprojection error above threshold");
}

TEST_F(ForwardValidation, UntrackableViewIsRejectedForTooFewPoints) {
  const cv::Mat left = view_of_wall(texture_, wall_z_, 0, 0);
  const cv::Mat right = view_of_wall(texture_, wall_z_, baseline_, 0);
  cv::Mat other;
  cv::flip(left, other, -1);  // an unrelated view
  Pose truth;
  truth.t = Eigen::Vector3d(0, 0, 2.0);
  const Validation v = validate_forward(left, right, other, calibration(), baseline_, truth, MineOptions{});
  EXPECT_FALSE(v.accepted);
}

TEST(MineOptions, BadWindowInConfigNamesTheLine) {
  auto config = platform::Config::parse("[mine]\nbackward_min_m = 5\nbackward_max_m = 3\n", "mine.toml");
  ASSERT_TRUE(config.ok());
  MineOptions options;
  auto status = load_options(*config->root().table("mine"), options);
  ASSERT_FALSE(status.ok());
  EXPECT_NE(status.message().find("mine.toml:3"), std::string::npos) << status.message();
}

}  // namespace
}  // namespace retrace::tools::mine
