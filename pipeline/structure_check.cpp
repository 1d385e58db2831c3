#include "pipeline/structure_check.h"

#include <algorithm>
#include <cmath>
#include <cstdint>

#include <fmt/format.h>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "pipeline/verification.h"
#include "platform/config_check.h"

namespace retrace::pipeline {
namespace {

constexpr double kDeg = M_PI / 180.0;
// Two hypotheses are distinct when they differ by this much: farther apart than a stem's landmark
// and its neighbour's, so a second hypothesis is another place, not the best one again.
constexpr double kDistinctM = 2.0;
constexpr double kDistinctYawRad = 10.0 * kDeg;

double wrap(double a) { return std::remainder(a, 2 * M_PI); }

// A bird's-eye grid of the vehicle frame: cell (row, col) covers x in [x0 + col*cell, ...) and
// y in [y0 + row*cell, ...). `weight` is the raw evidence of the points in a cell and `wx`, `wy`
// its weighted position sums, so a landmark sits at its points' centroid, not at a cell centre;
// `wxx`, `wxy`, `wyy` their second moments (about the grid's origin, so float keeps millimetres).
struct Grid {
  double x0 = 0, y0 = 0, cell = 1;
  cv::Mat weight, wx, wy, wxx, wxy, wyy;  // CV_32F

  Grid(double min_x, double min_y, double max_x, double max_y, double cell_m)
      : x0(min_x), y0(min_y), cell(cell_m) {
    const int cols = std::max(1, static_cast<int>(std::ceil((max_x - min_x) / cell_m)));
    const int rows = std::max(1, static_cast<int>(std::ceil((max_y - min_y) / cell_m)));
    for (cv::Mat* m : {&weight, &wx, &wy, &wxx, &wxy, &wyy}) *m = cv::Mat::zeros(rows, cols, CV_32F);
  }
  // False outside the grid.
  bool index(double x, double y, int& row, int& col) const {
    col = static_cast<int>(std::floor((x - x0) / cell));
    row = static_cast<int>(std::floor((y - y0) / cell));
    return col >= 0 && row >= 0 && col < weight.cols && row < weight.rows;
  }
  void add(double x, double y, float w) {
    int r = 0, c = 0;
    if (!index(x, y, r, c)) return;
    const auto dx = static_cast<float>(x - x0), dy = static_cast<float>(y - y0);
    weight.at<float>(r, c) += w;
    wx.at<float>(r, c) += w * dx;
    wy.at<float>(r, c) += w * dy;
    wxx.at<float>(r, c) += w * dx * dx;
    wxy.at<float>(r, c) += w * dx * dy;
    wyy.at<float>(r, c) += w * dy * dy;
  }
};

// Where the points of a grid were seen from, for placing a landmark at its stem's axis instead of
// on the surface the camera saw (see peaks()).
struct Viewpoint {
  Eigen::Vector2d foot = Eigen::Vector2d::Zero();  // the camera, vehicle frame
};

// The landmarks of a grid: local maxima of `evidence` (CV_32F, the grid's shape) of at least
// `min_evidence`, strongest first, none within landmark_radius_m of a stronger one, at most
// max_landmarks. Each sits at the centroid of the grid's raw weight within landmark_radius_m of its
// peak (a square of cells) and weighs its peak's evidence.
//
// Seen from one viewpoint, that centroid is on the stem's near surface: from the two ends of a
// road, a stem of radius r would sit 2r apart in the two maps, a bias of decimetres in the pose.
// A cylinder's visible points, evenly spread across its width 2r, have a spread across the ray of
// r / sqrt(3) and a centroid pi r / 4 in front of its axis; so the landmark moves that far back
// along the ray, with r from the spread. (Block matching widens a foreground edge by up to half a
// block, but on the test's rendered stems of 0.1-0.3 m at 8-10 m the spread gave r to 10 %, the
// grid window cutting off as much as the widening adds.)
LandmarkSet peaks(const Grid& grid, const cv::Mat& evidence, double min_evidence,
                  const StructureOptions& options, const std::optional<Viewpoint>& view = std::nullopt) {
  LandmarkSet out;
  const int reach = std::max(1, static_cast<int>(std::lround(options.landmark_radius_m / grid.cell)));
  cv::Mat dilated;
  cv::dilate(evidence, dilated,
             cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * reach + 1, 2 * reach + 1)));
  struct Peak {
    float value;
    int row, col;
  };
  std::vector<Peak> candidates;
  for (int r = 0; r < evidence.rows; ++r) {
    const float* e = evidence.ptr<float>(r);
    const float* d = dilated.ptr<float>(r);
    for (int c = 0; c < evidence.cols; ++c) {
      if (e[c] >= min_evidence && e[c] >= d[c]) candidates.push_back({e[c], r, c});
    }
  }
  // Ties (a plateau) break by position, so the result does not depend on the sort's whims.
  std::sort(candidates.begin(), candidates.end(), [](const Peak& a, const Peak& b) {
    return a.value != b.value ? a.value > b.value : (a.row != b.row ? a.row < b.row : a.col < b.col);
  });
  const int half = std::max(1, static_cast<int>(std::ceil(options.landmark_radius_m / grid.cell)));
  const double r2 = options.landmark_radius_m * options.landmark_radius_m;
  for (const Peak& p : candidates) {
    if (static_cast<int>(out.landmarks.size()) >= options.max_landmarks) break;
    double w = 0, sx = 0, sy = 0, sxx = 0, sxy = 0, syy = 0;
    for (int r = std::max(0, p.row - half); r <= std::min(grid.weight.rows - 1, p.row + half); ++r) {
      for (int c = std::max(0, p.col - half); c <= std::min(grid.weight.cols - 1, p.col + half); ++c) {
        w += grid.weight.at<float>(r, c);
        sx += grid.wx.at<float>(r, c);
        sy += grid.wy.at<float>(r, c);
        sxx += grid.wxx.at<float>(r, c);
        sxy += grid.wxy.at<float>(r, c);
        syy += grid.wyy.at<float>(r, c);
      }
    }
    if (w <= 0) continue;
    Eigen::Vector2d at(sx / w, sy / w);
    if (view) {
      const Eigen::Matrix2d cov =
          (Eigen::Matrix2d() << sxx / w, sxy / w, sxy / w, syy / w).finished() - at * at.transpose();
      at += Eigen::Vector2d(grid.x0, grid.y0);
      const Eigen::Vector2d ray = at - view->foot;
      const double range = ray.norm();
      if (range > 1e-6) {
        const Eigen::Vector2d along = ray / range, across(-along.y(), along.x());
        const double radius =
            std::min(std::sqrt(3.0 * std::max(0.0, across.dot(cov * across))), options.landmark_radius_m);
        at += along * (M_PI / 4 * radius);
      }
    } else {
      at += Eigen::Vector2d(grid.x0, grid.y0);
    }
    const Landmark l{static_cast<float>(at.x()), static_cast<float>(at.y()), p.value};
    const bool suppressed = std::any_of(out.landmarks.begin(), out.landmarks.end(), [&](const Landmark& o) {
      return (o.x - l.x) * (o.x - l.x) + (o.y - l.y) * (o.y - l.y) < r2;
    });
    if (!suppressed) out.landmarks.push_back(l);
  }
  return out;
}

