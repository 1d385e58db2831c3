#include "pipeline/ground_check.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstring>
#include <random>

#include <fmt/format.h>
#include <opencv2/calib3d.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>

#include "pipeline/verification.h"
#include "platform/config_check.h"

namespace retrace::pipeline {
namespace {

struct NearestTwo {
  int best = -1;
  int best_distance = 1 << 30;
  int second_distance = 1 << 30;
};

// Every query descriptor's two nearest train descriptors by Hamming distance (32-byte ORB rows).
// cv::BFMatcher takes 15 ms for 1500 x 1500 here, most of the road-surface check; four hardware
// popcounts per pair take a fifth of that. The body is compiled twice, with and without the
// POPCNT instruction (every x86-64 CPU since 2008 has it; std::popcount elsewhere is the
// architecture's own, NEON's cnt on aarch64).
template <typename Popcount>
inline void nearest_two_with(const cv::Mat& query, const cv::Mat& train, std::vector<NearestTwo>& out,
                             Popcount popcount) {
  const int n = train.rows;
  for (int i = 0; i < query.rows; ++i) {
    std::uint64_t q[4];
    std::memcpy(q, query.ptr<std::uint8_t>(i), sizeof q);
    NearestTwo& r = out[static_cast<std::size_t>(i)];
    for (int j = 0; j < n; ++j) {
      std::uint64_t t[4];
      std::memcpy(t, train.ptr<std::uint8_t>(j), sizeof t);
      const int d =
          popcount(q[0] ^ t[0]) + popcount(q[1] ^ t[1]) + popcount(q[2] ^ t[2]) + popcount(q[3] ^ t[3]);
      if (d < r.best_distance) {
        r.second_distance = r.best_distance;
        r.best_distance = d;
        r.best = j;
      } else if (d < r.second_distance) {
        r.second_distance = d;
      }
    }
  }
}

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
__attribute__((target("popcnt"))) void nearest_two_popcnt(const cv::Mat& query, const cv::Mat& train,
                                                          std::vector<NearestTwo>& out) {
  nearest_two_with(query, train, out, [](std::uint64_t x) { return __builtin_popcountll(x); });
}
#endif

std::vector<NearestTwo> nearest_two(const cv::Mat& query, const cv::Mat& train) {
  std::vector<NearestTwo> out(static_cast<std::size_t>(query.rows));
  if (query.cols != 32 || train.cols != 32 || query.type() != CV_8U || train.type() != CV_8U) return out;
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
  if (__builtin_cpu_supports("popcnt")) {
    nearest_two_popcnt(query, train, out);
    return out;
  }
#endif
  nearest_two_with(query, train, out, [](std::uint64_t x) { return std::popcount(x); });
  return out;
}

// The descriptor matches of `query` in `train` that pass Lowe's ratio test, as ground positions.
void ratio_matches(const GroundFeatures& query, const GroundFeatures& train, double ratio,
                   std::vector<cv::Point2f>& from, std::vector<cv::Point2f>& to) {
  const std::vector<NearestTwo> nearest = nearest_two(query.descriptors, train.descriptors);
  for (std::size_t i = 0; i < nearest.size(); ++i) {
    const NearestTwo& m = nearest[i];
    if (m.best < 0 || m.best_distance >= ratio * m.second_distance) continue;
    from.push_back(query.points[i]);
    to.push_back(train.points[static_cast<std::size_t>(m.best)]);
  }
}

struct RigidFit {
  std::vector<std::size_t> inliers;
  double yaw = 0;
  Eigen::Vector2d t = Eigen::Vector2d::Zero();
};

// The rigid transform to = R(yaw) from + t that most matches agree with within max_error_m.
// RANSAC over rigid transforms, two matches a sample: the ground is metric on both sides, so the
// scale is fixed at 1. (A similarity would let a tiny scale gather chance inliers by folding the
// query's points onto one spot.) A sample whose two distances disagree cannot be rigid and costs no
// inlier count; a sample shorter than 0.3 m fixes the rotation poorly. 1000 samples find a model with 10 %
// inliers at 99.99 % confidence; the generator is seeded, so the result is deterministic. Then refit on the
// inliers (2-D Kabsch), twice, counting afresh.
RigidFit fit_rigid(const std::vector<cv::Point2f>& from, const std::vector<cv::Point2f>& to,
                   double max_error_m) {
  auto at = [](const cv::Point2f& p) { return Eigen::Vector2d(p.x, p.y); };
  auto inliers_of = [&](double yaw, const Eigen::Vector2d& t) {
    const Eigen::Rotation2Dd R(yaw);
    std::vector<std::size_t> in;
    for (std::size_t i = 0; i < from.size(); ++i) {
      if ((R * at(from[i]) + t - at(to[i])).squaredNorm() <= max_error_m * max_error_m) in.push_back(i);
    }
    return in;
  };
  RigidFit best;
  if (from.size() < 2) return best;
  std::mt19937 rng(0x5EED);
  std::uniform_int_distribution<std::size_t> pick(0, from.size() - 1);
  for (int iteration = 0; iteration < 1000; ++iteration) {
    const std::size_t a = pick(rng);
    const std::size_t b = pick(rng);
    const Eigen::Vector2d qa = at(from[a]), qb = at(from[b]), ma = at(to[a]), mb = at(to[b]);
    const double dq = (qb - qa).norm();
    if (a == b || dq < 0.3 || std::abs(dq - (mb - ma).norm()) > 2 * max_error_m) continue;
    const double yaw = std::atan2((mb - ma).y(), (mb - ma).x()) - std::atan2((qb - qa).y(), (qb - qa).x());
    const Eigen::Vector2d t = 0.5 * (ma + mb) - Eigen::Rotation2Dd(yaw) * (0.5 * (qa + qb));
    auto in = inliers_of(yaw, t);
    if (in.size() > best.inliers.size()) best = {std::move(in), yaw, t};
  }
  for (int round = 0; round < 2 && best.inliers.size() >= 2; ++round) {
    Eigen::Vector2d ca = Eigen::Vector2d::Zero(), cb = Eigen::Vector2d::Zero();
    for (std::size_t i : best.inliers) {
      ca += at(from[i]);
      cb += at(to[i]);
    }
    ca /= static_cast<double>(best.inliers.size());
    cb /= static_cast<double>(best.inliers.size());
    double sxx = 0, sxy = 0;
    for (std::size_t i : best.inliers) {
      const Eigen::Vector2d a = at(from[i]) - ca, b = at(to[i]) - cb;
      sxx += a.dot(b);
      sxy += a.x() * b.y() - a.y() * b.x();
    }
    best.yaw = std::atan2(sxy, sxx);
    best.t = cb - Eigen::Rotation2Dd(best.yaw) * ca;
    best.inliers = inliers_of(best.yaw, best.t);
  }
  return best;
}

}  // namespace

platform::Status load_options(const platform::ConfigTable& table, GroundCheckOptions& options) {
  if (auto s = table.reject_unknown({"enabled", "features", "cell_m", "near_m", "far_m", "half_width_m",
                                     "ratio", "candidates", "min_inliers", "max_error_m", "min_spread_m",
                                     "track_window_m", "track_tol_m"});
      !s) {
    return s;
  }
  for (auto status :
       {table.get("enabled", options.enabled), table.get("features", options.features),
        table.get("cell_m", options.cell_m), table.get("near_m", options.near_m),
        table.get("far_m", options.far_m), table.get("half_width_m", options.half_width_m),
        table.get("ratio", options.ratio), table.get("candidates", options.candidates),
        table.get("min_inliers", options.min_inliers), table.get("max_error_m", options.max_error_m),
        table.get("min_spread_m", options.min_spread_m), table.get("track_window_m", options.track_window_m),
        table.get("track_tol_m", options.track_tol_m)}) {
    if (!status) return status;
  }
  const double cells = (options.far_m - options.near_m) * 2 * options.half_width_m /
                       std::max(options.cell_m * options.cell_m, 1e-12);
  for (auto s :
       {platform::expect_value(table, options.features >= 50 && options.features <= 20000, "features",
                               "an integer 50..20000"),
        platform::expect_value(table, options.cell_m >= 0.005 && options.cell_m <= 0.5, "cell_m",
                               "a cell size 0.005..0.5 m"),
        platform::expect_value(table, options.near_m >= 0, "near_m", "a distance >= 0"),
        platform::expect_value(table, options.far_m > options.near_m && options.far_m <= 100, "far_m",
                               "a distance > near_m, <= 100 m"),
        platform::expect_value(table, options.half_width_m > 0 && options.half_width_m <= 50, "half_width_m",
                               "a distance 0..50 m"),
        // A bird's-eye view of more than 4 megapixels would cost more than the rest of a keyframe.
        platform::expect_value(table, cells <= 4e6, "cell_m",
                               "a cell size that keeps the view under 4 million cells"),
        platform::expect_value(table, options.ratio > 0 && options.ratio <= 1, "ratio", "a ratio in (0, 1]"),
        platform::expect_value(table, options.candidates >= 1 && options.candidates <= 50, "candidates",
                               "an integer 1..50"),
        // A 2-D rigid pose needs 2 points; fewer than 8 inliers says nothing about a place.
        platform::expect_value(table, options.min_inliers >= 8, "min_inliers", "an integer >= 8"),
        platform::expect_value(table, options.max_error_m > 0, "max_error_m", "a positive distance"),
        platform::expect_value(table, options.min_spread_m >= 0, "min_spread_m", "a distance >= 0"),
        platform::expect_value(table, options.track_window_m >= 0, "track_window_m", "a distance >= 0"),
        platform::expect_value(table, options.track_tol_m > 0, "track_tol_m", "a positive distance")}) {
    if (!s) return s;
  }
  return {};
}

std::string describe(const GroundCheckOptions& o) {
  return fmt::format(
      "ground check: enabled={} features={} cell={} m span={}..{} m x +-{} m ratio={} candidates={} "
      "min_inliers={} "
      "max_error={} m min_spread={} m track={} m +-{} m",
      o.enabled, o.features, o.cell_m, o.near_m, o.far_m, o.half_width_m, o.ratio, o.candidates,
      o.min_inliers, o.max_error_m, o.min_spread_m, o.track_window_m, o.track_tol_m);
}

std::size_t GroundFeatures::bytes() const {
  return points.capacity() * sizeof(cv::Point2f) + descriptors.total() * descriptors.elemSize();
}

GroundProjector::GroundProjector(const PinholeCamera& camera, const platform::Pose& T_vehicle_cam,
                                 int image_width, int image_height, const GroundCheckOptions& options)
    : options_(options) {
  const int rows =
      std::max(1, static_cast<int>(std::lround((options.far_m - options.near_m) / options.cell_m)));
  const int cols = std::max(1, static_cast<int>(std::lround(2 * options.half_width_m / options.cell_m)));
  map_x_.create(rows, cols, CV_32F);
  map_y_.create(rows, cols, CV_32F);
  map_x_.setTo(-1);
  map_y_.setTo(-1);
  mask_ = cv::Mat::zeros(rows, cols, CV_8U);
  origin_ = T_vehicle_cam.t.head<2>();
  const Eigen::Vector3d axis = T_vehicle_cam.q * Eigen::Vector3d::UnitZ();
  if (axis.head<2>().norm() < 1e-3 || T_vehicle_cam.t.z() <= 0) return;  // looks straight down, or no height
  forward_ = axis.head<2>().normalized();
  left_ = Eigen::Vector2d(-forward_.y(), forward_.x());

  // Every cell's centre, in camera coordinates, then through the lens model at once.
  std::vector<cv::Point3f> in_front;
  std::vector<int> cell_of;
  const Eigen::Matrix3d R_cam_vehicle = T_vehicle_cam.q.conjugate().toRotationMatrix();
  for (int r = 0; r < rows; ++r) {
    for (int c = 0; c < cols; ++c) {
      const cv::Point2f g = to_vehicle({static_cast<float>(c), static_cast<float>(r)});
      const Eigen::Vector3d p = R_cam_vehicle * (Eigen::Vector3d(g.x, g.y, 0.0) - T_vehicle_cam.t);
      if (p.z() < 0.1) continue;
      in_front.emplace_back(static_cast<float>(p.x()), static_cast<float>(p.y()), static_cast<float>(p.z()));
      cell_of.push_back(r * cols + c);
    }
  }
  if (in_front.empty()) return;
  const cv::Mat K = (cv::Mat_<double>(3, 3) << camera.fx, 0, camera.cx, 0, camera.fy, camera.cy, 0, 0, 1);
  std::vector<cv::Point2f> pixels;
  cv::projectPoints(in_front, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), K, camera.distortion, pixels);
  cv::Mat valid = cv::Mat::zeros(rows, cols, CV_8U);
  for (std::size_t i = 0; i < pixels.size(); ++i) {
    const cv::Point2f px = pixels[i];
    if (px.x < 0 || px.y < 0 || px.x > static_cast<float>(image_width - 1) ||
        px.y > static_cast<float>(image_height - 1)) {
      continue;
    }
    const int r = cell_of[i] / cols;
    const int c = cell_of[i] % cols;
    map_x_.at<float>(r, c) = px.x;
    map_y_.at<float>(r, c) = px.y;
    valid.at<std::uint8_t>(r, c) = 255;
  }
  // A feature's 31-cell patch, at the coarsest of three pyramid levels 1.44 cells per cell, must lie
  // inside the view: the edge of the view is the strongest corner there is, and the same in every view.
  cv::erode(valid, mask_, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(49, 49)));
  visible_cells_ = cv::countNonZero(mask_);
}

