// The structure check (pipeline/structure_check.h) on rendered stereo pairs with known poses: a
// textured ground plane with textured vertical stems beside a road, seen by a forward stereo camera
// 2.5 m up, pitched 6 deg down, along two drives that end facing each other 8 m apart (and along
// two drives the same way). Each drive's keyframes make a local landmark map; registering the two
// must recover the planar pose between the two vehicles, refuse another stem layout, refuse a true
// pose outside the prior window and a lattice of stems that fits several poses equally well.
#include "pipeline/structure_check.h"

#include <cmath>
#include <cstring>
#include <map>
#include <random>

#include <gtest/gtest.h>
#include <opencv2/imgproc.hpp>

#include "pipeline/verification.h"

namespace retrace::pipeline {
namespace {

constexpr int kWidth = 640;
constexpr int kHeight = 480;
constexpr double kBaseline = 0.3;
constexpr double kStemHeight = 6.0;
constexpr double kDeg = M_PI / 180.0;
// The ground texture's extent (metres, world frame) and resolution.
constexpr double kMinX = -30.0, kMaxX = 40.0, kMinY = -16.0, kMaxY = 16.0, kTexel = 0.02;

PinholeCamera camera() { return {320.0, 320.0, 319.5, 239.5, {0, 0, 0, 0, 0}}; }
StereoGeometry rig() { return {camera(), kBaseline}; }

// The left camera looks along the vehicle's x axis, 6 deg down, 2.5 m up; the right one is
// kBaseline to its right (camera x).
platform::Pose front_camera() {
  Eigen::Matrix3d R;
  R.col(0) = -Eigen::Vector3d::UnitY();  // x right
  R.col(1) = -Eigen::Vector3d::UnitZ();  // y down
  R.col(2) = Eigen::Vector3d::UnitX();   // z forward
  platform::Pose T;
  T.q = Eigen::Quaterniond(R * Eigen::AngleAxisd(-6.0 * M_PI / 180.0, Eigen::Vector3d::UnitX()));
  T.t = Eigen::Vector3d(1.0, 0.0, 2.5);
  return T;
}
platform::Pose right_camera() {
  platform::Pose offset;
  offset.t = Eigen::Vector3d(kBaseline, 0, 0);
  return front_camera() * offset;
}

double yaw_of(const platform::Pose& T) {
  const Eigen::Vector3d x = T.q * Eigen::Vector3d::UnitX();
  return std::atan2(x.y(), x.x());
}

struct Stem {
  double x = 0, y = 0, r = 0;
  double phase = 0;  // bark texture offset, metres around
};

// Blobs of every size on a grey background: gravel for the ground, bark with vertical streaks.
cv::Mat noise_texture(int rows, int cols, unsigned seed, int count, int max_radius) {
  cv::Mat image(rows, cols, CV_8UC1, cv::Scalar(110));
  std::mt19937 rng(seed);
  std::uniform_int_distribution<int> x(0, cols), y(0, rows), r(2, max_radius), v(20, 235);
  for (int i = 0; i < count; ++i) cv::circle(image, {x(rng), y(rng)}, r(rng), cv::Scalar(v(rng)), cv::FILLED);
  cv::GaussianBlur(image, image, cv::Size(0, 0), 1.5);
  return image;
}

struct Scene {
  std::vector<Stem> stems;
  cv::Mat ground, bark;  // 1 texel = kTexel m; the bark's rows run up the stem
};

// Stems of radius 0.1-0.3 m at random places beside a 4 m road along x (none on it), the same for
// one seed.
Scene forest(unsigned seed) {
  Scene s;
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> x(-28, 38), y(2.2, 14), r(0.1, 0.3), phase(0, 10);
  for (int i = 0; i < 150; ++i) {
    const double side = i % 2 == 0 ? 1.0 : -1.0;
    s.stems.push_back({x(rng), side * y(rng), r(rng), phase(rng)});
  }
  s.ground = noise_texture(static_cast<int>((kMaxY - kMinY) / kTexel),
                           static_cast<int>((kMaxX - kMinX) / kTexel), seed, 40000, 12);
  s.bark = noise_texture(static_cast<int>(kStemHeight / kTexel), 2000, seed + 1000, 6000, 4);
  cv::blur(s.bark, s.bark, cv::Size(1, 9));  // bark furrows run up the stem
  return s;
}

// Stems on a 2.5 m lattice beside the road: every lattice shift along the road fits as well.
Scene lattice() {
  Scene s = forest(77);
  s.stems.clear();
  for (double x = -28; x < 38; x += 2.5) {
    for (double y = 2.5; y < 14; y += 2.5) {
      s.stems.push_back({x, y, 0.2, x});
      s.stems.push_back({x, -y, 0.2, y});
    }
  }
  return s;
}

std::uint8_t sample(const cv::Mat& texture, double col, double row) {
  const int c = static_cast<int>(std::floor(col)), r = static_cast<int>(std::floor(row));
  if (r < 0 || r + 1 >= texture.rows) return 128;
  const int c0 = ((c % texture.cols) + texture.cols) % texture.cols, c1 = (c0 + 1) % texture.cols;
  const double a = col - c, b = row - r;
  const double v =
      (1 - a) * (1 - b) * texture.at<std::uint8_t>(r, c0) + a * (1 - b) * texture.at<std::uint8_t>(r, c1) +
      (1 - a) * b * texture.at<std::uint8_t>(r + 1, c0) + a * b * texture.at<std::uint8_t>(r + 1, c1);
  return static_cast<std::uint8_t>(std::lround(v));
}

// What a camera at T_world_cam sees: the nearest stem or the ground along each pixel's ray (sky:
// uniform grey, which block matching leaves without disparity), 2 x 2 samples a pixel.
cv::Mat render(const Scene& scene, const platform::Pose& T_world_cam) {
  constexpr int kSuper = 2;
  const PinholeCamera c = camera();
  const Eigen::Vector3d o = T_world_cam.t;
  // The stems each column of pixels can hit: those whose bounding box projects onto it (all of
  // them where the box reaches behind the camera).
  const platform::Pose T_cam_world = T_world_cam.inverse();
  std::vector<std::vector<const Stem*>> by_column(static_cast<std::size_t>(kWidth * kSuper));
  for (const Stem& s : scene.stems) {
    if (std::hypot(s.x - o.x(), s.y - o.y()) > 40) continue;
    double lo = 1e9, hi = -1e9;
    for (int corner = 0; corner < 8; ++corner) {
      const Eigen::Vector3d p =
          T_cam_world * Eigen::Vector3d(s.x + (corner & 1 ? s.r : -s.r), s.y + (corner & 2 ? s.r : -s.r),
                                        corner & 4 ? kStemHeight : 0.0);
      if (p.z() < 0.05) {
        lo = -1e9;
        hi = 1e9;
        break;
      }
      const double u = camera().fx * p.x() / p.z() + camera().cx;
      lo = std::min(lo, u);
      hi = std::max(hi, u);
    }
    const int first = std::max(0, static_cast<int>(std::floor((lo - 1) * kSuper)));
    const int last = std::min(kWidth * kSuper - 1, static_cast<int>(std::ceil((hi + 1) * kSuper)));
    for (int u = first; u <= last; ++u) by_column[static_cast<std::size_t>(u)].push_back(&s);
  }
  cv::Mat fine(kHeight * kSuper, kWidth * kSuper, CV_8UC1);
  for (int v = 0; v < fine.rows; ++v) {
    for (int u = 0; u < fine.cols; ++u) {
      const std::vector<const Stem*>& near = by_column[static_cast<std::size_t>(u)];
      const double pu = (u + 0.5) / kSuper - 0.5, pv = (v + 0.5) / kSuper - 0.5;
      const Eigen::Vector3d ray =
          T_world_cam.q * Eigen::Vector3d((pu - c.cx) / c.fx, (pv - c.cy) / c.fy, 1.0);
      double best = ray.z() < -1e-6 ? -o.z() / ray.z() : 1e9;
      const Stem* hit = nullptr;
      const double a = ray.x() * ray.x() + ray.y() * ray.y();
      for (const Stem* s : near) {
        const double fx = o.x() - s->x, fy = o.y() - s->y;
        const double b = fx * ray.x() + fy * ray.y();
        const double disc = b * b - a * (fx * fx + fy * fy - s->r * s->r);
        if (disc < 0) continue;
        const double t = (-b - std::sqrt(disc)) / a;
        const double z = o.z() + t * ray.z();
        if (t > 0 && t < best && z >= 0 && z <= kStemHeight) {
          best = t;
          hit = s;
        }
      }
      std::uint8_t value = 128;
      const Eigen::Vector3d p = o + best * ray;
      if (hit) {
        const double around = hit->r * std::atan2(p.y() - hit->y, p.x() - hit->x) + hit->phase;
        value = sample(scene.bark, around / kTexel, (kStemHeight - p.z()) / kTexel);
      } else if (best < 1e8) {
        value = sample(scene.ground, (p.x() - kMinX) / kTexel, (kMaxY - p.y()) / kTexel);
      }
      fine.at<std::uint8_t>(v, u) = value;
    }
  }
  cv::Mat out;
  cv::resize(fine, out, cv::Size(kWidth, kHeight), 0, 0, cv::INTER_AREA);
  return out;
}

LandmarkSet observe(const Scene& scene, const platform::Pose& T_world_vehicle,
                    const StructureOptions& options) {
  return extract_structure(render(scene, T_world_vehicle * front_camera()),
                           render(scene, T_world_vehicle * right_camera()), rig(), front_camera(), options);
}

platform::Pose planar(double x, double y, double yaw_rad) { return PlanarPose{x, y, yaw_rad}.to_pose(); }

// A drive's local map: keyframes every 3 m over the 12 m before `end`, driving along its heading,
// the odometry frame being the world's (dead reckoning without drift).
LandmarkSet drive_to(const Scene& scene, const PlanarPose& end, const StructureOptions& options) {
  // Rendering is most of the test's time, and several tests drive the same way.
  static std::map<std::tuple<const Scene*, double, double, double>, LandmarkSet> cache;
  const auto key = std::make_tuple(&scene, end.x, end.y, end.yaw_rad);
  if (auto it = cache.find(key); it != cache.end()) return it->second;
  LocalLandmarkMap map(options);
  for (int k = 4; k >= 0; --k) {
    const double back = 3.0 * k;
    const PlanarPose at{end.x - back * std::cos(end.yaw_rad), end.y - back * std::sin(end.yaw_rad),
                        end.yaw_rad};
    map.add(12.0 - back, at, observe(scene, at.to_pose(), options));
  }
  return cache[key] = map.snapshot();
}

// The pose error of a verified registration against the truth (metres, degrees).
std::pair<double, double> error_of(const StructureResult& r, const platform::Pose& truth) {
  return {(r.T_match_query_vehicle.t - truth.t).norm(),
          std::abs(std::remainder(yaw_of(r.T_match_query_vehicle) - yaw_of(truth), 2 * M_PI)) * 180 / M_PI};
}

StructurePrior prior_around(const platform::Pose& truth, double dx, double radius_m, double yaw_tol_deg) {
  return {{truth.t.x() + dx, truth.t.y(), yaw_of(truth)}, radius_m, yaw_tol_deg * M_PI / 180.0};
}

const Scene& scene_a() {
  static const Scene s = forest(1);
  return s;
}

TEST(StructureCheck, OneKeyframeSeesItsStemsWhereTheyStand) {
  const Scene& scene = scene_a();
  const StructureOptions options;
  const LandmarkSet seen = observe(scene, planar(0, 0, 0), options);
  ASSERT_GE(seen.landmarks.size(), 8u);
  // Landmarks of stem-like evidence (occupied over at least 6 slices, 1.8 m of column) sit on
  // stems' axes, not on the surfaces the camera saw: within 10 m of the camera to the stereo noise
  // there (on the near surface they would be 0.08-0.24 m off, 0.16 m on average); most of the
  // farther ones within the inlier distance. (Weaker landmarks include clutter the block matcher
  // makes of the ground texture.)
  int near = 0, far = 0, far_on_axis = 0;
  double near_sum = 0, near_max = 0;
  for (const Landmark& l : seen.landmarks) {
    if (l.weight < 6) continue;
    double nearest = 1e9;
    for (const Stem& s : scene.stems) nearest = std::min(nearest, std::hypot(s.x - l.x, s.y - l.y));
    if (std::hypot(l.x - front_camera().t.x(), l.y) < 10.0) {
      ++near;
      near_sum += nearest;
      near_max = std::max(near_max, nearest);
    } else {
      ++far;
      far_on_axis += nearest < options.max_error_m;
    }
  }
  ASSERT_GE(near, 4);
  EXPECT_LT(near_sum / near, 0.1);
  EXPECT_LT(near_max, 0.15);
  EXPECT_GE(far_on_axis, 0.7 * far);
}

// Two vehicles of scene A facing each other 8 m apart: their local maps and the true planar pose
// of the query vehicle in the match vehicle's frame.
struct FacingPair {
  LandmarkSet match, query;
  platform::Pose truth;
};
FacingPair facing_pair(const StructureOptions& options) {
  const PlanarPose then{0, 0, 0}, now{8.0, 0.4, 177.0 * M_PI / 180.0};
  return {drive_to(scene_a(), then, options), drive_to(scene_a(), now, options),
          then.to_pose().inverse() * now.to_pose()};
}

TEST(StructureCheck, TwoVehiclesFacingEachOtherGetTheirPlanarPose) {
  const StructureOptions options;
  const auto [match, query, truth] = facing_pair(options);
  const StructureResult r = register_structure(query, match, prior_around(truth, 3.0, 10.0, 20.0), options);
  ASSERT_TRUE(r.verified) << r.reason;
  EXPECT_GE(r.inliers, options.min_inliers + 6);
  const auto [metres, degrees] = error_of(r, truth);
  EXPECT_LT(metres, 0.06);  // 0.016 m, 0.23 deg here (0.036 m, 0.04 deg facing the same way)
  EXPECT_LT(degrees, 0.5);
  // Without a prior the whole plane and every yaw is searched, and the answer is the same.
  const StructureResult free = register_structure(query, match, std::nullopt, options);
  ASSERT_TRUE(free.verified) << free.reason;
  EXPECT_LT(error_of(free, truth).first, 0.06);
}

TEST(StructureCheck, TwoVehiclesFacingTheSameWayGetTheirPlanarPose) {
  const Scene& scene = scene_a();
  const StructureOptions options;
  const PlanarPose then{0, 0, 0}, now{6.0, -0.3, 4.0 * M_PI / 180.0};
  const platform::Pose truth = then.to_pose().inverse() * now.to_pose();
  const StructureResult r = register_structure(drive_to(scene, now, options), drive_to(scene, then, options),
                                               prior_around(truth, -2.0, 10.0, 20.0), options);
  ASSERT_TRUE(r.verified) << r.reason;
  const auto [metres, degrees] = error_of(r, truth);
  EXPECT_LT(metres, 0.06);  // 0.036 m, 0.04 deg here
  EXPECT_LT(degrees, 0.5);
}

TEST(StructureCheck, AnotherStemLayoutDoesNotVerify) {
  const StructureOptions options;
  const LandmarkSet match = drive_to(scene_a(), {0, 0, 0}, options);
  const platform::Pose truth = planar(8.0, 0.4, M_PI);
  const LandmarkSet elsewhere = drive_to(forest(2), {8.0, 0.4, M_PI}, options);
  const StructureResult other =
      register_structure(elsewhere, match, prior_around(truth, 0, 10.0, 20.0), options);
  EXPECT_FALSE(other.verified) << other.inliers << " inliers";
  EXPECT_FALSE(other.reason.empty());
  EXPECT_FALSE(register_structure(elsewhere, match, std::nullopt, options).verified);
  EXPECT_FALSE(register_structure({}, match, std::nullopt, options).verified);
}

TEST(StructureCheck, ATruePoseOutsideThePriorWindowIsRefusedAndTheReasonSaysSo) {
  const StructureOptions options;
  const auto [match, query, truth] = facing_pair(options);
  // Dead reckoning says 6 m farther along than the truth, and trusts itself to 3 m.
  const StructureResult far = register_structure(query, match, prior_around(truth, 6.0, 3.0, 20.0), options);
  EXPECT_FALSE(far.verified);
  EXPECT_NE(far.reason.find("prior window"), std::string::npos) << far.reason;
  // Or it has the heading 30 deg wrong, and trusts it to 10 deg.
  StructurePrior turned = prior_around(truth, 0, 10.0, 10.0);
  turned.T_match_query.yaw_rad += 30.0 * M_PI / 180.0;
  const StructureResult wrong_yaw = register_structure(query, match, turned, options);
  EXPECT_FALSE(wrong_yaw.verified);
  EXPECT_NE(wrong_yaw.reason.find("prior window"), std::string::npos) << wrong_yaw.reason;
}

TEST(StructureCheck, ALatticeOfStemsIsAmbiguousAndRefused) {
  const Scene scene = lattice();
  const StructureOptions options;
  const PlanarPose then{0, 0, 0}, now{8.0, 0.0, M_PI};
  const platform::Pose truth = then.to_pose().inverse() * now.to_pose();
  const StructureResult r = register_structure(drive_to(scene, now, options), drive_to(scene, then, options),
                                               prior_around(truth, 0, 10.0, 20.0), options);
  EXPECT_FALSE(r.verified) << r.inliers << " vs " << r.second_inliers;
  EXPECT_GE(r.second_inliers, options.min_inliers);
  EXPECT_NE(r.reason.find("ambiguous"), std::string::npos) << r.reason;
}

// Inside a tight window (an accepted closure a few metres back anchors it) the prior ranks the
// hypotheses: the lattice's shifted fits, farther from what the prior predicts than the true one,
// do not make it ambiguous; a rival the prior puts nearer still does.
TEST(StructureCheck, ATightPriorPicksTheLatticeShiftItPredicts) {
  const Scene scene = lattice();
  StructureOptions options;
  options.min_inliers = options.relaxed_min_inliers;  // as the match stage asks inside a tight window
  const PlanarPose then{0, 0, 0}, now{8.0, 0.0, M_PI};
  const platform::Pose truth = then.to_pose().inverse() * now.to_pose();
  const LandmarkSet query = drive_to(scene, now, options), match = drive_to(scene, then, options);

  StructurePrior window = prior_around(truth, 0.3, 3.5, 6.0);
  const StructureResult loose = register_structure(query, match, window, options);
  EXPECT_FALSE(loose.verified) << loose.inliers << " vs " << loose.second_inliers;
  EXPECT_NE(loose.reason.find("ambiguous"), std::string::npos) << loose.reason;

  window.tight = true;
  const StructureResult tight = register_structure(query, match, window, options);
  ASSERT_TRUE(tight.verified) << tight.reason;
  EXPECT_LT(error_of(tight, truth).first, 0.3);
  EXPECT_LT(tight.second_inliers, options.ambiguity_ratio * tight.inliers);

  // The prediction 1.6 m off the truth, 0.9 m from the next column of stems: that shift is the
  // nearer rival, and the best fit is ambiguous again.
  StructurePrior off = prior_around(truth, 1.6, 3.5, 6.0);
  off.tight = true;
  const StructureResult rival = register_structure(query, match, off, options);
  EXPECT_FALSE(rival.verified) << rival.inliers << " vs " << rival.second_inliers << ", "
                               << error_of(rival, truth).first << " m off";
  EXPECT_NE(rival.reason.find("ambiguous"), std::string::npos) << rival.reason;
}

TEST(LocalLandmarkMap, AStemSeenFromSeveralKeyframesIsOneLandmarkInTheNewestFrame) {
  StructureOptions options;
  LocalLandmarkMap map(options);
  // A stem at (10, 3) in the odometry frame, seen from keyframes driving along a gentle left bend;
  // each sees it a few centimetres off (stereo noise), in its own vehicle frame, beside a spurious
  // point of its own.
  const Eigen::Vector2d stem(10.0, 3.0);
  PlanarPose newest;
  for (int k = 0; k < 6; ++k) {
    const PlanarPose at{2.0 * k, 0.05 * k * k, 0.05 * k};
    const platform::Pose T_vehicle_odom = at.to_pose().inverse();
    const Eigen::Vector3d seen = T_vehicle_odom * Eigen::Vector3d(stem.x(), stem.y(), 0);
    const double jitter = 0.04 * ((k % 3) - 1);
    LandmarkSet observed;
    observed.landmarks.push_back(
        {static_cast<float>(seen.x() + jitter), static_cast<float>(seen.y() - jitter), 8});
    observed.landmarks.push_back({static_cast<float>(5.0 + k), static_cast<float>(-6.0 - k), 4});
    map.add(2.0 * k, at, observed);
    newest = at;
  }
  const LandmarkSet snapshot = map.snapshot();
  const Eigen::Vector3d expected = newest.to_pose().inverse() * Eigen::Vector3d(stem.x(), stem.y(), 0);
  int at_stem = 0;
  for (const Landmark& l : snapshot.landmarks) {
    if (std::hypot(l.x - expected.x(), l.y - expected.y()) < options.landmark_radius_m) {
      ++at_stem;
      EXPECT_NEAR(l.x, expected.x(), 0.05);
      EXPECT_NEAR(l.y, expected.y(), 0.05);
      EXPECT_GE(l.weight, 6 * 8 * 0.9) << "the six observations' weight";
    }
  }
  EXPECT_EQ(at_stem, 1);
  EXPECT_EQ(snapshot.landmarks.size(), 7u) << "the stem and the six spurious points";
  EXPECT_GT(snapshot.landmarks.front().weight, snapshot.landmarks.back().weight) << "strongest first";

  // Only the last accumulate_m of travel counts: 40 m on, with nothing seen since, the stem is gone.
  map.add(50.0, {50.0, 0, 0}, {});
  EXPECT_TRUE(map.snapshot().empty());
  map.clear();
  EXPECT_TRUE(map.snapshot().empty());
}

TEST(StructureOptions, ConfigErrorsNameTheKey) {
  auto config = platform::Config::parse("[structure]\nmin_inliers = 3\n", "test.toml");
  ASSERT_TRUE(config.ok()) << config.message();
  auto table = config->root().table("structure");
  ASSERT_TRUE(table.ok());
  StructureOptions options;
  const auto status = load_options(*table, options);
  ASSERT_FALSE(status);
  EXPECT_NE(status.message().find("min_inliers"), std::string::npos) << status.message();
  auto range = platform::Config::parse("[structure]\nmin_range_m = 5\nmax_range_m = 4\n", "test.toml");
  ASSERT_TRUE(range.ok());
  const auto range_status = load_options(*range->root().table("structure"), options);
  ASSERT_FALSE(range_status);
  EXPECT_NE(range_status.message().find("max_range_m"), std::string::npos) << range_status.message();
  auto unknown = platform::Config::parse("[structure]\nmin_inlier = 30\n", "test.toml");
  ASSERT_TRUE(unknown.ok());
  const auto unknown_status = load_options(*unknown->root().table("structure"), options);
  ASSERT_FALSE(unknown_status);
  EXPECT_NE(unknown_status.message().find("min_inlier"), std::string::npos) << unknown_status.message();
  auto good = platform::Config::parse("[structure]\nmin_inliers = 14\nenabled = false\n", "test.toml");
  ASSERT_TRUE(good.ok());
  StructureOptions loaded;
  ASSERT_TRUE(load_options(*good->root().table("structure"), loaded));
  EXPECT_EQ(loaded.min_inliers, 14);
  EXPECT_FALSE(loaded.enabled);
  EXPECT_NE(describe(loaded).find("min_inliers=14"), std::string::npos) << describe(loaded);
}

TEST(StructureOptions, ASmallerUnanchoredWindowNeedsFewerInliersDownToItsFloor) {
  StructureOptions o;  // min_inliers 12 at the 10 m, 20 deg reference window
  o.window_inliers_per_log = 1.0;
  o.small_window_min_inliers = 8;
  const double reference_yaw = o.window_reference_yaw_deg * kDeg;
  EXPECT_EQ(window_min_inliers(o, 10.0, reference_yaw), 12);
  EXPECT_EQ(window_min_inliers(o, 25.0, 2 * reference_yaw), 12) << "a wider window keeps min_inliers";
  // e^3 times smaller a search: three fewer. A radius e^-1 x and a yaw tolerance e^-1 x is e^-3.
  EXPECT_EQ(window_min_inliers(o, 10.0 / M_E, reference_yaw / M_E), 9);
  // Half way there rounds up: needing fewer is the risk, so the count errs high.
  EXPECT_EQ(window_min_inliers(o, 10.0 / std::exp(0.75), reference_yaw), 11);
  EXPECT_EQ(window_min_inliers(o, 0.5, 1.0 * kDeg), 8) << "never under small_window_min_inliers";
  o.min_inliers = 7;
  o.relaxed_min_inliers = 6;
  EXPECT_EQ(window_min_inliers(o, 0.5, 1.0 * kDeg), 7) << "nor over min_inliers";
  o.window_inliers_per_log = 0;
  o.min_inliers = 12;
  EXPECT_EQ(window_min_inliers(o, 3.0, 5.0 * kDeg), 12) << "0 a factor e: min_inliers everywhere";
  // The floor may not undercut the anchored windows' count, and the config says which key is wrong.
  auto config = platform::Config::parse("[structure]\nsmall_window_min_inliers = 6\n", "test.toml");
  ASSERT_TRUE(config.ok());
  StructureOptions loaded;
  const auto status = load_options(*config->root().table("structure"), loaded);
  ASSERT_FALSE(status);
  EXPECT_NE(status.message().find("small_window_min_inliers"), std::string::npos) << status.message();
}

TEST(KeyframeGeometryBlob, StructureLandmarksRoundTripAndVersions1And2StillParse) {
  KeyframeGeometry g;
  g.structure.landmarks = {{1.5F, -2.25F, 7.0F}, {12.0F, 3.5F, 0.5F}};
  EXPECT_FALSE(g.empty()) << "landmarks alone are geometry";
  EXPECT_GE(g.bytes(), 2 * sizeof(Landmark));
  const auto bytes = serialise(g);
  ASSERT_EQ(bytes[4], 3) << "version 3";
  auto back = parse_geometry(bytes);
  ASSERT_TRUE(back.ok()) << back.message();
  ASSERT_EQ(back->structure.landmarks.size(), 2u);
  EXPECT_EQ(back->structure.landmarks[1].x, 12.0F);
  EXPECT_EQ(back->structure.landmarks[1].y, 3.5F);
  EXPECT_EQ(back->structure.landmarks[1].weight, 0.5F);
  EXPECT_TRUE(back->ground.empty());
  // Every truncation is refused; a cut in the structure part names it.
  for (std::size_t n = 1; n < bytes.size(); ++n) EXPECT_FALSE(parse_geometry(std::span(bytes).first(n))) << n;
  auto cut = parse_geometry(std::span(bytes).first(bytes.size() - 1));
  EXPECT_NE(cut.message().find("structure"), std::string::npos) << cut.message();
  auto bad_weight = bytes;
  const float minus = -1.0F;
  std::memcpy(bad_weight.data() + bytes.size() - 4, &minus, sizeof minus);
  EXPECT_NE(parse_geometry(bad_weight).message().find("structure landmark 1"), std::string::npos);
  // Version 2 (maps written before the structure check): features and road-surface features, no
  // structure count after them. Version 1: the features alone.
  const std::vector<std::uint8_t> v2 = {'R', 'G', 'E', 'O', 2, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0};
  auto old2 = parse_geometry(v2);
  ASSERT_TRUE(old2.ok()) << old2.message();
  EXPECT_TRUE(old2->structure.empty());
  auto v2_long = v2;
  v2_long.insert(v2_long.end(), {0, 0, 0, 0});
  EXPECT_FALSE(parse_geometry(v2_long).ok()) << "a version-2 blob has no structure part";
  const std::vector<std::uint8_t> v1 = {'R', 'G', 'E', 'O', 1, 0, 0, 0, 0, 0, 0, 0};
  auto old1 = parse_geometry(v1);
  ASSERT_TRUE(old1.ok()) << old1.message();
  EXPECT_TRUE(old1->structure.empty());
  const std::vector<std::uint8_t> v4 = {'R', 'G', 'E', 'O', 4, 0, 0, 0, 0, 0, 0, 0};
  EXPECT_FALSE(parse_geometry(v4).ok());
}

}  // namespace
}  // namespace retrace::pipeline