struct Hypothesis {
  double yaw = 0;
  Eigen::Vector2d t = Eigen::Vector2d::Zero();
  int votes = 0;
};

struct Fit {
  double yaw = 0;
  Eigen::Vector2d t = Eigen::Vector2d::Zero();
  std::vector<std::pair<int, int>> pairs;  // (query, match) inliers
  double rms = 0;
};

bool distinct(double yaw_a, const Eigen::Vector2d& t_a, double yaw_b, const Eigen::Vector2d& t_b) {
  return (t_a - t_b).norm() > kDistinctM || std::abs(wrap(yaw_a - yaw_b)) > kDistinctYawRad;
}

// The match landmarks bucketed on a grid of `cell` (at least the largest gate asked of it), so
// that a query landmark's nearest within the gate is among the 3 x 3 cells around it: refining 30
// hypotheses of 150 x 150 landmarks by brute force took 5 ms, this a fifth of it.
class PointIndex {
 public:
  PointIndex(const std::vector<Eigen::Vector2d>& points, double cell) : points_(points), cell_(cell) {
    Eigen::Vector2d lo = points.front(), hi = points.front();
    for (const auto& p : points) {
      lo = lo.cwiseMin(p);
      hi = hi.cwiseMax(p);
    }
    origin_ = lo;
    cols_ = static_cast<int>((hi.x() - lo.x()) / cell) + 1;
    rows_ = static_cast<int>((hi.y() - lo.y()) / cell) + 1;
    start_.assign(static_cast<std::size_t>(cols_ * rows_) + 1, 0);
    for (const auto& p : points) ++start_[static_cast<std::size_t>(cell_of(p)) + 1];
    for (std::size_t k = 1; k < start_.size(); ++k) start_[k] += start_[k - 1];
    order_.resize(points.size());
    std::vector<int> fill(start_.begin(), start_.end() - 1);
    for (std::size_t j = 0; j < points.size(); ++j)
      order_[static_cast<std::size_t>(fill[static_cast<std::size_t>(cell_of(points[j]))]++)] =
          static_cast<int>(j);
  }
  // The nearest point within `gate` (<= cell) of p, or -1; its squared distance in d2.
  int nearest(const Eigen::Vector2d& p, double gate, double& d2) const {
    const int c = static_cast<int>(std::floor((p.x() - origin_.x()) / cell_));
    const int r = static_cast<int>(std::floor((p.y() - origin_.y()) / cell_));
    int best = -1;
    d2 = gate * gate;
    for (int rr = std::max(0, r - 1); rr <= std::min(rows_ - 1, r + 1); ++rr) {
      for (int cc = std::max(0, c - 1); cc <= std::min(cols_ - 1, c + 1); ++cc) {
        const auto k = static_cast<std::size_t>(rr * cols_ + cc);
        for (int n = start_[k]; n < start_[k + 1]; ++n) {
          const int j = order_[static_cast<std::size_t>(n)];
          const double e = (p - points_[static_cast<std::size_t>(j)]).squaredNorm();
          if (e <= d2) {
            d2 = e;
            best = j;
          }
        }
      }
    }
    return best;
  }

