// A whole synthetic world, generated from WorldParams and a seed: terrain, roads, route, every
// object standing in the forest (trees, undergrowth, rocks, stumps, log piles, landmarks, test
// markers) and the environment of each pass. Pure CPU data; the renderer turns it into draw calls.
// Generation is deterministic: the same parameters and seed give the same world on the same machine.
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "platform/result.h"
#include "tools/synth/roads.h"
#include "tools/synth/route.h"
#include "tools/synth/terrain.h"
#include "tools/synth/world_params.h"

namespace retrace::tools::synth {

enum class ObjectKind : std::uint8_t {
  kSpruce, kPine, kBirch, kBush, kFern, kGrass, kRock, kStump, kLogPile, kCabin, kSignPost, kTower, kMarker,
  kCount
};
constexpr int kObjectKinds = static_cast<int>(ObjectKind::kCount);
// Mesh variants per kind (see meshes.h).
constexpr std::array<int, kObjectKinds> kVariants = {3, 3, 3, 2, 2, 2, 4, 2, 2, 1, 2, 1, 1};

inline bool is_tree(ObjectKind kind) { return kind <= ObjectKind::kBirch; }

struct ObjectInstance {
  ObjectKind kind = ObjectKind::kSpruce;
  std::uint8_t variant = 0;
  Eigen::Vector3f position = Eigen::Vector3f::Zero();  // base, on the ground
  float yaw = 0;
  float scale_xy = 1;  // meshes are built 1 unit tall (trees) or at natural size (scale 1)
  float scale_z = 1;
  std::array<std::uint8_t, 4> tint = {128, 128, 128, 255};  // rgb x2 (128 = 1.0); a: ambient occlusion
  std::uint32_t absent_passes = 0;  // bit k: not there on pass k (log piles that come and go)

  bool present_on(int pass) const { return pass < 0 || pass >= 32 || ((absent_passes >> pass) & 1U) == 0; }
};

// Sun, sky and camera exposure of one pass.
struct Environment {
  double sun_elevation_deg = 35;
  double sun_azimuth_deg = 180;
  double fog_density = 0.006;
  double exposure = 1.0;
  double cloud_cover = 0.4;
  double wetness = 0, snow = 0, autumn = 0;  // EnvironmentParams' appearance draws
  int pass = 0;                              // which pass of the route, for ObjectInstance::present_on
  Eigen::Vector3d sun_direction() const;  // unit vector towards the sun, world frame
};

struct World {
  WorldParams params;
  std::uint64_t seed = 0;
  RoadNetwork roads;
  Heightfield terrain;
  Route route;
  std::vector<ObjectInstance> objects;
  std::vector<Eigen::Vector3d> markers;  // centres of the marker spheres (radius params.markers.radius_m)
  std::vector<Environment> environments;  // one per pass
  // Coarse distance from the roads (m) on an 8 m grid over the terrain, for culling far terrain.
  std::vector<float> road_distance;
  int road_distance_nx = 0, road_distance_ny = 0;
  static constexpr double kRoadDistanceCell = 8.0;

  static platform::Result<World> generate(const WorldParams& params, std::uint64_t seed);

  // The environment at time t: the current pass's sun; fog and exposure blend in from the previous
  // pass over environment.transition_s.
  Environment environment_at(double t) const;
  int pass_at(double t) const;
  double distance_to_road(double x, double y) const;  // coarse, from road_distance
};

}  // namespace retrace::tools::synth
