// The vehicle's drive through the road network: the legs of RouteParams::legs turned into one
// continuous path (road pieces, a turning loop at every dead end between legs, fillets where the
// route turns onto the branch), a speed profile on it (random cruise speeds, slower in curves,
// occasional stops, limited acceleration), and the vehicle's pose at any time.
//
// A "pass" is one leg: the drive from one road end to the next, starting with the turning loop that
// precedes it. Passes alternate direction on the same stretch of road: the out-and-back structure
// the loop-closure system is tested on.
#pragma once

#include <string>
#include <vector>

#include <Eigen/Core>

#include "platform/geometry.h"
#include "platform/result.h"
#include "tools/synth/random.h"
#include "tools/synth/roads.h"
#include "tools/synth/world_params.h"

namespace retrace::tools::synth {

constexpr double kPathStep = 0.1;  // m

struct PathSample {
  Eigen::Vector2d p = Eigen::Vector2d::Zero();
  double z = 0;          // ground height
  double heading = 0;    // rad, continuous (unwrapped)
  double curvature = 0;  // 1/m, positive turning left
  double grade = 0;      // dz/ds
  int pass = 0;
};

struct Pass {
  std::string from, to;
  double s_begin = 0, s_end = 0;  // along the route path
  double t_begin = 0, t_end = 0;  // seconds from the route's start
};

struct VehicleState {
  platform::Pose T_world_vehicle;  // vehicle frame: x forward, y left, z up, origin on the ground
  double s = 0;                    // distance driven
  double speed = 0;                // m/s
  double yaw_rate = 0;             // rad/s, counter-clockwise positive
  int pass = 0;
};

class Route {
 public:
  static platform::Result<Route> plan(const RoadNetwork& roads, const RouteParams& params, Rng rng);

  double duration_s() const { return times_.empty() ? 0.0 : times_.back(); }
  double length_m() const { return path_.empty() ? 0.0 : kPathStep * static_cast<double>(path_.size() - 1); }
  const std::vector<Pass>& passes() const { return passes_; }
  const std::vector<PathSample>& path() const { return path_; }

  // The vehicle at time t (seconds from the start), clamped to [0, duration].
  VehicleState state_at(double t) const;
  // The path interpolated at distance s.
  PathSample sample_at(double s) const;

 private:
  std::vector<PathSample> path_;
  std::vector<Pass> passes_;
  // The speed profile as a time table: at times_[k] the vehicle is at distance dist_[k] with speed
  // speed_[k]; between entries acceleration is constant. A stop appears as two entries at one
  // distance.
  std::vector<double> times_, dist_, speed_;
};

}  // namespace retrace::tools::synth