 private:
  int cell_of(const Eigen::Vector2d& p) const {
    return static_cast<int>((p.y() - origin_.y()) / cell_) * cols_ +
           static_cast<int>((p.x() - origin_.x()) / cell_);
  }
  const std::vector<Eigen::Vector2d>& points_;
  double cell_;
  Eigen::Vector2d origin_;
  int cols_ = 1, rows_ = 1;
  std::vector<int> start_, order_;
};

// Inliers of (yaw, t) one to one: each query landmark's nearest match landmark within `gate`, and
// of several query landmarks wanting one match landmark the nearest.
Fit inliers_of(const std::vector<Eigen::Vector2d>& q, const std::vector<Eigen::Vector2d>& m,
               const PointIndex& index, double yaw, const Eigen::Vector2d& t, double gate) {
  const Eigen::Rotation2Dd R(yaw);
  std::vector<int> taker(m.size(), -1);
  std::vector<double> taken_d2(m.size(), gate * gate);
  for (std::size_t i = 0; i < q.size(); ++i) {
    double best_d2 = 0;
    const int best = index.nearest(R * q[i] + t, gate, best_d2);
    if (best >= 0 && best_d2 <= taken_d2[static_cast<std::size_t>(best)]) {
      taker[static_cast<std::size_t>(best)] = static_cast<int>(i);
      taken_d2[static_cast<std::size_t>(best)] = best_d2;
    }
  }
  Fit fit{yaw, t, {}, 0};
  double sum = 0;
  for (std::size_t j = 0; j < m.size(); ++j) {
    if (taker[j] < 0) continue;
    fit.pairs.emplace_back(taker[j], static_cast<int>(j));
    sum += taken_d2[j];
  }
  if (!fit.pairs.empty()) fit.rms = std::sqrt(sum / static_cast<double>(fit.pairs.size()));
  return fit;
}

// A hypothesis refined on its inliers (2-D Kabsch, scale fixed at 1), three rounds: the first with
// a gate twice the inlier distance, since the search's cells are that coarse.
Fit refine(const std::vector<Eigen::Vector2d>& q, const std::vector<Eigen::Vector2d>& m,
           const PointIndex& index, const Hypothesis& h, double max_error_m) {
  Fit fit = inliers_of(q, m, index, h.yaw, h.t, 2 * max_error_m);
  for (int round = 0; round < 3 && fit.pairs.size() >= 2; ++round) {
    Eigen::Vector2d cq = Eigen::Vector2d::Zero(), cm = Eigen::Vector2d::Zero();
    for (const auto& [i, j] : fit.pairs) {
      cq += q[static_cast<std::size_t>(i)];
      cm += m[static_cast<std::size_t>(j)];
    }
    cq /= static_cast<double>(fit.pairs.size());
    cm /= static_cast<double>(fit.pairs.size());
    double sxx = 0, sxy = 0;
    for (const auto& [i, j] : fit.pairs) {
      const Eigen::Vector2d a = q[static_cast<std::size_t>(i)] - cq, b = m[static_cast<std::size_t>(j)] - cm;
      sxx += a.dot(b);
      sxy += a.x() * b.y() - a.y() * b.x();
    }
    const double yaw = std::atan2(sxy, sxx);
    fit = inliers_of(q, m, index, yaw, cm - Eigen::Rotation2Dd(yaw) * cq, max_error_m);
  }
  return fit;
}

