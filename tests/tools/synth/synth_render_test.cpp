// The renderer against the geometry: marker spheres must appear where the pinhole model puts them
// (within a pixel, for an off-centre principal point too), the right camera must see them shifted by
// fx * b / Z, images must be reproducible, and the GL read-back must be flipped to image rows.
#include <cmath>
#include <cstdio>

#include <gtest/gtest.h>
#include <opencv2/imgproc.hpp>

#include "tests/tools/synth/marker_support.h"
#include "tools/synth/meshes.h"
#include "tools/synth/renderer.h"
#include "tools/synth/sensors.h"
#include "tools/synth/textures.h"
#include "tools/synth/world.h"

namespace retrace::tools::synth {
namespace {

using testing::find_magenta_blobs;
using testing::project_sphere;

const char* kMarkerWorld = R"(
name = "markers"
[terrain]
margin_m = 40
[road]
main_length_m = 60
[forest]
tree_density = 0
undergrowth_density = 0
rock_density = 0
stump_density = 0
log_pile_spacing_m = 0
landmark_spacing_m = 0
[markers]
count = 40
radius_m = 0.15
lateral_min_m = 2.5
lateral_max_m = 6.0
)";

struct Scene {
  World world;
  MeshLibrary meshes;
  TextureSet textures;
  std::unique_ptr<GlRenderer> renderer;
};

// A renderer with a world loaded, or a reason to skip.
std::unique_ptr<Scene> make_scene(const WorldParams& params, std::uint64_t seed, int width, int height, std::string* why) {
  auto world = World::generate(params, seed);
  if (!world.ok()) {
    *why = world.message();
    return nullptr;
  }
  auto renderer = GlRenderer::create(width, height);
  if (!renderer.ok()) {
    *why = renderer.message();
    return nullptr;
  }
  auto scene = std::make_unique<Scene>(Scene{std::move(*world), build_meshes(seed), generate_textures(seed), std::move(*renderer)});
  auto loaded = scene->renderer->load(scene->world, scene->meshes, scene->textures);
  if (!loaded.ok()) {
    *why = loaded.message();
    return nullptr;
  }
  scene->renderer->set_environment(scene->world.environments[0]);
  return scene;
}

cv::Mat render(Scene& scene, const platform::Pose& T_world_cam, const PinholeCamera& camera) {
  std::vector<std::uint8_t> rgba;
  scene.renderer->prepare(T_world_cam, camera, 0.3);
  auto status = scene.renderer->render(T_world_cam, camera, rgba);
  EXPECT_TRUE(status.ok()) << status.message();
  return rgba_bottom_up_to_bgr(rgba.data(), camera.width, camera.height);
}

struct Observation {
  Eigen::Vector2d predicted, measured;
  double depth;
  int marker;
};

// Markers whose image is whole, large enough to measure and apart from the others.
std::vector<Observation> observe(const World& world, const cv::Mat& image, const platform::Pose& T_world_cam,
                                 const PinholeCamera& c) {
  const auto blobs = find_magenta_blobs(image);
  std::vector<testing::SphereImage> predicted;
  const double r = world.params.markers.radius_m;
  for (const Eigen::Vector3d& m : world.markers) {
    predicted.push_back(project_sphere(T_world_cam.inverse() * m, r, c.fx, c.fy, c.cx, c.cy));
  }
  std::vector<Observation> out;
  for (std::size_t i = 0; i < predicted.size(); ++i) {
    const auto& p = predicted[i];
    if (!p.in_front || p.radius_px < 2.5) continue;
    const double margin = p.radius_px + 3;
    if (p.centre.x() < margin || p.centre.y() < margin || p.centre.x() > c.width - margin || p.centre.y() > c.height - margin) continue;
    bool crowded = false;
    for (std::size_t j = 0; j < predicted.size(); ++j) {
      if (j != i && predicted[j].in_front && (predicted[j].centre - p.centre).norm() < p.radius_px + predicted[j].radius_px + 4) crowded = true;
    }
    if (crowded) continue;
    const testing::Blob* best = nullptr;
    for (const auto& b : blobs) {
      if (best == nullptr || (b.centre - p.centre).norm() < (best->centre - p.centre).norm()) best = &b;
    }
    if (best == nullptr || (best->centre - p.centre).norm() > p.radius_px + 3 || best->touches_border) continue;
    // A marker partly hidden by the ground gives a short blob; only whole ones are measured.
    const double expected_area = 3.14159 * p.radius_px * p.radius_px;
    if (best->area < 0.8 * expected_area) continue;
    out.push_back({p.centre, best->centre, p.depth, static_cast<int>(i)});
  }
  return out;
}

std::vector<platform::Pose> camera_poses(const World& world) {
  const StereoRig rig = make_rig(world.params.camera);
  std::vector<platform::Pose> poses;
  for (double t : {0.0, 4.0, 9.0, 15.0}) {
    const VehicleState st = world.route.state_at(t);
    poses.push_back(st.T_world_vehicle * rig.T_vehicle_left);
  }
  return poses;
}

TEST(SynthRender, MarkersLandWhereThePinholeModelPutsThem) {
  auto params = parse_world_text(kMarkerWorld, "markers.toml");
  ASSERT_TRUE(params.ok()) << params.message();
  // An off-centre principal point and fx != fy: a sign or half-pixel error in the projection shows.
  PinholeCamera camera{640, 480, 330.0, 310.0, 301.25, 251.75};
  std::string why;
  auto scene = make_scene(*params, 5, camera.width, camera.height, &why);
  if (!scene) GTEST_SKIP() << "no OpenGL ES renderer: " << why;
  int measured = 0;
  double sum = 0, worst = 0;
  for (const platform::Pose& pose : camera_poses(scene->world)) {
    const cv::Mat image = render(*scene, pose, camera);
    for (const Observation& o : observe(scene->world, image, pose, camera)) {
      const double e = (o.measured - o.predicted).norm();
      EXPECT_LT(e, 1.0) << "marker " << o.marker << " predicted (" << o.predicted.transpose() << ") drawn ("
                        << o.measured.transpose() << ")";
      sum += e;
      worst = std::max(worst, e);
      ++measured;
    }
  }
  std::printf("[ markers  ] %d measured, mean error %.3f px, worst %.3f px\n", measured, measured ? sum / measured : 0.0, worst);
  ASSERT_GE(measured, 10) << "too few markers to measure";
  EXPECT_LT(sum / measured, 0.3) << "mean error over " << measured << " markers; worst " << worst;
}

TEST(SynthRender, StereoDisparityIsFocalTimesBaselineOverDepth) {
  auto params = parse_world_text(kMarkerWorld, "markers.toml");
  ASSERT_TRUE(params.ok()) << params.message();
  std::string why;
  auto scene = make_scene(*params, 6, 640, 480, &why);
  if (!scene) GTEST_SKIP() << "no OpenGL ES renderer: " << why;
  const StereoRig rig = make_rig(scene->world.params.camera);
  const PinholeCamera& camera = rig.intrinsics;
  double fb_sum = 0, d_sum2 = 0;  // least squares for b in d = fx * b / Z
  int pairs = 0;
  for (const platform::Pose& left_pose : camera_poses(scene->world)) {
    const platform::Pose right_pose = left_pose * rig.T_left_right;
    const auto left = observe(scene->world, render(*scene, left_pose, camera), left_pose, camera);
    const auto right = observe(scene->world, render(*scene, right_pose, camera), right_pose, camera);
    for (const Observation& l : left) {
      for (const Observation& r : right) {
        if (r.marker != l.marker) continue;
        // Rectified: the same row in both images.
        EXPECT_NEAR(l.measured.y(), r.measured.y(), 0.5) << "marker " << l.marker;
        const double disparity = l.measured.x() - r.measured.x();
        EXPECT_NEAR(disparity, camera.fx * rig.baseline_m / l.depth, 0.75) << "marker " << l.marker << " at " << l.depth << " m";
        const double k = camera.fx / l.depth;
        fb_sum += k * disparity;
        d_sum2 += k * k;
        ++pairs;
      }
    }
  }
  ASSERT_GE(pairs, 8);
  EXPECT_NEAR(fb_sum / d_sum2, rig.baseline_m, 0.01) << "baseline estimated from " << pairs << " disparities";
}

TEST(SynthRender, SameInputSameImageOtherSeedOtherImage) {
  auto params = load_preset("forest-small");
  ASSERT_TRUE(params.ok());
  params->camera.width = 320;
  params->camera.height = 240;
  std::string why;
  auto a = make_scene(*params, 1, 320, 240, &why);
  if (!a) GTEST_SKIP() << "no OpenGL ES renderer: " << why;
  auto b = make_scene(*params, 2, 320, 240, &why);
  ASSERT_TRUE(b) << why;
  const StereoRig rig = make_rig(params->camera);
  const platform::Pose pose_a = a->world.route.state_at(3.0).T_world_vehicle * rig.T_vehicle_left;
  const cv::Mat first = render(*a, pose_a, rig.intrinsics);
  const cv::Mat again = render(*a, pose_a, rig.intrinsics);
  EXPECT_EQ(cv::norm(first, again, cv::NORM_INF), 0.0);
  const platform::Pose pose_b = b->world.route.state_at(3.0).T_world_vehicle * rig.T_vehicle_left;
  const cv::Mat other = render(*b, pose_b, rig.intrinsics);
  EXPECT_GT(cv::norm(first, other, cv::NORM_L1) / first.total(), 10.0);
  // Not a blank frame: sky above, darker forest and road below, plenty of texture.
  cv::Scalar mean, stddev;
  cv::meanStdDev(first, mean, stddev);
  EXPECT_GT(stddev[0] + stddev[1] + stddev[2], 30.0);
  const double top = cv::mean(first.rowRange(0, 20))[0];
  const double bottom = cv::mean(first.rowRange(first.rows - 20, first.rows))[0];
  EXPECT_NE(top, bottom);
}

TEST(SynthRender, ReadBackIsFlippedToImageRows) {
  // GL rows come bottom first; the image's first row is the top.
  const int w = 4, h = 3;
  std::vector<std::uint8_t> rgba(static_cast<std::size_t>(w) * h * 4, 0);
  for (int x = 0; x < w; ++x) {
    rgba[static_cast<std::size_t>(x) * 4 + 0] = 255;  // GL row 0 (bottom): red
    rgba[static_cast<std::size_t>((h - 1) * w + x) * 4 + 2] = 255;  // GL top row: blue
  }
  const cv::Mat bgr = rgba_bottom_up_to_bgr(rgba.data(), w, h);
  EXPECT_EQ(bgr.at<cv::Vec3b>(h - 1, 0), cv::Vec3b(0, 0, 255));  // bottom row red (BGR)
  EXPECT_EQ(bgr.at<cv::Vec3b>(0, 0), cv::Vec3b(255, 0, 0));      // top row blue
}

TEST(SynthRender, ProjectionMatrixMatchesThePinholeModel) {
  const PinholeCamera c{640, 480, 330.0, 310.0, 301.25, 251.75};
  const Eigen::Matrix4d P = projection_from_intrinsics(c, 0.3, 200.0);
  platform::Pose T_world_cam;
  T_world_cam.t = Eigen::Vector3d(3, -2, 1.5);
  T_world_cam.q = Eigen::Quaterniond(Eigen::AngleAxisd(0.7, Eigen::Vector3d(0.2, 1, 0.3).normalized()));
  const Eigen::Matrix4d V = view_from_pose(T_world_cam);
  for (const Eigen::Vector3d& p_cam : {Eigen::Vector3d(0.5, -0.3, 4.0), Eigen::Vector3d(-2, 1.4, 9), Eigen::Vector3d(0, 0, 1)}) {
    const Eigen::Vector3d p_world = T_world_cam * p_cam;
    const Eigen::Vector4d clip = P * V * p_world.homogeneous();
    const Eigen::Vector3d ndc = clip.head<3>() / clip.w();
    // Viewport: window x = (ndc + 1) * W / 2, pixel centres at i + 0.5; image rows run downwards.
    const double u = (ndc.x() + 1) * 0.5 * c.width - 0.5;
    const double v = c.height - (ndc.y() + 1) * 0.5 * c.height - 0.5;
    EXPECT_NEAR(u, c.fx * p_cam.x() / p_cam.z() + c.cx, 1e-9);
    EXPECT_NEAR(v, c.fy * p_cam.y() / p_cam.z() + c.cy, 1e-9);
    EXPECT_GT(ndc.z(), -1.0);
    EXPECT_LT(ndc.z(), 1.0);
  }
}

// The road texture repeats every 8 m; [terrain] ground_detail lays a non-repeating layer over it.
// On a straight, flat road without trees, a camera 8 m further on sees the same road surface in
// front of it without the detail, and another one with it; at 0 the frame is the one of a world
// without the key.
TEST(SynthRender, GroundDetailBreaksTheRoadTexturesRepeatAndIsOffAtZero) {
  // The marker world without its markers, flat and straight.
  auto base = parse_world_text(kMarkerWorld, "markers.toml");
  ASSERT_TRUE(base.ok()) << base.message();
  base->markers.count = 0;
  base->terrain.relief_m = 0;
  base->terrain.roughness_m = 0;
  base->road.curviness = 0;
  base->route.lateral_wander_m = 0;
  base->camera.width = 320;
  base->camera.height = 240;
  WorldParams zero = *base;
  zero.terrain.ground_detail = 0.0;
  WorldParams detail = *base;
  detail.terrain.ground_detail = 1.0;
  std::string why;
  auto plain_scene = make_scene(*base, 1, 320, 240, &why);
  if (!plain_scene) GTEST_SKIP() << "no OpenGL ES renderer: " << why;
  auto zero_scene = make_scene(zero, 1, 320, 240, &why);
  auto detail_scene = make_scene(detail, 1, 320, 240, &why);
  ASSERT_TRUE(zero_scene && detail_scene) << why;
  const StereoRig rig = make_rig(base->camera);
  const platform::Pose here = plain_scene->world.route.state_at(5.0).T_world_vehicle;
  platform::Pose ahead = here;
  ahead.t += here.q * Eigen::Vector3d(8.0, 0, 0);
  const cv::Rect road(120, 180, 80, 60);  // the road surface 3-5 m in front of the camera
  auto at = [&](Scene& scene, const platform::Pose& T_world_vehicle) {
    cv::Mat gray;
    cv::cvtColor(render(scene, T_world_vehicle * rig.T_vehicle_left, rig.intrinsics), gray,
                 cv::COLOR_BGR2GRAY);
    return gray;
  };
  const cv::Mat plain_here = at(*plain_scene, here);
  EXPECT_EQ(cv::norm(plain_here, at(*zero_scene, here), cv::NORM_INF), 0.0)
      << "ground_detail 0 changed the frame";
  const double repeat_plain =
      cv::norm(plain_here(road), at(*plain_scene, ahead)(road), cv::NORM_L1) / road.area();
  const cv::Mat detail_here = at(*detail_scene, here);
  const double repeat_detail =
      cv::norm(detail_here(road), at(*detail_scene, ahead)(road), cv::NORM_L1) / road.area();
  EXPECT_LT(repeat_plain, 3.0) << "the plain road surface should repeat 8 m on";
  EXPECT_GT(repeat_detail, 4.0 * std::max(repeat_plain, 1.0)) << "the detail should differ 8 m on";
  // The sky is not ground: the detail leaves it alone.
  EXPECT_EQ(cv::norm(plain_here.rowRange(0, 20), detail_here.rowRange(0, 20), cv::NORM_INF), 0.0);
}

}  // namespace
}  // namespace retrace::tools::synth
