// Sun shadows on the ground, computed on the CPU once per pass (the sun moves only between passes):
// every tree's crown and trunk, rocks and buildings are projected along the sun direction onto a
// world-aligned light map, which the renderer samples per pixel on terrain and road (and per
// instance on low objects). Dappled, soft-edged, and far cheaper on llvmpipe than a shadow-map pass
// per frame.
#pragma once

#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "tools/synth/world.h"

namespace retrace::tools::synth {

struct ShadowMap {
  Eigen::Vector2d origin = Eigen::Vector2d::Zero();  // world xy of texel (0, 0)'s corner
  double texel = 0.25;                               // m
  int width = 0, height = 0;
  std::vector<std::uint8_t> light;                   // 255: full sun, row-major from origin
};

// Objects absent on `pass` (ObjectInstance::present_on) cast no shadow.
ShadowMap compute_shadow_map(const World& world, const Eigen::Vector3d& sun_direction, int pass = 0);

}  // namespace retrace::tools::synth