// The search: for every yaw of the window (yaw_step_deg apart), every (query, match) pair votes for
// the translation m - R q on a grid of max_error_m cells; a cell's 3 x 3 sum counts the landmarks
// that hypothesis aligns. Exhaustive and deterministic: no sampling, and no pair of landmarks needs
// to be seen by both sides (a pairwise-distance hash needs two common landmarks per hypothesis and
// then scores each). With ~150 landmarks a side, 41 yaws of a +-20 deg window cost about 1 M votes.
// Per yaw, the three best cells more than kDistinctM apart are kept.
std::vector<Hypothesis> search(const std::vector<Eigen::Vector2d>& q, const std::vector<Eigen::Vector2d>& m,
                               const std::optional<StructurePrior>& prior, const StructureOptions& options) {
  const double cell = options.max_error_m;
  Eigen::Vector2d centre = Eigen::Vector2d::Zero();
  double half = 0;
  double yaw0 = 0, yaw_span = M_PI;
  if (prior) {
    centre = Eigen::Vector2d(prior->T_match_query.x, prior->T_match_query.y);
    half = prior->radius_m;
    yaw0 = prior->T_match_query.yaw_rad;
    yaw_span = std::min(M_PI, prior->yaw_tol_rad);
  } else {
    double rq = 0, rm = 0;
    for (const auto& p : q) rq = std::max(rq, p.norm());
    for (const auto& p : m) rm = std::max(rm, p.norm());
    half = rq + rm + cell;
  }
  const int n = std::max(1, static_cast<int>(std::ceil(2 * half / cell)));
  const double x0 = centre.x() - half, y0 = centre.y() - half;
  // A border of one empty cell round the n x n cells, so a 3 x 3 sum needs no bounds checks.
  const int stride = n + 2;
  std::vector<std::uint16_t> votes(static_cast<std::size_t>(stride) * static_cast<std::size_t>(stride));
  std::vector<int> touched, twice;  // cells voted for, and of them those voted for twice
  const double step = options.yaw_step_deg * kDeg;
  const int steps = static_cast<int>(std::floor(yaw_span / step + 1e-9));
  const auto mid = static_cast<float>(half / cell), mid2 = mid * mid;
  std::vector<std::pair<float, float>> scaled;
  scaled.reserve(m.size());
  for (const auto& p : m)
    scaled.emplace_back(static_cast<float>((p.x() - x0) / cell), static_cast<float>((p.y() - y0) / cell));
  std::vector<Hypothesis> out;
  std::vector<Eigen::Vector2d> rotated(q.size());
  for (int k = -steps; k <= steps; ++k) {
    // Without a prior, -180 and +180 deg are one yaw.
    if (!prior && k == steps && steps > 0 && std::abs(2 * steps * step - 2 * M_PI) < 1e-6) continue;
    const double yaw = yaw0 + k * step;
    const Eigen::Rotation2Dd R(yaw);
    for (std::size_t i = 0; i < q.size(); ++i) rotated[i] = R * q[i];
    // Only the cells voted for are cleared: without a prior the grid is 100 times the votes.
    for (int idx : touched) votes[static_cast<std::size_t>(idx)] = 0;
    touched.clear();
    twice.clear();
    // In cell units from the grid's corner, single precision: the loop runs a million times.
    for (const auto& rq : rotated) {
      const auto qx = static_cast<float>(rq.x() / cell), qy = static_cast<float>(rq.y() / cell);
      for (const auto& [mx, my] : scaled) {
        const float tx = mx - qx, ty = my - qy;
        if (prior && (tx - mid) * (tx - mid) + (ty - mid) * (ty - mid) > mid2) continue;
        if (tx < 0 || ty < 0) continue;
        const int c = static_cast<int>(tx), r = static_cast<int>(ty);
        if (c >= n || r >= n) continue;
        const int idx = (r + 1) * stride + c + 1;
        const int count = ++votes[static_cast<std::size_t>(idx)];
        if (count == 1) touched.push_back(idx);
        if (count == 2) twice.push_back(idx);
      }
    }
    Hypothesis top[3];  // strongest first
    for (int idx : twice) {
      const int r = idx / stride - 1, c = idx % stride - 1;
      const std::uint16_t* above = votes.data() + idx - stride;
      const std::uint16_t* here = votes.data() + idx;
      const std::uint16_t* below = votes.data() + idx + stride;
      const int sum =
          above[-1] + above[0] + above[1] + here[-1] + here[0] + here[1] + below[-1] + below[0] + below[1];
      if (sum <= top[2].votes) continue;  // the common case, decided without the distances below
      const Hypothesis h{yaw, Eigen::Vector2d(x0 + (c + 0.5) * cell, y0 + (r + 0.5) * cell), sum};
      // Insert into the top three, keeping them kDistinctM apart (a peak's neighbours are not
      // other hypotheses).
      int near = -1;
      for (int s = 0; s < 3; ++s) {
        if (top[s].votes > 0 && (top[s].t - h.t).norm() <= kDistinctM) near = s;
      }
      if (near >= 0) {
        if (h.votes > top[near].votes) top[near] = h;
      } else {
        int weakest = 0;
        for (int s = 1; s < 3; ++s) {
          if (top[s].votes < top[weakest].votes) weakest = s;
        }
        if (h.votes > top[weakest].votes) top[weakest] = h;
      }
      std::sort(std::begin(top), std::end(top),
                [](const Hypothesis& a, const Hypothesis& b) { return a.votes > b.votes; });
    }
    for (const Hypothesis& h : top) {
      if (h.votes > 0) out.push_back(h);
    }
  }
  std::stable_sort(out.begin(), out.end(),
                   [](const Hypothesis& a, const Hypothesis& b) { return a.votes > b.votes; });
  return out;
}

bool inside(const StructurePrior& prior, double yaw, const Eigen::Vector2d& t) {
  return (t - Eigen::Vector2d(prior.T_match_query.x, prior.T_match_query.y)).norm() <= prior.radius_m &&
         std::abs(wrap(yaw - prior.T_match_query.yaw_rad)) <= prior.yaw_tol_rad;
}

std::string window(const StructurePrior& p) {
  return fmt::format("the prior window ({:.1f}, {:.1f}) m +-{:.1f} m, {:.0f} +-{:.0f} deg", p.T_match_query.x,
                     p.T_match_query.y, p.radius_m, p.T_match_query.yaw_rad / kDeg, p.yaw_tol_rad / kDeg);
}

}  // namespace

