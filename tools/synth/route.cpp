#include "tools/synth/route.h"

#include <algorithm>
#include <cmath>
#include <numbers>

#include "tools/synth/noise.h"

namespace retrace::tools::synth {

using platform::make_error;
using platform::Result;

namespace {

constexpr double kPi = std::numbers::pi;
constexpr double kFilletRadius = 10.0;  // where the route turns between the main road and the branch
constexpr double kAccel = 0.35;         // m/s^2, a loaded forwarder is not quick
constexpr double kDecel = 0.6;

struct RawPoint {
  Eigen::Vector3d p;
  int pass = 0;
};

void append(std::vector<RawPoint>& out, const Eigen::Vector3d& p, int pass) {
  if (!out.empty() && (out.back().p.head<2>() - p.head<2>()).norm() < 1e-6) return;
  out.push_back({p, pass});
}

void append_piece(std::vector<RawPoint>& out, const Road& road, double s_from, double s_to, int pass) {
  const double length = std::abs(s_to - s_from);
  const int n = std::max(1, static_cast<int>(std::ceil(length / kRoadStep)));
  for (int i = 0; i <= n; ++i) {
    const RoadPoint rp = road.at(s_from + (s_to - s_from) * i / n);
    append(out, Eigen::Vector3d(rp.p.x(), rp.p.y(), rp.z), pass);
  }
}

std::vector<double> arc_lengths(const std::vector<RawPoint>& pts) {
  std::vector<double> s(pts.size(), 0.0);
  for (std::size_t i = 1; i < pts.size(); ++i) s[i] = s[i - 1] + (pts[i].p.head<2>() - pts[i - 1].p.head<2>()).norm();
  return s;
}

// Replaces the sharp corner at index c (main road onto branch or back) by a cubic Bezier that
// leaves and rejoins the roads tangentially.
void fillet(std::vector<RawPoint>& pts, std::size_t c) {
  const std::vector<double> s = arc_lengths(pts);
  auto index_at = [&](double target) {
    const auto it = std::lower_bound(s.begin(), s.end(), target);
    return static_cast<std::size_t>(std::clamp<std::ptrdiff_t>(it - s.begin(), 0, static_cast<std::ptrdiff_t>(s.size()) - 1));
  };
  const Eigen::Vector2d d_in = (pts[c].p - pts[index_at(s[c] - 2.0)].p).head<2>().normalized();
  const Eigen::Vector2d d_out = (pts[index_at(s[c] + 2.0)].p - pts[c].p).head<2>().normalized();
  const double turn = std::acos(std::clamp(d_in.dot(d_out), -1.0, 1.0));
  const double tangent = kFilletRadius * std::tan(0.5 * turn);
  const std::size_t i1 = index_at(s[c] - tangent);
  const std::size_t i2 = index_at(s[c] + tangent);
  if (i1 == 0 || i2 + 1 >= pts.size()) return;
  const Eigen::Vector3d p0 = pts[i1].p, p3 = pts[i2].p;
  const Eigen::Vector3d t0 = (pts[i1].p - pts[i1 - 1].p).normalized();
  const Eigen::Vector3d t3 = (pts[i2 + 1].p - pts[i2].p).normalized();
  const double handle = 0.5 * (p3 - p0).norm() * 0.9;
  const Eigen::Vector3d p1 = p0 + handle * t0, p2 = p3 - handle * t3;
  std::vector<RawPoint> curve;
  const int n = std::max(4, static_cast<int>((s[i2] - s[i1]) / kRoadStep));
  for (int k = 1; k < n; ++k) {
    const double u = static_cast<double>(k) / n, v = 1 - u;
    curve.push_back({v * v * v * p0 + 3 * v * v * u * p1 + 3 * v * u * u * p2 + u * u * u * p3, pts[c].pass});
  }
  pts.erase(pts.begin() + static_cast<std::ptrdiff_t>(i1) + 1, pts.begin() + static_cast<std::ptrdiff_t>(i2));
  pts.insert(pts.begin() + static_cast<std::ptrdiff_t>(i1) + 1, curve.begin(), curve.end());
}

std::vector<RawPoint> resample(const std::vector<RawPoint>& pts, double step) {
  const std::vector<double> s = arc_lengths(pts);
  std::vector<RawPoint> out;
  const double total = s.back();
  const int n = static_cast<int>(std::floor(total / step));
  std::size_t j = 0;
  for (int i = 0; i <= n; ++i) {
    const double target = i * step;
    while (j + 2 < pts.size() && s[j + 1] < target) ++j;
    const double span = s[j + 1] - s[j];
    const double f = span > 0 ? std::clamp((target - s[j]) / span, 0.0, 1.0) : 0.0;
    out.push_back({pts[j].p + f * (pts[j + 1].p - pts[j].p), f < 0.5 ? pts[j].pass : pts[j + 1].pass});
  }
  return out;
}

// Moving average over +-half samples; the window shrinks symmetrically at the ends, which stay put.
std::vector<Eigen::Vector3d> smooth(const std::vector<RawPoint>& pts, int half) {
  std::vector<Eigen::Vector3d> out(pts.size());
  const int n = static_cast<int>(pts.size());
  for (int i = 0; i < n; ++i) {
    const int h = std::min({half, i, n - 1 - i});
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    for (int k = -h; k <= h; ++k) sum += pts[static_cast<std::size_t>(i + k)].p;
    out[static_cast<std::size_t>(i)] = sum / (2 * h + 1);
  }
  return out;
}

}  // namespace

Result<Route> Route::plan(const RoadNetwork& roads, const RouteParams& params, Rng rng) {
  std::vector<RawPoint> raw;
  std::vector<std::size_t> corners;
  std::vector<std::size_t> pass_begin;
  const Road& main = roads.main();
  const double L = main.length();
  for (std::size_t k = 0; k + 1 < params.legs.size(); ++k) {
    const RoadEnd from = road_end_from_name(params.legs[k]);
    const RoadEnd to = road_end_from_name(params.legs[k + 1]);
    const int pass = static_cast<int>(k);
    if ((from == RoadEnd::kBranch || to == RoadEnd::kBranch) && !roads.has_branch()) {
      return make_error("route: leg {} goes to the branch, but the road network has none", k);
    }
    if ((from == RoadEnd::kEnd && to == RoadEnd::kBranch) || (from == RoadEnd::kBranch && to == RoadEnd::kEnd)) {
      return make_error("route: leg {} ({} -> {}) would turn back sharply at the junction; the branch leaves "
                        "the main road towards its end, so drive via \"start\"", k, params.legs[k], params.legs[k + 1]);
    }
    pass_begin.push_back(raw.size());
    if (k > 0) {
      const Road& loop = roads.loop(from);
      append_piece(raw, loop, 0, loop.length(), pass);
    }
    if (from == RoadEnd::kStart && to == RoadEnd::kEnd) {
      append_piece(raw, main, 0, L, pass);
    } else if (from == RoadEnd::kEnd && to == RoadEnd::kStart) {
      append_piece(raw, main, L, 0, pass);
    } else if (from == RoadEnd::kStart && to == RoadEnd::kBranch) {
      append_piece(raw, main, 0, roads.branch_at_s(), pass);
      corners.push_back(raw.size() - 1);
      append_piece(raw, roads.branch(), 0, roads.branch().length(), pass);
    } else {  // branch -> start
      append_piece(raw, roads.branch(), roads.branch().length(), 0, pass);
      corners.push_back(raw.size() - 1);
      append_piece(raw, main, roads.branch_at_s(), 0, pass);
    }
  }
  // Fillets from the last corner backwards, so earlier indices stay valid.
  for (auto it = corners.rbegin(); it != corners.rend(); ++it) fillet(raw, *it);

  // Resample, smooth (a steering wheel cannot jump from full right to full left), add a slow
  // side-to-side wander, and resample again at the final spacing.
  std::vector<RawPoint> fine = resample(raw, kPathStep);
  std::vector<Eigen::Vector3d> smoothed = smooth(fine, 15);
  const std::uint32_t wander_seed = rng.next_u32();
  for (std::size_t i = 0; i < fine.size(); ++i) {
    const std::size_t a = i == 0 ? 0 : i - 1, b = std::min(fine.size() - 1, i + 1);
    const Eigen::Vector2d d = (smoothed[b] - smoothed[a]).head<2>().normalized();
    const double w = params.lateral_wander_m * fbm(static_cast<float>(i * kPathStep / 20.0), 0.5f, wander_seed, 2);
    fine[i].p = smoothed[i];
    fine[i].p.head<2>() += w * Eigen::Vector2d(-d.y(), d.x());
  }
  fine = resample(fine, kPathStep);

  Route route;
  const int n = static_cast<int>(fine.size());
  if (n < 20) return make_error("route: too short ({} m)", n * kPathStep);
  route.path_.resize(fine.size());
  const std::vector<Eigen::Vector3d> zs = smooth(fine, 20);
  for (int i = 0; i < n; ++i) {
    PathSample& ps = route.path_[static_cast<std::size_t>(i)];
    ps.p = fine[static_cast<std::size_t>(i)].p.head<2>();
    ps.z = zs[static_cast<std::size_t>(i)].z();
    ps.pass = fine[static_cast<std::size_t>(i)].pass;
    const int a = std::max(0, i - 5), b = std::min(n - 1, i + 5);
    const Eigen::Vector2d d = fine[static_cast<std::size_t>(b)].p.head<2>() - fine[static_cast<std::size_t>(a)].p.head<2>();
    ps.heading = std::atan2(d.y(), d.x());
    if (i > 0) {
      const double prev = route.path_[static_cast<std::size_t>(i) - 1].heading;
      ps.heading = prev + std::remainder(ps.heading - prev, 2 * kPi);
    }
  }
  for (int i = 0; i < n; ++i) {
    const int a = std::max(0, i - 10), b = std::min(n - 1, i + 10);
    const double ds = (b - a) * kPathStep;
    PathSample& ps = route.path_[static_cast<std::size_t>(i)];
    ps.curvature = (route.path_[static_cast<std::size_t>(b)].heading - route.path_[static_cast<std::size_t>(a)].heading) / ds;
    ps.grade = (route.path_[static_cast<std::size_t>(b)].z - route.path_[static_cast<std::size_t>(a)].z) / ds;
  }

  // Passes.
  for (std::size_t k = 0; k < pass_begin.size(); ++k) {
    Pass p;
    p.from = params.legs[k];
    p.to = params.legs[k + 1];
    route.passes_.push_back(p);
  }
  for (int i = 0; i < n; ++i) {
    const int pass = route.path_[static_cast<std::size_t>(i)].pass;
    Pass& p = route.passes_[static_cast<std::size_t>(pass)];
    if (i == 0 || route.path_[static_cast<std::size_t>(i) - 1].pass != pass) p.s_begin = i * kPathStep;
    p.s_end = i * kPathStep;
  }

  // Speed limits: cruise speeds that change every few dozen metres, slower where the path curves.
  std::vector<double> limit(fine.size());
  double next_change = 0, cruise = params.speed_max_mps;
  for (int i = 0; i < n; ++i) {
    const double s = i * kPathStep;
    if (s >= next_change) {
      cruise = rng.uniform(params.speed_min_mps, params.speed_max_mps);
      next_change = s + rng.uniform(25.0, 90.0);
    }
    const double kappa = std::abs(route.path_[static_cast<std::size_t>(i)].curvature);
    const double curve_limit = kappa > 1e-6 ? std::sqrt(params.lateral_accel_mps2 / kappa) : 1e9;
    limit[static_cast<std::size_t>(i)] = std::max(params.speed_min_mps, std::min(cruise, curve_limit));
  }
  // Stops, as a Poisson process along the path (not in the first and last 10 m).
  std::vector<double> dwell(fine.size(), 0.0);
  if (params.stops_per_km > 0) {
    double s = 0;
    const double mean_gap = 1000.0 / params.stops_per_km;
    while (true) {
      s += -mean_gap * std::log(1.0 - rng.uniform());
      if (s > route.length_m() - 10.0) break;
      if (s < 10.0) continue;
      const auto i = static_cast<std::size_t>(s / kPathStep);
      limit[i] = 0.0;
      dwell[i] = rng.uniform(params.stop_min_s, params.stop_max_s);
    }
  }
  limit.front() = 0.0;
  limit.back() = 0.0;
  std::vector<double> v = limit;
  for (std::size_t i = 1; i < v.size(); ++i) v[i] = std::min(v[i], std::sqrt(v[i - 1] * v[i - 1] + 2 * kAccel * kPathStep));
  for (std::size_t i = v.size() - 1; i-- > 0;) v[i] = std::min(v[i], std::sqrt(v[i + 1] * v[i + 1] + 2 * kDecel * kPathStep));

  double t = 0;
  for (std::size_t i = 0; i < v.size(); ++i) {
    if (i > 0) t += 2 * kPathStep / (v[i - 1] + v[i]);
    route.times_.push_back(t);
    route.dist_.push_back(static_cast<double>(i) * kPathStep);
    route.speed_.push_back(v[i]);
    if (dwell[i] > 0) {
      t += dwell[i];
      route.times_.push_back(t);
      route.dist_.push_back(static_cast<double>(i) * kPathStep);
      route.speed_.push_back(0.0);
    }
  }
  for (Pass& p : route.passes_) {
    auto time_at = [&](double s) {
      const auto it = std::lower_bound(route.dist_.begin(), route.dist_.end(), s - 1e-9);
      return route.times_[static_cast<std::size_t>(it - route.dist_.begin())];
    };
    p.t_begin = time_at(p.s_begin);
    p.t_end = time_at(p.s_end);
  }
  return route;
}

PathSample Route::sample_at(double s) const {
  const double g = std::clamp(s / kPathStep, 0.0, static_cast<double>(path_.size() - 1));
  const auto i = std::min(path_.size() - 2, static_cast<std::size_t>(g));
  const double f = g - static_cast<double>(i);
  const PathSample& a = path_[i];
  const PathSample& b = path_[i + 1];
  PathSample out;
  out.p = a.p + f * (b.p - a.p);
  out.z = a.z + f * (b.z - a.z);
  out.heading = a.heading + f * (b.heading - a.heading);
  out.curvature = a.curvature + f * (b.curvature - a.curvature);
  out.grade = a.grade + f * (b.grade - a.grade);
  out.pass = f < 0.5 ? a.pass : b.pass;
  return out;
}

VehicleState Route::state_at(double t) const {
  VehicleState state;
  t = std::clamp(t, 0.0, duration_s());
  auto it = std::upper_bound(times_.begin(), times_.end(), t);
  std::size_t k = it == times_.begin() ? 0 : static_cast<std::size_t>(it - times_.begin()) - 1;
  if (k + 1 >= times_.size()) k = times_.size() - 2;
  const double tau = t - times_[k];
  const double dt = times_[k + 1] - times_[k];
  double s = dist_[k], v = 0;
  if (dist_[k + 1] > dist_[k] && dt > 0) {
    const double a = (speed_[k + 1] - speed_[k]) / dt;
    s = dist_[k] + speed_[k] * tau + 0.5 * a * tau * tau;
    v = speed_[k] + a * tau;
  }
  const PathSample ps = sample_at(s);
  state.s = s;
  state.speed = v;
  state.yaw_rate = ps.curvature * v;
  state.pass = ps.pass;
  const double pitch_up = std::atan(ps.grade);
  state.T_world_vehicle.t = Eigen::Vector3d(ps.p.x(), ps.p.y(), ps.z);
  state.T_world_vehicle.q = Eigen::Quaterniond(Eigen::AngleAxisd(ps.heading, Eigen::Vector3d::UnitZ()) *
                                               Eigen::AngleAxisd(-pitch_up, Eigen::Vector3d::UnitY()));
  return state;
}

}  // namespace retrace::tools::synth