cv::Point2f GroundProjector::to_vehicle(cv::Point2f pixel) const {
  const double along = options_.far_m - (pixel.y + 0.5) * options_.cell_m;
  const double lateral = options_.half_width_m - (pixel.x + 0.5) * options_.cell_m;
  const Eigen::Vector2d g = origin_ + along * forward_ + lateral * left_;
  return {static_cast<float>(g.x()), static_cast<float>(g.y())};
}

cv::Mat GroundProjector::bird_view(const cv::Mat& image) const {
  cv::Mat gray;
  if (image.channels() == 1) {
    gray = image;
  } else {
    cv::cvtColor(image, gray, cv::COLOR_BGR2GRAY);
  }
  cv::Mat out;
  cv::remap(gray, out, map_x_, map_y_, cv::INTER_LINEAR, cv::BORDER_CONSTANT, cv::Scalar(0));
  return out;
}

GroundFeatures GroundProjector::extract(const cv::Mat& image) const {
  GroundFeatures out;
  if (visible_cells_ == 0) return out;
  // Three levels cover the foreshortening between a patch seen 3 m and 10 m away; a low FAST
  // threshold finds corners in gravel, whose contrast is low.
  auto orb = cv::ORB::create(options_.features, 1.2F, 3, 31, 0, 2, cv::ORB::HARRIS_SCORE, 31, 7);
  std::vector<cv::KeyPoint> keypoints;
  orb->detectAndCompute(bird_view(image), mask_, keypoints, out.descriptors);
  out.points.reserve(keypoints.size());
  for (const auto& k : keypoints) out.points.push_back(to_vehicle(k.pt));
  return out;
}