platform::Status load_options(const platform::ConfigTable& table, StructureOptions& options) {
  if (auto s = table.reject_unknown(
          {"enabled", "min_height_m", "max_height_m", "min_range_m", "max_range_m", "cell_m",
           "landmark_radius_m", "accumulate_m", "max_landmarks", "slice_m", "min_evidence", "max_error_m",
           "min_inliers", "relaxed_min_inliers", "window_reference_m", "window_reference_yaw_deg",
           "window_inliers_per_log", "small_window_min_inliers", "min_spread_m", "ambiguity_ratio",
           "yaw_step_deg", "every_m", "beside"});
      !s) {
    return s;
  }
  for (auto status :
       {table.get("enabled", options.enabled), table.get("min_height_m", options.min_height_m),
        table.get("max_height_m", options.max_height_m), table.get("min_range_m", options.min_range_m),
        table.get("max_range_m", options.max_range_m), table.get("cell_m", options.cell_m),
        table.get("landmark_radius_m", options.landmark_radius_m),
        table.get("accumulate_m", options.accumulate_m), table.get("max_landmarks", options.max_landmarks),
        table.get("slice_m", options.slice_m), table.get("min_evidence", options.min_evidence),
        table.get("max_error_m", options.max_error_m), table.get("min_inliers", options.min_inliers),
        table.get("relaxed_min_inliers", options.relaxed_min_inliers),
        table.get("window_reference_m", options.window_reference_m),
        table.get("window_reference_yaw_deg", options.window_reference_yaw_deg),
        table.get("window_inliers_per_log", options.window_inliers_per_log),
        table.get("small_window_min_inliers", options.small_window_min_inliers),
        table.get("min_spread_m", options.min_spread_m),
        table.get("ambiguity_ratio", options.ambiguity_ratio),
        table.get("yaw_step_deg", options.yaw_step_deg), table.get("every_m", options.every_m),
        table.get("beside", options.beside)}) {
    if (!status) return status;
  }
  const double slices = (options.max_height_m - options.min_height_m) / std::max(options.slice_m, 1e-9);
  for (auto s : {
           platform::expect_value(table, options.min_height_m >= 0, "min_height_m", "a height >= 0"),
           platform::expect_value(table,
                                  options.max_height_m > options.min_height_m && options.max_height_m <= 20,
                                  "max_height_m", "a height > min_height_m, <= 20 m"),
           platform::expect_value(table, options.min_range_m >= 0.3, "min_range_m", "a distance >= 0.3 m"),
           platform::expect_value(table,
                                  options.max_range_m > options.min_range_m && options.max_range_m <= 50,
                                  "max_range_m", "a distance > min_range_m, <= 50 m"),
           platform::expect_value(table, options.cell_m >= 0.02 && options.cell_m <= 1, "cell_m",
                                  "a cell size 0.02..1 m"),
           platform::expect_value(
               table, options.landmark_radius_m >= options.cell_m && options.landmark_radius_m <= 5,
               "landmark_radius_m", "a radius cell_m..5 m"),
           platform::expect_value(table, options.accumulate_m >= 0 && options.accumulate_m <= 100,
                                  "accumulate_m", "a distance 0..100 m"),
           platform::expect_value(table, options.max_landmarks >= 10 && options.max_landmarks <= 2000,
                                  "max_landmarks", "an integer 10..2000"),
           // A slice thinner than a few stereo rows says nothing; 64 slices is a 32-bit word twice over.
           platform::expect_value(table, options.slice_m >= 0.05 && slices <= 64, "slice_m",
                                  "a height 0.05 m .. (max_height_m - min_height_m) / 64"),
           platform::expect_value(table, options.min_evidence > 0, "min_evidence",
                                  "a positive number of slices"),
           platform::expect_value(table, options.max_error_m > 0 && options.max_error_m <= 2, "max_error_m",
                                  "a distance 0..2 m"),
           // Two landmarks fix a planar pose; fewer than 6 agreeing says nothing about a place.
           platform::expect_value(table, options.min_inliers >= 6, "min_inliers", "an integer >= 6"),
           platform::expect_value(
               table, options.relaxed_min_inliers >= 6 && options.relaxed_min_inliers <= options.min_inliers,
               "relaxed_min_inliers", "an integer 6..min_inliers"),
           platform::expect_value(table, options.window_reference_m > 0 && options.window_reference_m <= 50,
                                  "window_reference_m", "a radius 0..50 m"),
           platform::expect_value(table,
                                  options.window_reference_yaw_deg > 0 && options.window_reference_yaw_deg <= 180,
                                  "window_reference_yaw_deg", "an angle 0..180 deg"),
           platform::expect_value(table, options.window_inliers_per_log >= 0 && options.window_inliers_per_log <= 10,
                                  "window_inliers_per_log", "a number 0..10"),
           platform::expect_value(table, options.small_window_min_inliers >= options.relaxed_min_inliers,
                                  "small_window_min_inliers", "an integer >= relaxed_min_inliers"),
           platform::expect_value(table, options.min_spread_m >= 0, "min_spread_m", "a distance >= 0"),
           platform::expect_value(table, options.ambiguity_ratio > 0 && options.ambiguity_ratio <= 1,
                                  "ambiguity_ratio", "a ratio in (0, 1]"),
           platform::expect_value(table, options.yaw_step_deg >= 0.1 && options.yaw_step_deg <= 5,
                                  "yaw_step_deg", "an angle 0.1..5 deg"),
           platform::expect_value(table, options.every_m >= 0 && options.every_m <= 0.5 * options.accumulate_m,
                                  "every_m", "a distance 0 .. accumulate_m / 2"),
       }) {
    if (!s) return s;
  }
  return {};
}

