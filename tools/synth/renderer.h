// The OpenGL ES 3 renderer of the synthetic world, headless through EGL (EGL_PLATFORM_SURFACELESS_MESA:
// Mesa's llvmpipe here, a GPU driver elsewhere). It draws into an off-screen framebuffer and reads
// the pixels back.
//
// Geometry agrees with the ground truth to sub-pixel: the projection matrix is built from the pinhole
// intrinsics with OpenCV's convention ((0, 0) is the centre of the top-left pixel), rasterisation
// samples at pixel centres, and the image rows are flipped from GL's bottom-up order. A world point
// p_world lands at u = fx * x / z + cx, v = fy * y / z + cy with (x, y, z) = T_world_cam^-1 * p_world.
//
// Thread-safety: none. The EGL context is current on the thread that created the renderer, and every
// member must be called from that thread.
#pragma once

#include <cstdint>
#include <memory>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core/mat.hpp>

#include "platform/geometry.h"
#include "platform/result.h"
#include "tools/synth/meshes.h"
#include "tools/synth/shadows.h"
#include "tools/synth/textures.h"
#include "tools/synth/world.h"

namespace retrace::tools::synth {

struct PinholeCamera {
  int width = 640;
  int height = 480;
  double fx = 320, fy = 320, cx = 319.5, cy = 239.5;  // pixels, (0, 0) = centre of the top-left pixel
};

// The GL projection matrix (camera looking down -z in GL eye space) that maps a point to the pixel
// the pinhole model gives; near/far in metres.
Eigen::Matrix4d projection_from_intrinsics(const PinholeCamera& camera, double near_m, double far_m);
// GL eye coordinates from world coordinates: the OpenCV camera frame with y and z negated.
Eigen::Matrix4d view_from_pose(const platform::Pose& T_world_cam);

// Converts glReadPixels output (RGBA, bottom row first) to an OpenCV image (BGR, top row first).
cv::Mat rgba_bottom_up_to_bgr(const std::uint8_t* rgba, int width, int height);

struct RenderStats {
  int instances = 0;   // drawn this frame
  int chunks = 0;      // terrain and road chunks drawn
  int draw_calls = 0;
  long triangles = 0;  // per view
};

class GlRenderer {
 public:
  // Framebuffers of width x height: the largest view it will render (smaller ones use a corner).
  static platform::Result<std::unique_ptr<GlRenderer>> create(int width, int height);
  ~GlRenderer();
  GlRenderer(const GlRenderer&) = delete;
  GlRenderer& operator=(const GlRenderer&) = delete;

  // Uploads the world's geometry and textures; the world must outlive the renderer.
  platform::Status load(const World& world, const MeshLibrary& meshes, const TextureSet& textures);
  // Sun, sky and fog for the following frames; recomputes the ground shadows when the sun moved.
  void set_environment(const Environment& environment);

  // Chooses what to draw for a stereo rig whose left camera is at T_world_cam (the right one is
  // `baseline_m` to its right). Call before render() for each new rig pose.
  void prepare(const platform::Pose& T_world_cam, const PinholeCamera& camera, double baseline_m);
  // Renders one view; `rgba` receives width*height*4 bytes, bottom row first (as GL reads them).
  platform::Status render(const platform::Pose& T_world_cam, const PinholeCamera& camera, std::vector<std::uint8_t>& rgba);
  // Renders both views of a stereo pair into two framebuffers before reading either back, so that
  // llvmpipe rasterises the left view on its worker threads while this thread shades the right
  // view's vertices.
  platform::Status render_pair(const platform::Pose& T_world_left, const platform::Pose& T_world_right,
                               const PinholeCamera& camera, std::vector<std::uint8_t>& left,
                               std::vector<std::uint8_t>& right);

  const RenderStats& stats() const { return stats_; }
  std::string description() const;  // GL renderer and version

 private:
  struct Impl;
  explicit GlRenderer(std::unique_ptr<Impl> impl);
  platform::Status draw(const platform::Pose& T_world_cam, const PinholeCamera& camera, int framebuffer);
  platform::Status read(int framebuffer, std::vector<std::uint8_t>& rgba);
  std::unique_ptr<Impl> impl_;
  RenderStats stats_;
};

}  // namespace retrace::tools::synth
