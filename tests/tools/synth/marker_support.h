// Helpers shared by the synth tests: finding the magenta marker spheres in an image and predicting
// where a sphere's image centre lies under a pinhole camera.
#pragma once

#include <cmath>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

namespace retrace::tools::synth::testing {

struct Blob {
  Eigen::Vector2d centre;
  int area = 0;
  bool touches_border = false;
};

// Connected regions of pure magenta (the unlit marker colour) in a BGR image.
inline std::vector<Blob> find_magenta_blobs(const cv::Mat& bgr) {
  cv::Mat mask;
  cv::inRange(bgr, cv::Scalar(200, 0, 200), cv::Scalar(255, 50, 255), mask);
  cv::Mat labels, stats, centroids;
  const int n = cv::connectedComponentsWithStats(mask, labels, stats, centroids, 8);
  std::vector<Blob> blobs;
  for (int i = 1; i < n; ++i) {
    Blob b;
    b.area = stats.at<int>(i, cv::CC_STAT_AREA);
    b.centre = {centroids.at<double>(i, 0), centroids.at<double>(i, 1)};
    const int x = stats.at<int>(i, cv::CC_STAT_LEFT), y = stats.at<int>(i, cv::CC_STAT_TOP);
    const int w = stats.at<int>(i, cv::CC_STAT_WIDTH), h = stats.at<int>(i, cv::CC_STAT_HEIGHT);
    b.touches_border = x == 0 || y == 0 || x + w == bgr.cols || y + h == bgr.rows;
    blobs.push_back(b);
  }
  return blobs;
}

struct SphereImage {
  bool in_front = false;
  Eigen::Vector2d centre;  // the centre of the sphere's elliptical image, pixels
  double radius_px = 0;    // about
  double depth = 0;        // z of the sphere's centre in the camera frame
};

// The image of a sphere is an ellipse whose centre is not the projection of the sphere's centre: the
// two rays tangent to the sphere in the plane through the optical axis meet the image plane at
// tan(theta - alpha) and tan(theta + alpha), and the ellipse's centre lies half way between them.
inline SphereImage project_sphere(const Eigen::Vector3d& p_cam, double radius, double fx, double fy, double cx,
                                  double cy) {
  SphereImage out;
  const double distance = p_cam.norm();
  if (p_cam.z() <= radius || distance <= radius) return out;
  out.in_front = true;
  out.depth = p_cam.z();
  const double alpha = std::asin(radius / distance);
  const double rho = std::hypot(p_cam.x(), p_cam.y());
  const double theta = std::atan2(rho, p_cam.z());
  const double mid = 0.5 * (std::tan(theta + alpha) + std::tan(theta - alpha));
  Eigen::Vector2d n = Eigen::Vector2d::Zero();
  if (rho > 0) n = Eigen::Vector2d(p_cam.x(), p_cam.y()) / rho * mid;
  out.centre = {fx * n.x() + cx, fy * n.y() + cy};
  out.radius_px = fx * radius / p_cam.z();
  return out;
}

}  // namespace retrace::tools::synth::testing
