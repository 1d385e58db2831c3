// A fisheye camera rendered through a cube map: a rasteriser draws pinhole views only, and no
// pinhole reaches 180 degrees, so the camera's view is drawn as up to six 90-degree faces (front,
// right, left, up, down, back; only the faces the lens sees) and every fisheye pixel samples the
// face its ray passes through. The lens is equidistant (cv::fisheye with k1..k4 = 0): the pixel
// (u, v) sees the ray at angle theta = |((u - cx) / fx, (v - cy) / fy)| from the optical axis.
//
// Each face is rendered one pixel wider on every side than its 90 degrees, so bilinear sampling at a
// face's edge never reads the neighbouring face.
#pragma once

#include <cstdint>
#include <vector>

#include <opencv2/core/mat.hpp>

#include "platform/geometry.h"
#include "tools/synth/renderer.h"

namespace retrace::tools::synth {

class CubeFisheye {
 public:
  // `lens` is the fisheye's size and K. The faces' resolution matches the fisheye's at its centre.
  explicit CubeFisheye(const PinholeCamera& lens);

  struct Face {
    platform::Pose T_cam_face;  // the face camera in the fisheye camera's frame (a pure rotation)
  };
  // The faces the lens sees, in the order compose() takes their images.
  const std::vector<Face>& faces() const { return faces_; }
  // The pinhole camera every face is rendered with (square, a little over 90 degrees).
  const PinholeCamera& face_camera() const { return face_camera_; }

  // Samples the faces (RGBA, bottom row first, as GlRenderer reads them) into the fisheye image
  // (RGBA, bottom row first). `faces[i]` is faces()[i]'s image.
  void compose(const std::vector<std::vector<std::uint8_t>>& faces, std::vector<std::uint8_t>& rgba) const;

 private:
  PinholeCamera lens_;
  PinholeCamera face_camera_;
  std::vector<Face> faces_;
  cv::Mat map_xy_, map_fraction_;  // into the faces stacked top to bottom, as read
  mutable cv::Mat atlas_;
};

}  // namespace retrace::tools::synth
