#include "tools/synth/terrain.h"

#include <algorithm>
#include <cmath>

#include "tools/synth/noise.h"
#include "tools/synth/random.h"
#include "tools/synth/roads.h"

namespace retrace::tools::synth {
namespace {

double smoothstep(double a, double b, double x) {
  const double t = std::clamp((x - a) / (b - a), 0.0, 1.0);
  return t * t * (3.0 - 2.0 * t);
}

}  // namespace

BaseTerrain::BaseTerrain(const TerrainParams& params, std::uint64_t seed) : params_(params) {
  Rng rng(seed, kStreamTerrain);
  seed_hills_ = rng.next_u32();
  seed_bumps_ = rng.next_u32();
  offset_ = {rng.uniform(-1000, 1000), rng.uniform(-1000, 1000)};
}

double BaseTerrain::height(double x, double y) const {
  const double hx = x / params_.hill_wavelength_m + offset_.x();
  const double hy = y / params_.hill_wavelength_m + offset_.y();
  const double hills = params_.relief_m * fbm(static_cast<float>(hx), static_cast<float>(hy), seed_hills_, 4, 0.45f);
  const double bumps = params_.roughness_m * fbm(static_cast<float>(x / 5.0), static_cast<float>(y / 5.0), seed_bumps_, 3);
  return hills + bumps;
}

Heightfield Heightfield::build(const BaseTerrain& base, const RoadNetwork& roads, const Eigen::Vector2d& min,
                               const Eigen::Vector2d& max, double cell_m) {
  Heightfield field;
  field.cell_ = cell_m;
  field.origin_ = {std::floor(min.x() / cell_m) * cell_m, std::floor(min.y() / cell_m) * cell_m};
  field.nx_ = static_cast<int>(std::ceil((max.x() - field.origin_.x()) / cell_m)) + 1;
  field.ny_ = static_cast<int>(std::ceil((max.y() - field.origin_.y()) / cell_m)) + 1;
  field.heights_.resize(static_cast<std::size_t>(field.nx_) * field.ny_);
  for (int j = 0; j < field.ny_; ++j) {
    for (int i = 0; i < field.nx_; ++i) {
      const Eigen::Vector2d p = field.vertex_xy(i, j);
      double h = base.height(p.x(), p.y());
      const NearestRoad road = roads.nearest(p);
      if (road.road >= 0) {
        // Flat (and a little below the road ribbon) out to where no triangle touching the ribbon
        // can reach; then a shallow ditch; then back to the natural ground.
        const double half = roads.roads()[static_cast<std::size_t>(road.road)].width_m * 0.5;
        const double flat = half + kShoulder + 1.5 * cell_m;
        const double blend = smoothstep(flat, flat + 5.0, road.distance);
        const double ditch = 0.25 * std::exp(-std::pow((road.distance - flat - 0.6) / 0.7, 2.0));
        h = (road.z - 0.12) * (1.0 - blend) + h * blend - ditch;
      }
      field.heights_[static_cast<std::size_t>(j) * field.nx_ + i] = static_cast<float>(h);
    }
  }
  return field;
}

double Heightfield::height_at(double x, double y) const {
  const double gx = std::clamp((x - origin_.x()) / cell_, 0.0, nx_ - 1.000001);
  const double gy = std::clamp((y - origin_.y()) / cell_, 0.0, ny_ - 1.000001);
  const int i = static_cast<int>(gx);
  const int j = static_cast<int>(gy);
  const double fx = gx - i;
  const double fy = gy - j;
  const double h00 = vertex(i, j), h10 = vertex(i + 1, j), h01 = vertex(i, j + 1), h11 = vertex(i + 1, j + 1);
  // The same split as the mesh: triangles (00, 10, 11) and (00, 11, 01).
  if (fx >= fy) return h00 + fx * (h10 - h00) + fy * (h11 - h10);
  return h00 + fy * (h01 - h00) + fx * (h11 - h01);
}

Eigen::Vector3d Heightfield::normal_at(double x, double y) const {
  const double e = cell_;
  const double dx = height_at(x + e, y) - height_at(x - e, y);
  const double dy = height_at(x, y + e) - height_at(x, y - e);
  return Eigen::Vector3d(-dx, -dy, 2.0 * e).normalized();
}

}  // namespace retrace::tools::synth
