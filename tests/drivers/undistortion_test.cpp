// The undistortion step of fisheye cameras (drivers/camera/undistortion.h): the virtual pinhole's
// geometry, the remap against cv::fisheye's own projection, the camera wrapper's frames, its
// backpressure and its errors, and the lens-aware field of view.
#include "drivers/camera/undistortion.h"

#include <cmath>
#include <deque>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

namespace retrace::drivers {
namespace {

using ::testing::HasSubstr;

recording::CameraCalibration fisheye_camera(double hfov_deg, std::vector<double> k = {0, 0, 0, 0}) {
  recording::CameraCalibration c;
  c.name = "front";
  c.width = 640;
  c.height = 480;
  c.fx = c.fy = 320.0 / (hfov_deg * M_PI / 360.0);  // equidistant: r = f theta reaches the side at hfov/2
  c.cx = 319.5;
  c.cy = 239.5;
  c.distortion_model = "equidistant";
  c.distortion = std::move(k);
  c.T_vehicle_cam.t = Eigen::Vector3d(1.0, 0.2, 2.5);
  return c;
}

// White dots where cv::fisheye puts a grid of rays, on black.
cv::Mat dots_through(const recording::CameraCalibration& lens, const std::vector<cv::Point3d>& rays,
                     std::vector<cv::Point2d>& pixels) {
  const cv::Matx33d K(lens.fx, 0, lens.cx, 0, lens.fy, lens.cy, 0, 0, 1);
  const cv::Vec4d D(lens.distortion[0], lens.distortion[1], lens.distortion[2], lens.distortion[3]);
  cv::fisheye::projectPoints(rays, pixels, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), K, D);
  cv::Mat image(lens.height, lens.width, CV_8UC3, cv::Scalar::all(0));
  for (const auto& p : pixels) cv::circle(image, p, 4, cv::Scalar::all(255), cv::FILLED, cv::LINE_AA);
  return image;
}

std::vector<cv::Point3d> grid_of_rays(double max_angle_deg) {
  std::vector<cv::Point3d> rays;
  for (double yaw = -max_angle_deg; yaw <= max_angle_deg; yaw += max_angle_deg / 3) {
    for (double pitch = -max_angle_deg / 2; pitch <= max_angle_deg / 2; pitch += max_angle_deg / 4) {
      const double y = yaw * M_PI / 180, p = pitch * M_PI / 180;
      rays.emplace_back(std::sin(y) * std::cos(p), std::sin(p), std::cos(y) * std::cos(p));
    }
  }
  return rays;
}

TEST(Undistortion, FieldOfViewOfEitherLensModel) {
  EXPECT_NEAR(horizontal_fov_rad(fisheye_camera(180)) * 180 / M_PI, 180.0, 1e-9);
  EXPECT_NEAR(horizontal_fov_rad(fisheye_camera(200)) * 180 / M_PI, 200.0, 1e-9);
  // k1 > 0 bends more angle into less radius: the same image sees less of the world.
  EXPECT_LT(horizontal_fov_rad(fisheye_camera(180, {0.05, 0, 0, 0})), M_PI - 0.05);
  recording::CameraCalibration pinhole;
  pinhole.width = 640;
  pinhole.fx = 320;
  EXPECT_NEAR(horizontal_fov_rad(pinhole) * 180 / M_PI, 90.0, 1e-9);
}

TEST(Undistortion, ThePinholeImageShowsEachRayWhereThePinholeModelPutsIt) {
  for (const std::vector<double>& k :
       {std::vector<double>{0, 0, 0, 0}, std::vector<double>{0.02, -0.004, 0, 0}}) {
    const auto lens = fisheye_camera(190, k);
    UndistortOptions options;
    options.hfov_deg = 110;
    options.width = 800;
    options.height = 500;
    auto undistorter = Undistorter::create(lens, options);
    ASSERT_TRUE(undistorter.ok()) << undistorter.message();
    const auto& p = undistorter->pinhole();
    EXPECT_EQ(p.width, 800);
    EXPECT_EQ(p.height, 500);
    EXPECT_EQ(p.name, "front");
    EXPECT_EQ(p.distortion_model, "radtan");
    EXPECT_TRUE(p.T_vehicle_cam.t.isApprox(lens.T_vehicle_cam.t));
    EXPECT_NEAR(horizontal_fov_rad(p) * 180 / M_PI, 110.0, 1e-9);

    // An image whose pixels hold their own coordinates: the remapped value at a pinhole pixel is
    // the fisheye position it sampled, which must be where cv::fisheye projects that pixel's ray.
    cv::Mat coordinates(lens.height, lens.width, CV_32FC2);
    for (int v = 0; v < lens.height; ++v) {
      for (int u = 0; u < lens.width; ++u)
        coordinates.at<cv::Vec2f>(v, u) = {static_cast<float>(u), static_cast<float>(v)};
    }
    cv::Mat sampled;
    undistorter->apply(coordinates, sampled);
    ASSERT_EQ(sampled.cols, 800);
    const cv::Matx33d K(lens.fx, 0, lens.cx, 0, lens.fy, lens.cy, 0, 0, 1);
    const cv::Vec4d D(k[0], k[1], k[2], k[3]);
    int checked = 0;
    for (int v = 0; v < p.height; v += 37) {
      for (int u = 0; u < p.width; u += 41) {
        std::vector<cv::Point3d> ray{{(u - p.cx) / p.fx, (v - p.cy) / p.fy, 1.0}};
        std::vector<cv::Point2d> expected;
        cv::fisheye::projectPoints(ray, expected, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), K, D);
        const cv::Vec2f found = sampled.at<cv::Vec2f>(v, u);
        EXPECT_LT(cv::norm(cv::Point2d(found[0], found[1]) - expected[0]), 0.05)
            << "pinhole pixel " << u << ", " << v;
        ++checked;
      }
    }
    EXPECT_GE(checked, 200);
  }
}

