#include "tools/synth/fisheye.h"

#include <array>
#include <cmath>
#include <cstring>

#include <Eigen/Geometry>
#include <opencv2/imgproc.hpp>

namespace retrace::tools::synth {

namespace {

// Face axes (x right, y down, z the face's view direction) in the camera frame (OpenCV: x right,
// y down, z forward); each is right-handed.
struct FaceAxes {
  Eigen::Vector3d x, y, z;
};
const std::array<FaceAxes, 6> kFaceAxes = {{
    {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}},    // front
    {{0, 0, -1}, {0, 1, 0}, {1, 0, 0}},   // right
    {{0, 0, 1}, {0, 1, 0}, {-1, 0, 0}},   // left
    {{1, 0, 0}, {0, 0, 1}, {0, -1, 0}},   // up
    {{1, 0, 0}, {0, 0, -1}, {0, 1, 0}},   // down
    {{-1, 0, 0}, {0, 1, 0}, {0, 0, -1}},  // back
}};

// The face a camera-frame ray passes through: the axis of its largest component, with its sign.
int face_of(const Eigen::Vector3d& d) {
  const Eigen::Vector3d a = d.cwiseAbs();
  if (a.z() >= a.x() && a.z() >= a.y()) return d.z() > 0 ? 0 : 5;
  if (a.x() >= a.y()) return d.x() > 0 ? 1 : 2;
  return d.y() < 0 ? 3 : 4;
}

}  // namespace

CubeFisheye::CubeFisheye(const PinholeCamera& lens) : lens_(lens) {
  // A face pixel at the face's centre spans 2 / S radians for a face of S pixels over 90 degrees;
  // the fisheye's centre pixel spans 1 / fx. S = 2 fx makes them equal.
  const int span = std::max(16, static_cast<int>(std::ceil(2.0 * lens.fx)));
  face_camera_.width = face_camera_.height = span + 2;
  face_camera_.fx = face_camera_.fy = 0.5 * span;
  face_camera_.cx = face_camera_.cy = 0.5 * (span + 1);
  const int side = face_camera_.width;

  // The ray of every fisheye pixel, its face and where it lands there.
  std::vector<int> face_index(static_cast<std::size_t>(lens.width) * lens.height);
  std::vector<Eigen::Vector2d> face_pixel(face_index.size());
  std::array<bool, 6> used{};
  for (int v = 0; v < lens.height; ++v) {
    for (int u = 0; u < lens.width; ++u) {
      const double a = (u - lens.cx) / lens.fx, b = (v - lens.cy) / lens.fy;
      const double theta = std::hypot(a, b);
      Eigen::Vector3d ray(0, 0, 1);
      if (theta > 0)
        ray = Eigen::Vector3d(std::sin(theta) * a / theta, std::sin(theta) * b / theta, std::cos(theta));
      const int f = face_of(ray);
      const FaceAxes& axes = kFaceAxes[static_cast<std::size_t>(f)];
      const double z = axes.z.dot(ray);
      const std::size_t i = static_cast<std::size_t>(v) * lens.width + u;
      face_index[i] = f;
      face_pixel[i] = {face_camera_.fx * axes.x.dot(ray) / z + face_camera_.cx,
                       face_camera_.fy * axes.y.dot(ray) / z + face_camera_.cy};
      used[static_cast<std::size_t>(f)] = true;
    }
  }
  std::array<int, 6> slot{};
  for (int f = 0; f < 6; ++f) {
    if (!used[static_cast<std::size_t>(f)]) continue;
    slot[static_cast<std::size_t>(f)] = static_cast<int>(faces_.size());
    const FaceAxes& axes = kFaceAxes[static_cast<std::size_t>(f)];
    Eigen::Matrix3d R;
    R.col(0) = axes.x;
    R.col(1) = axes.y;
    R.col(2) = axes.z;
    Face face;
    face.T_cam_face.q = Eigen::Quaterniond(R);
    faces_.push_back(face);
  }

  // Both images are bottom row first: fisheye row r is image row (height - 1 - r), and a face's
  // image row y is its buffer row (side - 1 - y) in the slot's block of the stacked faces.
  cv::Mat map(lens.height, lens.width, CV_32FC2);
  for (int r = 0; r < lens.height; ++r) {
    const int v = lens.height - 1 - r;
    for (int u = 0; u < lens.width; ++u) {
      const std::size_t i = static_cast<std::size_t>(v) * lens.width + u;
      const Eigen::Vector2d& p = face_pixel[i];
      const int s = slot[static_cast<std::size_t>(face_index[i])];
      map.at<cv::Vec2f>(r, u) = {static_cast<float>(p.x()),
                                 static_cast<float>(s * side + (side - 1) - p.y())};
    }
  }
  cv::convertMaps(map, cv::noArray(), map_xy_, map_fraction_, CV_16SC2);
}

void CubeFisheye::compose(const std::vector<std::vector<std::uint8_t>>& faces,
                          std::vector<std::uint8_t>& rgba) const {
  const int side = face_camera_.width;
  const std::size_t face_bytes = static_cast<std::size_t>(side) * side * 4;
  atlas_.create(side * static_cast<int>(faces_.size()), side, CV_8UC4);
  for (std::size_t k = 0; k < faces_.size(); ++k) {
    std::memcpy(atlas_.ptr(static_cast<int>(k) * side), faces[k].data(), face_bytes);
  }
  rgba.resize(static_cast<std::size_t>(lens_.width) * lens_.height * 4);
  cv::Mat out(lens_.height, lens_.width, CV_8UC4, rgba.data());
  cv::remap(atlas_, out, map_xy_, map_fraction_, cv::INTER_LINEAR, cv::BORDER_REPLICATE);
}

}  // namespace retrace::tools::synth
