#include "pipeline/verification.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>

#include <fmt/format.h>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>

#include "platform/config_check.h"

namespace retrace::pipeline {
namespace {

cv::Mat gray(const cv::Mat& image) {
  if (image.channels() == 1) return image;
  cv::Mat out;
  cv::cvtColor(image, out, cv::COLOR_BGR2GRAY);
  return out;
}

cv::Mat camera_matrix(const PinholeCamera& c) {
  return (cv::Mat_<double>(3, 3) << c.fx, 0, c.cx, 0, c.fy, c.cy, 0, 0, 1);
}

void detect(const cv::Mat& image, int features, std::vector<cv::KeyPoint>& keypoints, cv::Mat& descriptors) {
  // Four levels (scale 1.2 each, up to 1.7x) cover the scale change of a same-direction revisit;
  // the coarser ones place a keypoint only to a few pixels, which PnP and stereo depth pay for.
  auto orb = cv::ORB::create(features, 1.2F, 4);
  orb->detectAndCompute(gray(image), cv::noArray(), keypoints, descriptors);
}

// The disparity of a stereo match to a fraction of a pixel, as ORB-SLAM refines it: the sum of
// absolute differences of a patch around the left feature, slid along the right image's row around
// the descriptor match, and a parabola through the minimum and its neighbours. A keypoint of a
// coarse pyramid level is only placed to a few pixels, which at 20 px of disparity is metres of
// depth; the patch is compared at full resolution.
double refine_disparity(const cv::Mat& left, const cv::Mat& right, cv::Point2f p, double disparity) {
  constexpr int kHalf = 5;
  constexpr int kSearch = 4;
  const int u = static_cast<int>(std::lround(p.x));
  const int v = static_cast<int>(std::lround(p.y));
  const int d0 = static_cast<int>(std::lround(disparity));
  if (v - kHalf < 0 || v + kHalf >= left.rows || u - kHalf < 0 || u + kHalf >= left.cols) return disparity;
  const cv::Mat patch = left(cv::Rect(u - kHalf, v - kHalf, 2 * kHalf + 1, 2 * kHalf + 1));
  std::array<double, 2 * kSearch + 1> sad{};
  int best = -1;
  for (int k = -kSearch; k <= kSearch; ++k) {
    const int x = u - d0 + k;  // the right patch's centre
    if (x - kHalf < 0 || x + kHalf >= right.cols) return disparity;
    sad[static_cast<std::size_t>(k + kSearch)] =
        cv::norm(patch, right(cv::Rect(x - kHalf, v - kHalf, 2 * kHalf + 1, 2 * kHalf + 1)), cv::NORM_L1);
    if (best < 0 || sad[static_cast<std::size_t>(k + kSearch)] < sad[static_cast<std::size_t>(best)]) {
      best = k + kSearch;
    }
  }
  // A minimum at the end of the search is no minimum: keep the descriptor's disparity.
  if (best == 0 || best == 2 * kSearch) return disparity;
  const double a = sad[static_cast<std::size_t>(best - 1)];
  const double b = sad[static_cast<std::size_t>(best)];
  const double c = sad[static_cast<std::size_t>(best + 1)];
  const double denominator = a - 2 * b + c;
  const double offset = denominator > 0 ? 0.5 * (a - c) / denominator : 0.0;
  // The right x is u - d; a shift k of the right patch is a disparity of d0 - k.
  return d0 - (best - kSearch + std::clamp(offset, -0.5, 0.5));
}

}  // namespace

platform::Status load_options(const platform::ConfigTable& table, PosePriorOptions& o) {
  if (auto s = table.reject_unknown({"enabled", "abs_m", "rel", "yaw_abs_deg", "yaw_rel_deg_per_m",
                                     "max_radius_m", "opposite_candidates", "same_candidates",
                                     "opposite_ahead_m", "relaxed_min_inliers", "relaxed_max_radius_m"});
      !s) {
    return s;
  }
  for (auto status :
       {table.get("enabled", o.enabled), table.get("abs_m", o.abs_m), table.get("rel", o.rel),
        table.get("yaw_abs_deg", o.yaw_abs_deg), table.get("yaw_rel_deg_per_m", o.yaw_rel_deg_per_m),
        table.get("max_radius_m", o.max_radius_m), table.get("opposite_candidates", o.opposite_candidates),
        table.get("same_candidates", o.same_candidates), table.get("opposite_ahead_m", o.opposite_ahead_m),
        table.get("relaxed_min_inliers", o.relaxed_min_inliers),
        table.get("relaxed_max_radius_m", o.relaxed_max_radius_m)}) {
    if (!status) return status;
  }
  for (auto s :
       {platform::expect_value(table, o.abs_m >= 0 && o.abs_m <= 50, "abs_m", "a distance 0..50 m"),
        platform::expect_value(table, o.rel >= 0 && o.rel <= 1, "rel", "a share of the travel 0..1"),
        platform::expect_value(table, o.yaw_abs_deg >= 0 && o.yaw_abs_deg <= 90, "yaw_abs_deg",
                               "an angle 0..90 deg"),
        platform::expect_value(table, o.yaw_rel_deg_per_m >= 0 && o.yaw_rel_deg_per_m <= 10,
                               "yaw_rel_deg_per_m", "0..10 deg a metre"),
        platform::expect_value(table, o.max_radius_m > 0 && o.max_radius_m <= 500, "max_radius_m",
                               "a distance 0..500 m"),
        platform::expect_value(table, o.opposite_candidates >= 0 && o.opposite_candidates <= 20,
                               "opposite_candidates", "an integer 0..20"),
        platform::expect_value(table, o.same_candidates >= 0 && o.same_candidates <= 20, "same_candidates",
                               "an integer 0..20"),
        platform::expect_value(table, o.opposite_ahead_m >= 0 && o.opposite_ahead_m <= 50, "opposite_ahead_m",
                               "a distance 0..50 m"),
        platform::expect_value(table, o.relaxed_min_inliers >= 6, "relaxed_min_inliers", "an integer >= 6"),
        platform::expect_value(table, o.relaxed_max_radius_m >= 0 && o.relaxed_max_radius_m <= 20,
                               "relaxed_max_radius_m", "a distance 0..20 m")}) {
    if (!s) return s;
  }
  return {};
}

std::string describe(const PosePriorOptions& o) {
  if (!o.enabled) return "pose prior off";
  return fmt::format(
      "pose prior: {} m + {} x travel, {} deg + {} deg/m, up to {} m; {} opposite-facing keyframes ({} m "
      "ahead), "
      "{} same-facing (PnP with {} inliers inside a window up to {} m)",
      o.abs_m, o.rel, o.yaw_abs_deg, o.yaw_rel_deg_per_m, o.max_radius_m, o.opposite_candidates,
      o.opposite_ahead_m, o.same_candidates, o.relaxed_min_inliers, o.relaxed_max_radius_m);
}

platform::Status load_options(const platform::ConfigTable& table, VerificationOptions& options) {
  if (auto s = table.reject_unknown({"enabled",
                                     "features",
                                     "candidates",
                                     "min_inliers",
                                     "max_reprojection_px",
                                     "ratio",
                                     "max_hamming",
                                     "stereo_max_row_px",
                                     "min_depth_m",
                                     "max_depth_m",
                                     "sequence_min_m",
                                     "sequence_max_gap_m",
                                     "sequence_min_matches",
                                     "sequence_tol_abs_m",
                                     "sequence_tol_rel",
                                     "opposite",
                                     "consistency_window_m",
                                     "consistency_yaw_deg",
                                     "odometry_window_m",
                                     "odometry_tol_abs_m",
                                     "odometry_tol_rel",
                                     "ground",
                                     "prior",
                                     "structure",
                                     "evidence"});
      !s) {
    return s;
  }
  for (auto status : {table.get("enabled", options.enabled),
                      table.get("features", options.features),
                      table.get("candidates", options.candidates),
                      table.get("min_inliers", options.min_inliers),
                      table.get("max_reprojection_px", options.max_reprojection_px),
                      table.get("ratio", options.ratio),
                      table.get("max_hamming", options.max_hamming),
                      table.get("stereo_max_row_px", options.stereo_max_row_px),
                      table.get("min_depth_m", options.min_depth_m),
                      table.get("max_depth_m", options.max_depth_m),
                      table.get("sequence_min_m", options.sequence_min_m),
                      table.get("sequence_max_gap_m", options.sequence_max_gap_m),
                      table.get("sequence_min_matches", options.sequence_min_matches),
                      table.get("sequence_tol_abs_m", options.sequence_tol_abs_m),
                      table.get("sequence_tol_rel", options.sequence_tol_rel),
                      table.get("consistency_window_m", options.consistency_window_m),
                      table.get("consistency_yaw_deg", options.consistency_yaw_deg),
                      table.get("odometry_window_m", options.odometry_window_m),
                      table.get("odometry_tol_abs_m", options.odometry_tol_abs_m),
                      table.get("odometry_tol_rel", options.odometry_tol_rel)}) {
    if (!status) return status;
  }
  std::string opposite = options.accept_opposite ? "accept" : "reject";
  if (auto status = table.get("opposite", opposite); !status) return status;
  if (opposite != "accept" && opposite != "reject") {
    return platform::make_error("{}: key '{}': expected \"accept\" or \"reject\", got \"{}\"",
                                table.where("opposite"), table.path("opposite"), opposite);
  }
  options.accept_opposite = opposite == "accept";
  // The sub-tables, each with its own loader: [verification.ground], .prior, .structure, .evidence.
  auto load_table = [&](std::string_view key, auto& sub) -> platform::Status {
    if (!table.contains(key)) return {};
    auto t = table.table(key);
    if (!t.ok()) return t.error();
    return load_options(*t, sub);
  };
  for (auto s : {load_table("ground", options.ground), load_table("prior", options.prior),
                 load_table("structure", options.structure), load_table("evidence", options.evidence)}) {
    if (!s) return s;
  }
  for (auto s :
       {platform::expect_value(table, options.features >= 50 && options.features <= 20000, "features",
                               "an integer 50..20000"),
        platform::expect_value(table, options.candidates >= 1 && options.candidates <= 50, "candidates",
                               "an integer 1..50"),
        // PnP needs 4 points; fewer than 6 inliers says nothing about a place.
        platform::expect_value(table, options.min_inliers >= 6, "min_inliers", "an integer >= 6"),
        platform::expect_value(table, options.max_reprojection_px > 0, "max_reprojection_px",
                               "a positive pixel distance"),
        platform::expect_value(table, options.ratio > 0 && options.ratio <= 1, "ratio", "a ratio in (0, 1]"),
        platform::expect_value(table, options.max_hamming >= 1 && options.max_hamming <= 256, "max_hamming",
                               "an integer 1..256"),
        platform::expect_value(table, options.stereo_max_row_px >= 0, "stereo_max_row_px",
                               "a pixel distance >= 0"),
        platform::expect_value(table, options.min_depth_m > 0, "min_depth_m", "a positive distance"),
        platform::expect_value(table, options.max_depth_m > options.min_depth_m, "max_depth_m",
                               "a distance > min_depth_m"),
        platform::expect_value(table, options.sequence_min_m >= 0, "sequence_min_m", "a distance >= 0"),
        platform::expect_value(table, options.sequence_max_gap_m > 0, "sequence_max_gap_m",
                               "a positive distance"),
        platform::expect_value(table, options.sequence_min_matches >= 1, "sequence_min_matches",
                               "an integer >= 1"),
        platform::expect_value(table, options.sequence_tol_abs_m >= 0, "sequence_tol_abs_m",
                               "a distance >= 0"),
        platform::expect_value(table, options.sequence_tol_rel >= 0, "sequence_tol_rel", "a ratio >= 0"),
        platform::expect_value(table, options.consistency_window_m >= 0, "consistency_window_m",
                               "a distance >= 0"),
        platform::expect_value(table, options.consistency_yaw_deg >= 0 && options.consistency_yaw_deg <= 180,
                               "consistency_yaw_deg", "an angle 0..180 degrees"),
        platform::expect_value(table, options.odometry_window_m >= 0, "odometry_window_m", "a distance >= 0"),
        platform::expect_value(table, options.odometry_tol_abs_m >= 0, "odometry_tol_abs_m",
                               "a distance >= 0"),
        platform::expect_value(table, options.odometry_tol_rel >= 0, "odometry_tol_rel", "a ratio >= 0")}) {
    if (!s) return s;
  }
  return {};
}

std::string describe(const VerificationOptions& o) {
  return fmt::format(
             "verification: enabled={} features={} candidates={} min_inliers={} max_reprojection_px={} "
             "ratio={} "
             "max_hamming={} stereo_max_row_px={} depth={}..{} m sequence_min_m={} sequence_max_gap_m={} "
             "sequence_min_matches={} sequence_tol_abs_m={} sequence_tol_rel={} opposite={} consistency={} m "
             "/ {} "
             "deg odometry={} m, {} m + {}",
             o.enabled, o.features, o.candidates, o.min_inliers, o.max_reprojection_px, o.ratio,
             o.max_hamming, o.stereo_max_row_px, o.min_depth_m, o.max_depth_m, o.sequence_min_m,
             o.sequence_max_gap_m, o.sequence_min_matches, o.sequence_tol_abs_m, o.sequence_tol_rel,
             o.accept_opposite ? "accept" : "reject", o.consistency_window_m, o.consistency_yaw_deg,
             o.odometry_window_m, o.odometry_tol_abs_m, o.odometry_tol_rel) +
         "; " + describe(o.ground) + "; " + describe(o.prior) + "; " + describe(o.structure) + "; " +
         describe(o.evidence);
}

std::size_t KeyframeGeometry::bytes() const {
  return pixels.capacity() * sizeof(cv::Point2f) + points.capacity() * sizeof(cv::Point3f) +
         descriptors.total() * descriptors.elemSize() + ground.bytes() + structure.bytes();
}

namespace {
constexpr char kGeometryMagic[4] = {'R', 'G', 'E', 'O'};
constexpr std::uint32_t kGeometryMagicWord = 0x4F454752;  // "RGEO" little-endian
constexpr std::uint32_t kGeometryVersion = 3;  // 1: without the road-surface features, 2: without structure
constexpr std::size_t kGeometryHeader = 12;
constexpr std::size_t kDescriptorBytes = 32;
constexpr std::size_t kFeatureBytes = 5 * sizeof(float) + kDescriptorBytes;
constexpr std::size_t kGroundFeatureBytes = 2 * sizeof(float) + kDescriptorBytes;
constexpr std::size_t kLandmarkBytes = 3 * sizeof(float);

void put_u32(std::vector<std::uint8_t>& out, std::uint32_t v) {
  for (int i = 0; i < 4; ++i) out.push_back(static_cast<std::uint8_t>(v >> (8 * i)));
}
std::uint32_t get_u32(const std::uint8_t* p) {
  return static_cast<std::uint32_t>(p[0]) | static_cast<std::uint32_t>(p[1]) << 8 |
         static_cast<std::uint32_t>(p[2]) << 16 | static_cast<std::uint32_t>(p[3]) << 24;
}
void put_float(std::vector<std::uint8_t>& out, float f) {
  std::uint32_t v = 0;
  std::memcpy(&v, &f, sizeof v);
  put_u32(out, v);
}
float get_float(const std::uint8_t* p) {
  const std::uint32_t v = get_u32(p);
  float f = 0;
  std::memcpy(&f, &v, sizeof f);
  return f;
}
}  // namespace

std::vector<std::uint8_t> serialise(const KeyframeGeometry& g) {
  std::vector<std::uint8_t> out;
  if (g.empty()) return out;
  out.reserve(kGeometryHeader + g.pixels.size() * kFeatureBytes + 4 +
              g.ground.points.size() * kGroundFeatureBytes + 4 +
              g.structure.landmarks.size() * kLandmarkBytes);
  put_u32(out, kGeometryMagicWord);
  put_u32(out, kGeometryVersion);
  put_u32(out, static_cast<std::uint32_t>(g.pixels.size()));
  for (std::size_t i = 0; i < g.pixels.size(); ++i) {
    for (float f : {g.pixels[i].x, g.pixels[i].y, g.points[i].x, g.points[i].y, g.points[i].z})
      put_float(out, f);
    const std::uint8_t* d = g.descriptors.ptr<std::uint8_t>(static_cast<int>(i));
    for (std::size_t k = 0; k < kDescriptorBytes; ++k) out.push_back(d[k]);
  }
  put_u32(out, static_cast<std::uint32_t>(g.ground.points.size()));
  for (std::size_t i = 0; i < g.ground.points.size(); ++i) {
    put_float(out, g.ground.points[i].x);
    put_float(out, g.ground.points[i].y);
    const std::uint8_t* d = g.ground.descriptors.ptr<std::uint8_t>(static_cast<int>(i));
    for (std::size_t k = 0; k < kDescriptorBytes; ++k) out.push_back(d[k]);
  }
  put_u32(out, static_cast<std::uint32_t>(g.structure.landmarks.size()));
  for (const Landmark& l : g.structure.landmarks) {
    for (float f : {l.x, l.y, l.weight}) put_float(out, f);
  }
  return out;
}

platform::Result<KeyframeGeometry> parse_geometry(std::span<const std::uint8_t> bytes) {
  KeyframeGeometry g;
  if (bytes.empty()) return g;  // a keyframe stored without geometry
  if (bytes.size() < kGeometryHeader || std::memcmp(bytes.data(), kGeometryMagic, 4) != 0) {
    return platform::make_error("keyframe geometry: expected the 'RGEO' header, got {} bytes without it",
                                bytes.size());
  }
  const std::uint32_t version = get_u32(bytes.data() + 4);
  if (version < 1 || version > kGeometryVersion) {
    return platform::make_error("keyframe geometry: version {} is not supported (expected 1 to {})", version,
                                kGeometryVersion);
  }
  const std::uint64_t count = get_u32(bytes.data() + 8);
  const std::uint64_t features_end = kGeometryHeader + count * kFeatureBytes;
  std::uint64_t ground_count = 0;
  std::uint64_t landmark_count = 0;
  if (version == 1) {
    if (bytes.size() != features_end) {
      return platform::make_error("keyframe geometry: {} features need {} bytes, the blob has {}", count,
                                  features_end, bytes.size());
    }
  } else {
    if (bytes.size() < features_end + 4) {
      return platform::make_error(
          "keyframe geometry: {} features and the road-surface count need {} bytes, the blob has {}", count,
          features_end + 4, bytes.size());
    }
    ground_count = get_u32(bytes.data() + features_end);
    const std::uint64_t ground_end = features_end + 4 + ground_count * kGroundFeatureBytes;
    if (version == 2 && bytes.size() != ground_end) {
      return platform::make_error(
          "keyframe geometry: {} features and {} road-surface features need {} bytes, the blob has {}", count,
          ground_count, ground_end, bytes.size());
    }
    if (version >= 3) {
      if (bytes.size() < ground_end + 4) {
        return platform::make_error(
            "keyframe geometry: {} features, {} road-surface features and the structure count need {} bytes, "
            "the blob has {}",
            count, ground_count, ground_end + 4, bytes.size());
      }
      landmark_count = get_u32(bytes.data() + ground_end);
      const std::uint64_t expected = ground_end + 4 + landmark_count * kLandmarkBytes;
      if (bytes.size() != expected) {
        return platform::make_error(
            "keyframe geometry: {} features, {} road-surface features and {} structure landmarks need {} "
            "bytes, "
            "the blob has {}",
            count, ground_count, landmark_count, expected, bytes.size());
      }
    }
  }
  g.pixels.reserve(count);
  g.points.reserve(count);
  g.descriptors.create(static_cast<int>(count), static_cast<int>(kDescriptorBytes), CV_8U);
  const std::uint8_t* p = bytes.data() + kGeometryHeader;
  for (std::uint64_t i = 0; i < count; ++i, p += kFeatureBytes) {
    float v[5];
    for (int k = 0; k < 5; ++k) {
      v[k] = get_float(p + 4 * k);
      if (!std::isfinite(v[k]))
        return platform::make_error("keyframe geometry: feature {}: a value is not finite", i);
    }
    if (v[4] < 0) return platform::make_error("keyframe geometry: feature {}: negative depth {}", i, v[4]);
    g.pixels.emplace_back(v[0], v[1]);
    g.points.emplace_back(v[2], v[3], v[4]);
    if (v[4] > 0) ++g.with_depth;
    std::memcpy(g.descriptors.ptr<std::uint8_t>(static_cast<int>(i)), p + 20, kDescriptorBytes);
  }
  if (version == 1) return g;
  p += 4;
  g.ground.points.reserve(ground_count);
  if (ground_count > 0)
    g.ground.descriptors.create(static_cast<int>(ground_count), static_cast<int>(kDescriptorBytes), CV_8U);
  for (std::uint64_t i = 0; i < ground_count; ++i, p += kGroundFeatureBytes) {
    const float x = get_float(p);
    const float y = get_float(p + 4);
    if (!std::isfinite(x) || !std::isfinite(y)) {
      return platform::make_error("keyframe geometry: road-surface feature {}: a value is not finite", i);
    }
    g.ground.points.emplace_back(x, y);
    std::memcpy(g.ground.descriptors.ptr<std::uint8_t>(static_cast<int>(i)), p + 8, kDescriptorBytes);
  }
  if (version == 2) return g;
  p += 4;
  g.structure.landmarks.reserve(landmark_count);
  for (std::uint64_t i = 0; i < landmark_count; ++i, p += kLandmarkBytes) {
    const Landmark l{get_float(p), get_float(p + 4), get_float(p + 8)};
    if (!std::isfinite(l.x) || !std::isfinite(l.y) || !std::isfinite(l.weight) || l.weight < 0) {
      return platform::make_error(
          "keyframe geometry: structure landmark {}: a value is not finite or the weight "
          "is negative",
          i);
    }
    g.structure.landmarks.push_back(l);
  }
  return g;
}

KeyframeGeometry extract_geometry(const cv::Mat& left, const cv::Mat& right, const StereoGeometry& rig,
                                  const VerificationOptions& options) {
  KeyframeGeometry out;
  std::vector<cv::KeyPoint> keypoints;
  detect(left, options.features, keypoints, out.descriptors);
  out.pixels.reserve(keypoints.size());
  for (const auto& k : keypoints) out.pixels.push_back(k.pt);
  out.points.assign(out.pixels.size(), cv::Point3f(0, 0, 0));
  if (right.empty() || rig.baseline_m <= 0 || keypoints.empty()) return out;

  // Depth by matching each left feature to the right features on its row (rectified pair), as
  // ORB-SLAM's stereo initialisation does: the best Hamming match among those with a plausible
  // disparity, accepted only if clearly better than the second best.
  std::vector<cv::KeyPoint> right_keypoints;
  cv::Mat right_descriptors;
  detect(right, options.features, right_keypoints, right_descriptors);
  if (right_keypoints.empty()) return out;
  const double fb = rig.left.fx * rig.baseline_m;
  const double min_disparity = fb / options.max_depth_m;
  const double max_disparity = fb / options.min_depth_m;
  // Right features by row, so each left feature looks at a few rows only.
  const int rows = std::max(left.rows, right.rows);
  std::vector<std::vector<int>> by_row(static_cast<std::size_t>(rows) + 1);
  for (int j = 0; j < static_cast<int>(right_keypoints.size()); ++j) {
    const int row = std::clamp(static_cast<int>(std::lround(right_keypoints[j].pt.y)), 0, rows);
    by_row[static_cast<std::size_t>(row)].push_back(j);
  }
  const int reach = static_cast<int>(std::ceil(options.stereo_max_row_px));
  std::vector<int> best_right(keypoints.size(), -1);
  std::vector<int> best_distance_of(keypoints.size(), 256);
  for (std::size_t i = 0; i < keypoints.size(); ++i) {
    const cv::Point2f p = keypoints[i].pt;
    const int row = static_cast<int>(std::lround(p.y));
    int best = -1, best_distance = 256, second_distance = 256;
    for (int r = std::max(0, row - reach); r <= std::min(rows, row + reach); ++r) {
      for (int j : by_row[static_cast<std::size_t>(r)]) {
        const cv::Point2f q = right_keypoints[static_cast<std::size_t>(j)].pt;
        const double disparity = p.x - q.x;
        if (std::abs(p.y - q.y) > options.stereo_max_row_px || disparity < min_disparity ||
            disparity > max_disparity) {
          continue;
        }
        const int d = static_cast<int>(
            cv::norm(out.descriptors.row(static_cast<int>(i)), right_descriptors.row(j), cv::NORM_HAMMING));
        if (d < best_distance) {
          second_distance = best_distance;
          best_distance = d;
          best = j;
        } else if (d < second_distance) {
          second_distance = d;
        }
      }
    }
    if (best < 0 || best_distance > options.max_hamming || best_distance >= options.ratio * second_distance) {
      continue;
    }
    best_right[i] = best;
    best_distance_of[i] = best_distance;
  }
  // Mutual best: a right feature claimed by several left ones (repeated texture along a row) keeps
  // only its closest, so a repeated pattern cannot give two depths to one place.
  std::vector<int> owner(right_keypoints.size(), -1);
  for (std::size_t i = 0; i < keypoints.size(); ++i) {
    const int j = best_right[i];
    if (j < 0) continue;
    int& o = owner[static_cast<std::size_t>(j)];
    if (o < 0 || best_distance_of[i] < best_distance_of[static_cast<std::size_t>(o)]) o = static_cast<int>(i);
  }
  const cv::Mat left_gray = gray(left);
  const cv::Mat right_gray = gray(right);
  for (std::size_t i = 0; i < keypoints.size(); ++i) {
    const int j = best_right[i];
    if (j < 0 || owner[static_cast<std::size_t>(j)] != static_cast<int>(i)) continue;
    const cv::Point2f p = keypoints[i].pt;
    const double disparity =
        refine_disparity(left_gray, right_gray, p, p.x - right_keypoints[static_cast<std::size_t>(j)].pt.x);
    if (disparity < min_disparity || disparity > max_disparity) continue;
    const double z = fb / disparity;
    out.points[i] =
        cv::Point3f(static_cast<float>((p.x - rig.left.cx) * z / rig.left.fx),
                    static_cast<float>((p.y - rig.left.cy) * z / rig.left.fy), static_cast<float>(z));
    ++out.with_depth;
  }
  return out;
}

VerificationResult verify_pnp(const KeyframeGeometry& query, const KeyframeGeometry& match,
                              const PinholeCamera& camera, const VerificationOptions& options) {
  VerificationResult result;
  if (match.with_depth < options.min_inliers) {
    result.reason =
        fmt::format("the matched keyframe has {} features with stereo depth, fewer than min_inliers {}",
                    match.with_depth, options.min_inliers);
    return result;
  }
  if (query.empty()) {
    result.reason = "the query has no features";
    return result;
  }
  // Only the match's features with depth take part: they are what PnP can use.
  cv::Mat descriptors;
  std::vector<int> index;
  index.reserve(static_cast<std::size_t>(match.with_depth));
  for (int i = 0; i < static_cast<int>(match.points.size()); ++i) {
    if (match.points[static_cast<std::size_t>(i)].z <= 0) continue;
    descriptors.push_back(match.descriptors.row(i));
    index.push_back(i);
  }
  cv::BFMatcher matcher(cv::NORM_HAMMING);
  std::vector<std::vector<cv::DMatch>> knn;
  matcher.knnMatch(query.descriptors, descriptors, knn, 2);
  std::vector<cv::Point3f> object;
  std::vector<cv::Point2f> image;
  for (const auto& pair : knn) {
    if (pair.empty() || pair[0].distance > static_cast<float>(options.max_hamming)) continue;
    if (pair.size() > 1 && pair[0].distance >= static_cast<float>(options.ratio) * pair[1].distance) continue;
    object.push_back(
        match.points[static_cast<std::size_t>(index[static_cast<std::size_t>(pair[0].trainIdx)])]);
    image.push_back(query.pixels[static_cast<std::size_t>(pair[0].queryIdx)]);
  }
  result.matches = static_cast<int>(object.size());
  if (result.matches < options.min_inliers) {
    result.reason =
        fmt::format("{} feature matches, fewer than min_inliers {}", result.matches, options.min_inliers);
    return result;
  }
  const cv::Mat K = camera_matrix(camera);
  const cv::Mat distortion(camera.distortion, true);
  cv::Mat rvec, tvec;
  std::vector<int> inliers;
  const bool solved =
      cv::solvePnPRansac(object, image, K, distortion, rvec, tvec, false, 100,
                         static_cast<float>(options.max_reprojection_px), 0.99, inliers, cv::SOLVEPNP_AP3P);
  result.inliers = static_cast<int>(inliers.size());
  if (!solved || result.inliers < options.min_inliers) {
    result.reason = fmt::format("{} PnP inliers of {} matches, fewer than min_inliers {}", result.inliers,
                                result.matches, options.min_inliers);
    return result;
  }
  // Refine on the inliers (Levenberg-Marquardt on the reprojection error), then count again with
  // the refined pose: the published pose is the refined one.
  std::vector<cv::Point3f> object_in;
  std::vector<cv::Point2f> image_in;
  for (int i : inliers) {
    object_in.push_back(object[static_cast<std::size_t>(i)]);
    image_in.push_back(image[static_cast<std::size_t>(i)]);
  }
  cv::solvePnPRefineLM(object_in, image_in, K, distortion, rvec, tvec);
  std::vector<cv::Point2f> projected;
  cv::projectPoints(object, rvec, tvec, K, distortion, projected);
  int refined = 0;
  for (std::size_t i = 0; i < projected.size(); ++i) {
    if (cv::norm(projected[i] - image[i]) <= options.max_reprojection_px) ++refined;
  }
  result.inliers = refined;
  if (refined < options.min_inliers) {
    result.reason =
        fmt::format("{} inliers after refinement, fewer than min_inliers {}", refined, options.min_inliers);
    return result;
  }
  // solvePnP gives p_query = R p_match + t: T_query_match.
  cv::Mat R;
  cv::Rodrigues(rvec, R);
  Eigen::Matrix3d rotation;
  Eigen::Vector3d translation;
  cv::cv2eigen(R, rotation);
  cv::cv2eigen(tvec, translation);
  platform::Pose T_query_match;
  T_query_match.q = Eigen::Quaterniond(rotation).normalized();
  T_query_match.t = translation;
  result.T_match_query = T_query_match.inverse();
  result.verified = true;
  return result;
}

RecedingSequence::RecedingSequence(const VerificationOptions& options) : options_(options) {}

void RecedingSequence::remember(const Candidate& candidate) {
  history_.push_back(candidate);
  // A run longer than a few times sequence_min_m adds nothing; keep the history bounded.
  const double keep_m = 4 * std::max(options_.sequence_min_m, options_.sequence_max_gap_m) + 10.0;
  std::erase_if(history_, [&](const Candidate& c) { return candidate.query_s - c.query_s > keep_m; });
}

RecedingSequence::Run RecedingSequence::run_through(const Candidate& candidate) const {
  // Opposite passes: s(match) + s(query) is constant along the run, within the tolerance.
  std::vector<const Candidate*> members;
  for (const Candidate& c : history_) {
    if (c.match_session != candidate.match_session || c.query == candidate.query) continue;
    const double dq = std::abs(candidate.query_s - c.query_s);
    const double expected_match_s = candidate.match_s + (candidate.query_s - c.query_s);
    if (std::abs(c.match_s - expected_match_s) <=
        options_.sequence_tol_abs_m + options_.sequence_tol_rel * dq) {
      members.push_back(&c);
    }
  }
  members.push_back(&candidate);
  std::sort(members.begin(), members.end(),
            [](const Candidate* a, const Candidate* b) { return a->query_s < b->query_s; });
  const auto self = std::find(members.begin(), members.end(), &candidate);
  auto first = self;
  while (first != members.begin() &&
         (*first)->query_s - (*(first - 1))->query_s <= options_.sequence_max_gap_m) {
    --first;
  }
  auto last = self;
  while (last + 1 != members.end() &&
         (*(last + 1))->query_s - (*last)->query_s <= options_.sequence_max_gap_m) {
    ++last;
  }
  std::vector<std::uint64_t> matched;
  for (auto it = first; it != last + 1; ++it) matched.push_back((*it)->match);
  std::sort(matched.begin(), matched.end());
  const auto distinct = std::unique(matched.begin(), matched.end()) - matched.begin();
  return {(*last)->query_s - (*first)->query_s, static_cast<int>(last - first) + 1,
          static_cast<int>(distinct)};
}

bool RecedingSequence::sufficient(const Run& run) const {
  return run.length_m >= options_.sequence_min_m && run.matches >= options_.sequence_min_matches &&
         run.distinct >= options_.sequence_min_matches;
}

}  // namespace retrace::pipeline