TEST(Undistortion, RefusesWhatItCannotDo) {
  recording::CameraCalibration pinhole = fisheye_camera(90);
  pinhole.distortion_model = "radtan";
  pinhole.distortion = {0, 0, 0, 0, 0};
  auto not_fisheye = Undistorter::create(pinhole, {});
  ASSERT_FALSE(not_fisheye.ok());
  EXPECT_THAT(not_fisheye.message(), HasSubstr("not a fisheye"));
  UndistortOptions wide;
  wide.hfov_deg = 180;
  auto too_wide = Undistorter::create(fisheye_camera(190), wide);
  ASSERT_FALSE(too_wide.ok());
  EXPECT_THAT(too_wide.message(), HasSubstr("lens.hfov_deg"));
}

// A camera that hands out the queued images as frames of its own pool.
class QueuedCamera final : public Camera {
 public:
  QueuedCamera(int width, int height)
      : width_(width), height_(height), pool_(4, static_cast<std::size_t>(width) * height * 3) {}
  void push(cv::Mat image) { images_.push_back(std::move(image)); }
  std::string name() const override { return "front"; }
  int width() const override { return width_; }
  int height() const override { return height_; }
  PixelFormat format() const override { return PixelFormat::kBgr8; }
  ReadResult read(Frame& frame, platform::TimeNs) override {
    if (images_.empty()) return {ReadStatus::kEndOfStream, {}};
    const cv::Mat image = images_.front();
    images_.pop_front();
    frame.buffer = pool_.acquire();
    frame.width = image.cols;
    frame.height = image.rows;
    frame.format = PixelFormat::kBgr8;
    frame.sequence = sequence_++;
    frame.camera = 3;
    frame.t_sensor_ns = 1000 * static_cast<platform::TimeNs>(frame.sequence) + 7;
    frame.t_capture_ns = frame.t_sensor_ns + 5;
    image.copyTo(frame.image());
    return {};
  }
  std::size_t left() const { return images_.size(); }
  std::size_t free_buffers() const { return pool_.available(); }

 private:
  int width_, height_;
  platform::BufferPool pool_;
  std::deque<cv::Mat> images_;
  std::uint64_t sequence_ = 0;
};

TEST(Undistortion, TheCameraWrapperRemapsFramesKeepsTheirTimesAndHoldsBackWhenItsPoolIsEmpty) {
  const auto lens = fisheye_camera(180);
  auto undistorter = Undistorter::create(lens, {});
  ASSERT_TRUE(undistorter.ok()) << undistorter.message();
  cv::Mat expected;
  std::vector<cv::Point2d> pixels;
  const cv::Mat image = dots_through(lens, grid_of_rays(40), pixels);
  undistorter->apply(image, expected);

  QueuedCamera inner(640, 480);
  for (int i = 0; i < 4; ++i) inner.push(image);
  UndistortedCamera camera(inner, std::move(*undistorter), 2);
  EXPECT_EQ(camera.width(), 640);
  EXPECT_EQ(camera.name(), "front");
  Frame a, b, c;
  ASSERT_EQ(camera.read(a, 0).status, ReadStatus::kOk);
  ASSERT_EQ(camera.read(b, 0).status, ReadStatus::kOk);
  EXPECT_EQ(inner.free_buffers(), 4u);  // the wrapped camera's frames went back at once
  EXPECT_EQ(a.sequence, 0u);
  EXPECT_EQ(b.sequence, 1u);
  EXPECT_EQ(b.camera, 3);
  EXPECT_EQ(b.t_sensor_ns, 1007);
  EXPECT_EQ(b.t_capture_ns, 1012);
  EXPECT_EQ(cv::norm(a.image(), expected, cv::NORM_INF), 0.0);
  // Both buffers lent: the wrapper times out without taking a frame from the wrapped camera.
  EXPECT_EQ(camera.read(c, 0).status, ReadStatus::kTimeout);
  EXPECT_EQ(inner.left(), 2u);
  a = Frame{};
  ASSERT_EQ(camera.read(c, 0).status, ReadStatus::kOk);
  EXPECT_EQ(c.sequence, 2u);
}

TEST(Undistortion, AFrameOfAnotherSizeIsAnErrorThatNamesTheCamera) {
  auto undistorter = Undistorter::create(fisheye_camera(180), {});
  ASSERT_TRUE(undistorter.ok()) << undistorter.message();
  QueuedCamera inner(320, 240);
  inner.push(cv::Mat(240, 320, CV_8UC3, cv::Scalar::all(0)));
  UndistortedCamera camera(inner, std::move(*undistorter));
  Frame frame;
  const ReadResult r = camera.read(frame, 0);
  EXPECT_EQ(r.status, ReadStatus::kError);
  EXPECT_THAT(r.message, HasSubstr("camera 'front': frame is 320x240, its fisheye calibration 640x480"));
  Frame end;
  EXPECT_EQ(camera.read(end, 0).status, ReadStatus::kEndOfStream);
}

}  // namespace
}  // namespace retrace::drivers