std::string describe(const StructureOptions& o) {
  return fmt::format(
      "structure check: enabled={} height={}..{} m range={}..{} m cell={} m radius={} m accumulate={} m "
      "max_landmarks={} slice={} m min_evidence={} max_error={} m min_inliers={} (relaxed {}; in windows under "
      "{} m, {} deg down by {} a factor e, to {}) min_spread={} m ambiguity_ratio={} yaw_step={} deg every={} m "
      "beside={}",
      o.enabled, o.min_height_m, o.max_height_m, o.min_range_m, o.max_range_m, o.cell_m, o.landmark_radius_m,
      o.accumulate_m, o.max_landmarks, o.slice_m, o.min_evidence, o.max_error_m, o.min_inliers, o.relaxed_min_inliers,
      o.window_reference_m, o.window_reference_yaw_deg, o.window_inliers_per_log, o.small_window_min_inliers,
      o.min_spread_m, o.ambiguity_ratio, o.yaw_step_deg, o.every_m, o.beside);
}

int window_min_inliers(const StructureOptions& o, double radius_m, double yaw_tol_rad) {
  const double reference = o.window_reference_m * o.window_reference_m * o.window_reference_yaw_deg;
  const double window = std::max(radius_m, 1e-3) * std::max(radius_m, 1e-3) * std::max(yaw_tol_rad * 180.0 / M_PI, 1e-3);
  const double fewer = o.window_inliers_per_log * std::max(0.0, std::log(reference / window));
  const int floor = std::min(o.small_window_min_inliers, o.min_inliers);
  return std::max(floor, static_cast<int>(std::ceil(o.min_inliers - fewer - 1e-9)));
}

LandmarkSet extract_structure(const cv::Mat& left, const cv::Mat& right, const StereoGeometry& rig,
                              const platform::Pose& T_vehicle_cam, const StructureOptions& options) {
  if (left.empty() || right.empty() || left.size() != right.size() || rig.baseline_m <= 0 || rig.left.fx <= 0)
    return {};
  cv::Mat gray_left, gray_right;
  if (left.channels() == 1) {
    gray_left = left;
    gray_right = right;
  } else {
    cv::cvtColor(left, gray_left, cv::COLOR_BGR2GRAY);
    cv::cvtColor(right, gray_right, cv::COLOR_BGR2GRAY);
  }
  // Block matching, not semi-global: a stem is a textured vertical band that a 9 x 9 block finds
  // on its own, and SGBM costs two to three times the time on one core. The disparity range reaches
  // a depth of min_range_m (the range is horizontal, the depth along the axis: about the same for a
  // camera pitched a few degrees); each 16 px of it costs about a fifth of the matching. (Matching
  // at half height, the rows this samples, was a fifth faster and verified a quarter fewer pairs.)
  const PinholeCamera& cam = rig.left;
  const double fb = cam.fx * rig.baseline_m;
  const int max_disparity =
      std::clamp(static_cast<int>(std::ceil(fb / options.min_range_m / 16.0)) * 16, 16, 256);
  auto bm = cv::StereoBM::create(max_disparity, 9);
  bm->setTextureThreshold(10);
  bm->setUniquenessRatio(15);
  bm->setSpeckleWindowSize(40);
  bm->setSpeckleRange(32);  // 2 px, in BM's 1/16 px units
  cv::Mat disparity;        // CV_16S, 1/16 px
  bm->compute(gray_left, gray_right, disparity);

  const Eigen::Vector2d foot = T_vehicle_cam.t.head<2>();
  const double R = options.max_range_m;
  Grid raw(foot.x() - R, foot.y() - R, foot.x() + R, foot.y() + R, options.cell_m);
  const int slices = std::max(
      1, static_cast<int>(std::ceil((options.max_height_m - options.min_height_m) / options.slice_m)));
  std::vector<cv::Mat> occupancy(static_cast<std::size_t>(slices));
  for (auto& o : occupancy) o = cv::Mat::zeros(raw.weight.size(), CV_32F);
  const Eigen::Matrix3d Rvc = T_vehicle_cam.rotation();
  // Every second pixel of every second row: a stem 10 cm wide at 10 m is 3 to 4 samples across.
  constexpr int kStep = 2;
  // A point's weight is its inverse depth variance relative to one at kNearM (depth error grows
  // with the square of depth), capped at 1: far points smear over cells and count for less.
  constexpr double kNearM = 8.0;
  const double min_r2 = options.min_range_m * options.min_range_m, max_r2 = R * R;
  for (int v = 0; v < disparity.rows; v += kStep) {
    const std::int16_t* d = disparity.ptr<std::int16_t>(v);
    for (int u = 0; u < disparity.cols; u += kStep) {
      if (d[u] <= 0) continue;
      const double z = fb * 16.0 / d[u];
      const Eigen::Vector3d p =
          Rvc * Eigen::Vector3d((u - cam.cx) * z / cam.fx, (v - cam.cy) * z / cam.fy, z) + T_vehicle_cam.t;
      if (p.z() < options.min_height_m || p.z() >= options.max_height_m) continue;
      const double r2 = (p.head<2>() - foot).squaredNorm();
      if (r2 < min_r2 || r2 > max_r2) continue;
      int row = 0, col = 0;
      if (!raw.index(p.x(), p.y(), row, col)) continue;
      const float w = static_cast<float>(std::min(1.0, kNearM * kNearM / (z * z)));
      raw.add(p.x(), p.y(), w);
      const int slice =
          std::min(slices - 1, static_cast<int>((p.z() - options.min_height_m) / options.slice_m));
      occupancy[static_cast<std::size_t>(slice)].at<float>(row, col) += w;
    }
  }
  // A cell's evidence: the height slices in which its 3 x 3 neighbourhood holds at least two
  // full-weight points. The neighbourhood absorbs the depth noise that spreads one stem over a few
  // cells; the count measures vertical extent, which a stem has and ground clutter does not.
  cv::Mat evidence = cv::Mat::zeros(raw.weight.size(), CV_32F);
  cv::Mat box;
  for (const cv::Mat& o : occupancy) {
    cv::boxFilter(o, box, CV_32F, cv::Size(3, 3), cv::Point(-1, -1), false, cv::BORDER_CONSTANT);
    cv::threshold(box * 0.5, box, 1.0, 1.0, cv::THRESH_TRUNC);
    evidence += box;
  }
  return peaks(raw, evidence, options.min_evidence, options, Viewpoint{foot});
}

