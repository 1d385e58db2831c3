// The forest road network: a curving main road, optionally a branch leaving it, and a balloon-shaped
// turning loop at every dead end (the vehicle turns around in it and drives back the way it came).
// Roads are dense polylines with a height profile: the base terrain smoothed along the road, so
// grades stay gentle, and the terrain is later cut to it.
#pragma once

#include <limits>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "platform/result.h"
#include "tools/synth/random.h"
#include "tools/synth/world_params.h"

namespace retrace::tools::synth {

class BaseTerrain;

constexpr double kRoadStep = 0.25;  // polyline spacing, m
constexpr double kShoulder = 0.8;   // grass-and-dirt verge drawn on each side of the gravel, m

struct RoadPoint {
  Eigen::Vector2d p = Eigen::Vector2d::Zero();
  double heading = 0;  // rad, counter-clockwise from +x, continuous along the road (not wrapped)
  double s = 0;        // arc length from the road's first point
  double z = 0;        // road surface height
};

enum class RoadEnd { kStart, kEnd, kBranch };
RoadEnd road_end_from_name(const std::string& name);  // "start", "end", "branch"
const char* road_end_name(RoadEnd end);

struct Road {
  std::string name;               // "main", "branch", "loop-start", "loop-end", "loop-branch"
  std::vector<RoadPoint> points;
  double width_m = 4.0;
  double render_lift_m = 0.0;     // overlapping pieces are drawn at slightly different heights
  double length() const { return points.empty() ? 0.0 : points.back().s; }
  RoadPoint at(double s) const;   // interpolated, clamped to the road
};

struct NearestRoad {
  double distance = std::numeric_limits<double>::infinity();
  int road = -1;
  double s = 0;
  double z = 0;  // road height at the nearest point
};

class RoadNetwork {
 public:
  static platform::Result<RoadNetwork> generate(const RoadParams& params, const BaseTerrain& terrain, Rng rng);

  const std::vector<Road>& roads() const { return roads_; }
  const Road& main() const { return roads_[0]; }
  bool has_branch() const { return branch_ >= 0; }
  const Road& branch() const { return roads_[static_cast<std::size_t>(branch_)]; }
  double branch_at_s() const { return branch_at_s_; }  // on the main road
  const Road& loop(RoadEnd end) const;

  // The nearest road centre line point within `max_distance` (at most kQueryRadius; beyond that
  // the result is "none", distance infinity).
  NearestRoad nearest(const Eigen::Vector2d& p, double max_distance = kQueryRadius) const;
  static constexpr double kQueryRadius = 16.0;

  Eigen::AlignedBox2d bounds() const { return bounds_; }
  double total_length() const;

 private:
  void build_index();

  std::vector<Road> roads_;
  int branch_ = -1;
  int loops_[3] = {-1, -1, -1};
  double branch_at_s_ = 0;
  Eigen::AlignedBox2d bounds_;
  // A uniform grid over the bounds; each cell lists the segments (road, index) that come within
  // kQueryRadius of it.
  double grid_cell_ = 8.0;
  Eigen::Vector2d grid_origin_ = Eigen::Vector2d::Zero();
  int grid_nx_ = 0, grid_ny_ = 0;
  std::vector<std::vector<std::pair<int, int>>> grid_;
};

}  // namespace retrace::tools::synth
