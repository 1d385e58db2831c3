#include "tools/synth/roads.h"

#include <algorithm>
#include <cmath>
#include <numbers>

#include "tools/synth/terrain.h"

namespace retrace::tools::synth {

using platform::make_error;
using platform::Result;

namespace {

constexpr double kPi = std::numbers::pi;

// Heading as a sum of a few sinusoids of different wavelengths: curves of every size, and the
// curvature stays bounded (no hairpins) for any seed.
struct Meander {
  double amplitude = 0;
  double wavelength[3] = {80, 160, 320};
  double weight[3] = {0.5, 0.3, 0.2};
  double phase[3] = {0, 0, 0};

  Meander(double amp, Rng& rng) : amplitude(amp) {
    for (int i = 0; i < 3; ++i) {
      wavelength[i] *= rng.uniform(0.8, 1.25);
      phase[i] = rng.uniform(0, 2 * kPi);
    }
  }
  double operator()(double s) const {
    double h = 0;
    for (int i = 0; i < 3; ++i) h += weight[i] * (std::sin(2 * kPi * s / wavelength[i] + phase[i]) - std::sin(phase[i]));
    return amplitude * h;
  }
};

Road trace(const std::string& name, const Eigen::Vector2d& start, double length, double width,
           const auto& heading_at) {
  Road road;
  road.name = name;
  road.width_m = width;
  const int n = std::max(2, static_cast<int>(std::ceil(length / kRoadStep)) + 1);
  const double step = length / (n - 1);
  Eigen::Vector2d p = start;
  for (int i = 0; i < n; ++i) {
    const double s = i * step;
    RoadPoint point;
    point.p = p;
    point.s = s;
    point.heading = heading_at(s);
    road.points.push_back(point);
    // Midpoint integration: the polyline follows the intended curvature closely.
    const double h = heading_at(s + 0.5 * step);
    p += step * Eigen::Vector2d(std::cos(h), std::sin(h));
  }
  return road;
}

// Height profile: the base terrain under the road, averaged over +-window metres along it.
void profile(Road& road, const BaseTerrain& terrain, double window) {
  const std::size_t n = road.points.size();
  std::vector<double> prefix(n + 1, 0.0);
  for (std::size_t i = 0; i < n; ++i) {
    prefix[i + 1] = prefix[i] + terrain.height(road.points[i].p.x(), road.points[i].p.y());
  }
  const auto half = static_cast<std::size_t>(window / kRoadStep);
  for (std::size_t i = 0; i < n; ++i) {
    const std::size_t a = i > half ? i - half : 0;
    const std::size_t b = std::min(n, i + half + 1);
    road.points[i].z = (prefix[b] - prefix[a]) / static_cast<double>(b - a);
  }
}

// A balloon loop at a dead end: a right arc of 60 degrees, a left arc of 300 degrees and a right arc
// of 60 degrees, all of radius r, which together turn the vehicle by 180 degrees and bring it back
// to where it entered (mirrored for side = -1).
Road balloon(const std::string& name, const Eigen::Vector2d& entry, double outward_heading, double r, double side,
             double z, double width) {
  const double a = r * kPi / 3.0;
  const double b = r * 5.0 * kPi / 3.0;
  const double length = 2 * a + b;
  auto heading_at = [=](double s) {
    double h = outward_heading;
    const double s1 = std::min(s, a);
    h -= side * s1 / r;
    if (s > a) h += side * (std::min(s, a + b) - a) / r;
    if (s > a + b) h -= side * (std::min(s, length) - a - b) / r;
    return h;
  };
  Road road = trace(name, entry, length, width, heading_at);
  for (RoadPoint& p : road.points) p.z = z;
  return road;
}

double min_distance(const Road& a, const Road& b, double skip_a_begin = 0, double skip_a_end = 0) {
  double best = std::numeric_limits<double>::infinity();
  for (std::size_t i = 0; i < a.points.size(); i += 4) {
    if (a.points[i].s < skip_a_begin || a.points[i].s > a.length() - skip_a_end) continue;
    for (std::size_t j = 0; j < b.points.size(); j += 4) {
      best = std::min(best, (a.points[i].p - b.points[j].p).norm());
    }
  }
  return best;
}

}  // namespace

RoadEnd road_end_from_name(const std::string& name) {
  if (name == "end") return RoadEnd::kEnd;
  if (name == "branch") return RoadEnd::kBranch;
  return RoadEnd::kStart;
}

const char* road_end_name(RoadEnd end) {
  switch (end) {
    case RoadEnd::kStart: return "start";
    case RoadEnd::kEnd: return "end";
    case RoadEnd::kBranch: return "branch";
  }
  return "?";
}

RoadPoint Road::at(double s) const {
  if (points.empty()) return {};
  if (s <= 0) return points.front();
  if (s >= length()) return points.back();
  const double step = points[1].s - points[0].s;
  const auto i = std::min(points.size() - 2, static_cast<std::size_t>(s / step));
  const double f = (s - points[i].s) / (points[i + 1].s - points[i].s);
  RoadPoint out;
  out.p = points[i].p + f * (points[i + 1].p - points[i].p);
  out.heading = points[i].heading + f * (points[i + 1].heading - points[i].heading);
  out.z = points[i].z + f * (points[i + 1].z - points[i].z);
  out.s = s;
  return out;
}

const Road& RoadNetwork::loop(RoadEnd end) const { return roads_[static_cast<std::size_t>(loops_[static_cast<int>(end)])]; }

double RoadNetwork::total_length() const {
  double sum = 0;
  for (const Road& r : roads_) sum += r.length();
  return sum;
}

Result<RoadNetwork> RoadNetwork::generate(const RoadParams& params, const BaseTerrain& terrain, Rng rng) {
  const double r = params.loop_radius_m;
  const double clearance = r * 2.73 + params.width_m + 8.0;  // a loop's reach plus a margin
  for (int attempt = 0; attempt < 40; ++attempt) {
    RoadNetwork net;
    const double h0 = rng.uniform(0, 2 * kPi);
    const Meander meander(params.curviness * 0.7, rng);
    const double length = params.main_length_m;
    // Start so that the road's middle is near the origin (floats in the renderer stay precise).
    Road main = trace("main", Eigen::Vector2d::Zero(), length, params.width_m,
                      [&](double s) { return h0 + meander(s); });
    Eigen::AlignedBox2d box;
    for (const RoadPoint& p : main.points) box.extend(p.p);
    const Eigen::Vector2d centre = box.center();
    for (RoadPoint& p : main.points) p.p -= centre;
    profile(main, terrain, 15.0);
    net.roads_.push_back(std::move(main));

    if (params.branch_length_m > 0) {
      const Road& m = net.roads_[0];
      net.branch_at_s_ = params.branch_at * length;
      const RoadPoint junction = m.at(net.branch_at_s_);
      const double side = rng.chance(0.5) ? 1.0 : -1.0;
      const double hb = junction.heading + side * params.branch_angle_deg * kPi / 180.0;
      const Meander branch_meander(params.curviness * 0.5, rng);
      Road branch = trace("branch", junction.p, params.branch_length_m, params.width_m,
                          [&](double s) { return hb + branch_meander(s); });
      profile(branch, terrain, 15.0);
      for (RoadPoint& p : branch.points) {
        const double t = std::clamp(p.s / 20.0, 0.0, 1.0);
        const double w = t * t * (3 - 2 * t);
        p.z = junction.z * (1 - w) + p.z * w;
      }
      branch.render_lift_m = 0.02;
      // Leaving the junction the branch may only draw away from the main road; once clear of it,
      // it must stay far enough that no turning loop, verge or forest edge of one touches the other.
      bool apart = true;
      const double sine = std::sin(params.branch_angle_deg * kPi / 180.0);
      for (std::size_t i = 0; i < branch.points.size() && apart; i += 4) {
        const RoadPoint& bp = branch.points[i];
        if (bp.s < 15.0) continue;
        for (std::size_t j = 0; j < m.points.size(); j += 4) {
          const double d = (m.points[j].p - bp.p).norm();
          if (d < std::min(clearance, 0.5 * bp.s * sine)) {
            apart = false;
            break;
          }
        }
      }
      if (!apart) continue;
      net.branch_ = 1;
      net.roads_.push_back(std::move(branch));
    }

    // Turning loops at the dead ends, on whichever side keeps them clear of the other roads.
    bool ok = true;
    const RoadEnd ends[] = {RoadEnd::kStart, RoadEnd::kEnd, RoadEnd::kBranch};
    for (RoadEnd end : ends) {
      if (end == RoadEnd::kBranch && net.branch_ < 0) continue;
      const Road& parent = end == RoadEnd::kBranch ? net.roads_[1] : net.roads_[0];
      const RoadPoint tip = end == RoadEnd::kStart ? parent.points.front() : parent.points.back();
      const double outward = end == RoadEnd::kStart ? tip.heading + kPi : tip.heading;
      const double first_side = rng.chance(0.5) ? 1.0 : -1.0;
      bool placed = false;
      for (double side : {first_side, -first_side}) {
        Road loop = balloon(std::string("loop-") + road_end_name(end), tip.p, outward, r, side, tip.z, params.width_m);
        loop.render_lift_m = 0.04;
        bool clear = true;
        for (std::size_t k = 0; k < net.roads_.size(); ++k) {
          if (&net.roads_[k] == &parent) continue;
          clear = clear && min_distance(loop, net.roads_[k]) > params.width_m + 6.0;
        }
        // Its own parent road must not run back through the loop either.
        const double reach = 3.0 * r;
        clear = clear && (end != RoadEnd::kStart ? min_distance(parent, loop, 0, reach) : min_distance(parent, loop, reach, 0)) >
                             params.width_m;
        if (clear) {
          net.loops_[static_cast<int>(end)] = static_cast<int>(net.roads_.size());
          net.roads_.push_back(std::move(loop));
          placed = true;
          break;
        }
      }
      ok = ok && placed;
      if (!ok) break;
    }
    if (!ok) continue;

    net.bounds_ = Eigen::AlignedBox2d();
    for (const Road& road : net.roads_) {
      for (const RoadPoint& p : road.points) net.bounds_.extend(p.p);
    }
    net.build_index();
    return net;
  }
  return make_error("road: cannot lay out a branch of {} m and turning loops of radius {} m without roads "
                    "crossing (tried 40 layouts); shorten road.branch_length_m or change road.branch_at",
                    params.branch_length_m, params.loop_radius_m);
}

void RoadNetwork::build_index() {
  const double margin = kQueryRadius + grid_cell_;
  grid_origin_ = bounds_.min() - Eigen::Vector2d(margin, margin);
  const Eigen::Vector2d size = bounds_.sizes() + Eigen::Vector2d(2 * margin, 2 * margin);
  grid_nx_ = static_cast<int>(std::ceil(size.x() / grid_cell_));
  grid_ny_ = static_cast<int>(std::ceil(size.y() / grid_cell_));
  grid_.assign(static_cast<std::size_t>(grid_nx_) * grid_ny_, {});
  for (int r = 0; r < static_cast<int>(roads_.size()); ++r) {
    const Road& road = roads_[static_cast<std::size_t>(r)];
    for (int i = 0; i + 1 < static_cast<int>(road.points.size()); ++i) {
      const Eigen::Vector2d a = road.points[static_cast<std::size_t>(i)].p;
      const Eigen::Vector2d b = road.points[static_cast<std::size_t>(i) + 1].p;
      const Eigen::Vector2d lo = a.cwiseMin(b) - Eigen::Vector2d(kQueryRadius, kQueryRadius) - grid_origin_;
      const Eigen::Vector2d hi = a.cwiseMax(b) + Eigen::Vector2d(kQueryRadius, kQueryRadius) - grid_origin_;
      const int x0 = std::max(0, static_cast<int>(lo.x() / grid_cell_));
      const int y0 = std::max(0, static_cast<int>(lo.y() / grid_cell_));
      const int x1 = std::min(grid_nx_ - 1, static_cast<int>(hi.x() / grid_cell_));
      const int y1 = std::min(grid_ny_ - 1, static_cast<int>(hi.y() / grid_cell_));
      for (int y = y0; y <= y1; ++y) {
        for (int x = x0; x <= x1; ++x) grid_[static_cast<std::size_t>(y) * grid_nx_ + x].emplace_back(r, i);
      }
    }
  }
}

NearestRoad RoadNetwork::nearest(const Eigen::Vector2d& p, double max_distance) const {
  NearestRoad best;
  const Eigen::Vector2d g = (p - grid_origin_) / grid_cell_;
  const int x = static_cast<int>(std::floor(g.x()));
  const int y = static_cast<int>(std::floor(g.y()));
  if (x < 0 || y < 0 || x >= grid_nx_ || y >= grid_ny_) return best;
  const double limit = std::min(max_distance, kQueryRadius);
  double best_d2 = limit * limit;
  for (const auto& [r, i] : grid_[static_cast<std::size_t>(y) * grid_nx_ + x]) {
    const Road& road = roads_[static_cast<std::size_t>(r)];
    const RoadPoint& a = road.points[static_cast<std::size_t>(i)];
    const RoadPoint& b = road.points[static_cast<std::size_t>(i) + 1];
    const Eigen::Vector2d ab = b.p - a.p;
    const double t = std::clamp((p - a.p).dot(ab) / ab.squaredNorm(), 0.0, 1.0);
    const double d2 = (a.p + t * ab - p).squaredNorm();
    if (d2 < best_d2) {
      best_d2 = d2;
      best.road = r;
      best.s = a.s + t * (b.s - a.s);
      best.z = a.z + t * (b.z - a.z);
    }
  }
  if (best.road >= 0) best.distance = std::sqrt(best_d2);
  return best;
}

}  // namespace retrace::tools::synth