GroundResult register_ground(const GroundFeatures& query, const GroundFeatures& match,
                             const GroundCheckOptions& options) {
  GroundResult result;
  if (query.points.size() < 2 || match.points.size() < 2) {
    result.reason = "no road-surface features to match";
    return result;
  }
  std::vector<cv::Point2f> from;
  std::vector<cv::Point2f> to;
  ratio_matches(query, match, options.ratio, from, to);
  result.matches = static_cast<int>(from.size());
  if (result.matches < options.min_inliers) {
    result.reason = fmt::format("{} road-surface matches, fewer than min_inliers {}", result.matches,
                                options.min_inliers);
    return result;
  }
  const RigidFit fit = fit_rigid(from, to, options.max_error_m);
  const std::vector<std::size_t>& inliers = fit.inliers;
  const double yaw = fit.yaw;
  const Eigen::Vector2d& t = fit.t;
  result.inliers = static_cast<int>(inliers.size());
  if (result.inliers < options.min_inliers) {
    result.reason = fmt::format("{} road-surface inliers of {} matches, fewer than min_inliers {}",
                                result.inliers, result.matches, options.min_inliers);
    return result;
  }
  // Inliers bunched in one spot (a single stone, a sign's foot) fix the rotation poorly and are the
  // typical accidental match; a stretch of road spreads them over metres.
  Eigen::Vector2d centre = Eigen::Vector2d::Zero();
  for (std::size_t i : inliers) centre += Eigen::Vector2d(from[i].x, from[i].y);
  centre /= static_cast<double>(inliers.size());
  double spread = 0;
  for (std::size_t i : inliers) spread += (Eigen::Vector2d(from[i].x, from[i].y) - centre).squaredNorm();
  spread = std::sqrt(spread / static_cast<double>(inliers.size()));
  if (spread < options.min_spread_m) {
    result.reason =
        fmt::format("{} road-surface inliers within {:.2f} m of each other, less than min_spread_m {}",
                    result.inliers, spread, options.min_spread_m);
    return result;
  }
  result.verified = true;
  result.yaw_rad = yaw;
  result.T_match_query_vehicle.t = Eigen::Vector3d(t.x(), t.y(), 0.0);
  result.T_match_query_vehicle.q = Eigen::Quaterniond(Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()));
  return result;
}

}  // namespace retrace::pipeline