LocalLandmarkMap::LocalLandmarkMap(const StructureOptions& options) : options_(options) {}

void LocalLandmarkMap::add(double s_m, const PlanarPose& T_odom_vehicle, const LandmarkSet& observed) {
  if (!keyframes_.empty() && s_m < keyframes_.back().s_m) keyframes_.clear();
  keyframes_.push_back({s_m, T_odom_vehicle, observed});
  while (keyframes_.size() > 1 && keyframes_.front().s_m < s_m - options_.accumulate_m)
    keyframes_.pop_front();
}

LandmarkSet LocalLandmarkMap::snapshot() const {
  if (keyframes_.empty()) return {};
  const PlanarPose T_newest_odom = keyframes_.back().T_odom_vehicle.inverse();
  std::vector<PlacedLandmarks> placed;
  placed.reserve(keyframes_.size());
  for (const Keyframe& k : keyframes_) placed.push_back({T_newest_odom * k.T_odom_vehicle, &k.observed});
  return merge_landmarks(placed, options_);
}

LandmarkSet merge_landmarks(std::span<const PlacedLandmarks> keyframes, const StructureOptions& options) {
  // Every observation in the target frame; then the same peak finding as one keyframe's, on the
  // summed observation weights: a stem seen from ten keyframes is one peak of ten times the weight,
  // and a spurious landmark of one keyframe stays weak.
  std::vector<Landmark> all;
  double min_x = 0, min_y = 0, max_x = 0, max_y = 0;
  for (const PlacedLandmarks& k : keyframes) {
    if (k.landmarks == nullptr) continue;
    for (const Landmark& l : k.landmarks->landmarks) {
      const Eigen::Vector2d p = k.T_frame_keyframe * Eigen::Vector2d(l.x, l.y);
      all.push_back({static_cast<float>(p.x()), static_cast<float>(p.y()), l.weight});
      min_x = std::min(min_x, p.x());
      min_y = std::min(min_y, p.y());
      max_x = std::max(max_x, p.x());
      max_y = std::max(max_y, p.y());
    }
  }
  if (all.empty()) return {};
  const double margin = options.landmark_radius_m + options.cell_m;
  Grid grid(min_x - margin, min_y - margin, max_x + margin, max_y + margin, options.cell_m);
  for (const Landmark& l : all) grid.add(l.x, l.y, l.weight);
  // Observations of one stem scatter by the stereo noise and the odometry drift, a few cells: a
  // Gaussian over the merge radius gathers them into one peak.
  cv::Mat evidence;
  const double sigma = 0.5 * options.landmark_radius_m / options.cell_m;
  cv::GaussianBlur(grid.weight, evidence, cv::Size(0, 0), sigma);
  evidence *= static_cast<float>(2 * M_PI * sigma * sigma);  // back to summed weight
  return peaks(grid, evidence, options.min_evidence, options);
}

