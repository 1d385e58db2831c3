// The ground of the synthetic world. BaseTerrain is the natural relief (fbm hills plus small bumps),
// a pure function of the seed; Heightfield is what gets rendered: the base relief sampled on a grid
// with the roads cut in flat (and a shallow ditch beside them). Objects are placed with
// Heightfield::height_at(), which interpolates on exactly the triangles the renderer draws, so
// nothing floats or sinks.
#pragma once

#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "tools/synth/world_params.h"

namespace retrace::tools::synth {

class RoadNetwork;

class BaseTerrain {
 public:
  BaseTerrain(const TerrainParams& params, std::uint64_t seed);
  double height(double x, double y) const;

 private:
  TerrainParams params_;
  std::uint32_t seed_hills_;
  std::uint32_t seed_bumps_;
  Eigen::Vector2d offset_;
};

class Heightfield {
 public:
  // Covers `min`..`max` (rounded out to whole cells).
  static Heightfield build(const BaseTerrain& base, const RoadNetwork& roads, const Eigen::Vector2d& min,
                           const Eigen::Vector2d& max, double cell_m);

  // Height on the rendered triangulation (each cell split from (i, j) to (i+1, j+1)); clamped to
  // the grid outside it.
  double height_at(double x, double y) const;
  Eigen::Vector3d normal_at(double x, double y) const;

  int nx() const { return nx_; }  // vertices per row
  int ny() const { return ny_; }
  double cell() const { return cell_; }
  const Eigen::Vector2d& origin() const { return origin_; }
  Eigen::Vector2d extent() const { return {cell_ * (nx_ - 1), cell_ * (ny_ - 1)}; }
  float vertex(int i, int j) const { return heights_[static_cast<std::size_t>(j) * nx_ + i]; }
  Eigen::Vector2d vertex_xy(int i, int j) const { return origin_ + Eigen::Vector2d(i * cell_, j * cell_); }

 private:
  Eigen::Vector2d origin_ = Eigen::Vector2d::Zero();
  double cell_ = 1.0;
  int nx_ = 0, ny_ = 0;
  std::vector<float> heights_;
};

}  // namespace retrace::tools::synth