StructureResult register_structure(const LandmarkSet& query, const LandmarkSet& match,
                                   const std::optional<StructurePrior>& prior,
                                   const StructureOptions& options) {
  StructureResult result;
  if (query.landmarks.size() < 2 || match.landmarks.size() < 2) {
    result.reason = fmt::format("{} query and {} match landmarks: nothing to register",
                                query.landmarks.size(), match.landmarks.size());
    return result;
  }
  auto points = [](const LandmarkSet& s) {
    std::vector<Eigen::Vector2d> out;
    out.reserve(s.landmarks.size());
    for (const Landmark& l : s.landmarks) out.emplace_back(l.x, l.y);
    return out;
  };
  const std::vector<Eigen::Vector2d> q = points(query), m = points(match);
  // The search votes with the strongest kVoters of each side (the ones most keyframes saw, the
  // likeliest to be in both maps), refinement counts all: the votes grow with the product, and
  // 150 x 150 landmarks took 6 ms to search, 64 x 64 of them 1.7 ms. On the tuning runs (70
  // landmarks a map on average) 64 voters verified as many pairs as all.
  constexpr std::size_t kVoters = 64;
  auto strongest = [&](const LandmarkSet& s) {
    std::vector<std::size_t> order(s.landmarks.size());
    for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
    std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) {
      return s.landmarks[a].weight > s.landmarks[b].weight;
    });
    order.resize(std::min(order.size(), kVoters));
    std::vector<Eigen::Vector2d> out;
    for (std::size_t i : order) out.emplace_back(s.landmarks[i].x, s.landmarks[i].y);
    return out;
  };
  const std::vector<Hypothesis> hypotheses = search(strongest(query), strongest(match), prior, options);
  const PointIndex index(m, 2 * options.max_error_m);

  // Refine the strongest kRefined (each costs tens of microseconds), skipping one that starts where
  // a refined one did; keep the best inside the window and the best distinct from it. The second
  // best is what chance achieves in this window, so it must be found as well as the best: with 12
  // refined, a wrong place 47 m off verified on the tuning runs with 13 inliers against a second of
  // 7; with 30, its second has 8 and nothing wrong verifies.
  constexpr int kRefined = 30;
  std::vector<Fit> fits;
  std::vector<const Hypothesis*> started;
  int outside_window = 0;
  for (const Hypothesis& h : hypotheses) {
    if (static_cast<int>(started.size()) >= kRefined) break;
    if (std::any_of(started.begin(), started.end(), [&](const Hypothesis* s) {
          return (s->t - h.t).norm() < 1.0 &&
                 std::abs(wrap(s->yaw - h.yaw)) < 2.5 * options.yaw_step_deg * kDeg;
        })) {
      continue;
    }
    started.push_back(&h);
    Fit fit = refine(q, m, index, h, options.max_error_m);
    if (prior && !inside(*prior, fit.yaw, fit.t)) {
      ++outside_window;  // refinement walked out of the window: the window said no
      continue;
    }
    fits.push_back(std::move(fit));
  }
  if (fits.empty()) {
    result.reason =
        prior ? fmt::format("no hypothesis inside {} ({} refined outside it)", window(*prior), outside_window)
              : std::string("no hypothesis");
    return result;
  }
  // Inside a tight window, dead reckoning from the closure that anchors it is good to decimetres
  // while the window allows metres: of fits with as many inliers the one nearer what the prior
  // predicts is the best, and a distinct hypothesis the prior puts farther off than the best is not
  // a rival (a plantation's next row, a period of the layout away, is one such).
  const bool ranked = prior && prior->tight;
  auto prior_offset = [&](const Fit& f) {
    return (f.t - Eigen::Vector2d(prior->T_match_query.x, prior->T_match_query.y)).norm();
  };
  std::stable_sort(fits.begin(), fits.end(), [&](const Fit& a, const Fit& b) {
    if (a.pairs.size() != b.pairs.size()) return a.pairs.size() > b.pairs.size();
    return ranked ? prior_offset(a) < prior_offset(b) : a.rms < b.rms;
  });
  const Fit& best = fits.front();
  for (std::size_t k = 1; k < fits.size(); ++k) {
    if (!distinct(best.yaw, best.t, fits[k].yaw, fits[k].t)) continue;
    if (ranked && prior_offset(fits[k]) > prior_offset(best)) continue;
    result.second_inliers = static_cast<int>(fits[k].pairs.size());
    break;
  }
  result.inliers = static_cast<int>(best.pairs.size());
  result.rms_m = best.rms;
  Eigen::Vector2d centre = Eigen::Vector2d::Zero();
  for (const auto& pair : best.pairs) centre += m[static_cast<std::size_t>(pair.second)];
  if (!best.pairs.empty()) centre /= static_cast<double>(best.pairs.size());
  double spread = 0;
  for (const auto& pair : best.pairs)
    spread += (m[static_cast<std::size_t>(pair.second)] - centre).squaredNorm();
  result.spread_m = best.pairs.empty() ? 0.0 : std::sqrt(spread / static_cast<double>(best.pairs.size()));
  result.T_match_query_vehicle = PlanarPose{best.t.x(), best.t.y(), best.yaw}.to_pose();

  const std::string where = prior ? " inside " + window(*prior) : std::string();
  if (result.inliers < options.min_inliers) {
    result.reason =
        fmt::format("{} landmark inliers{} (of {} query, {} match landmarks), fewer than min_inliers {}",
                    result.inliers, where, q.size(), m.size(), options.min_inliers);
    return result;
  }
  // Inliers bunched in one spot (a log pile's few ends) fix the rotation poorly.
  if (result.spread_m < options.min_spread_m) {
    result.reason =
        fmt::format("{} landmark inliers within {:.2f} m of their centroid, less than min_spread_m {}",
                    result.inliers, result.spread_m, options.min_spread_m);
    return result;
  }
  // Another place fits about as well: the layout repeats, or neither fit is more than chance.
  if (result.second_inliers >= options.ambiguity_ratio * result.inliers) {
    result.reason = fmt::format(
        "ambiguous: a distinct second hypothesis has {} landmark inliers, the best {} (ambiguity_ratio {})",
        result.second_inliers, result.inliers, options.ambiguity_ratio);
    return result;
  }
  result.verified = true;
  return result;
}

}  // namespace retrace::pipeline
