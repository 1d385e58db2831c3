#include "tools/synth/shadows.h"

#include <algorithm>
#include <cmath>

#include "tools/synth/noise.h"

namespace retrace::tools::synth {
namespace {

class Splatter {
 public:
  Splatter(ShadowMap& map, const Eigen::Vector2d& offset_per_metre) : map_(map), step_(offset_per_metre) {
    // Gaps in the canopy: a tiling pattern of 64 x 64 texels.
    dapple_.resize(64 * 64);
    for (int y = 0; y < 64; ++y) {
      for (int x = 0; x < 64; ++x) {
        const float n = fbm_periodic(static_cast<float>(x) / 8.0f, static_cast<float>(y) / 8.0f, 8, 4242u, 2);
        dapple_[static_cast<std::size_t>(y) * 64 + x] = std::clamp(0.78f + 0.45f * n, 0.35f, 1.0f);
      }
    }
  }

  // The shadow of a disc of radius r at height z above `base`.
  void disc(const Eigen::Vector2d& base, double z, double r, float opacity, bool dappled) {
    const Eigen::Vector2d c = base + z * step_;
    const double soft = 0.35;
    const int x0 = std::max(0, static_cast<int>((c.x() - r - soft - map_.origin.x()) / map_.texel));
    const int x1 = std::min(map_.width - 1, static_cast<int>((c.x() + r + soft - map_.origin.x()) / map_.texel));
    const int y0 = std::max(0, static_cast<int>((c.y() - r - soft - map_.origin.y()) / map_.texel));
    const int y1 = std::min(map_.height - 1, static_cast<int>((c.y() + r + soft - map_.origin.y()) / map_.texel));
    for (int y = y0; y <= y1; ++y) {
      const double wy = map_.origin.y() + (y + 0.5) * map_.texel - c.y();
      for (int x = x0; x <= x1; ++x) {
        const double wx = map_.origin.x() + (x + 0.5) * map_.texel - c.x();
        const double d = std::sqrt(wx * wx + wy * wy);
        if (d > r + soft) continue;
        float a = opacity * static_cast<float>(std::clamp((r + soft - d) / (2 * soft), 0.0, 1.0));
        if (dappled) a *= dapple_[static_cast<std::size_t>(y & 63) * 64 + (x & 63)];
        darken(x, y, a);
      }
    }
  }

  // The shadow of a vertical trunk of radius r from height 0 to z.
  void trunk(const Eigen::Vector2d& base, double z, double r, float opacity) {
    const Eigen::Vector2d a = base, b = base + z * step_;
    const double soft = 0.12;
    const double reach = r + soft;
    const int x0 = std::max(0, static_cast<int>((std::min(a.x(), b.x()) - reach - map_.origin.x()) / map_.texel));
    const int x1 = std::min(map_.width - 1, static_cast<int>((std::max(a.x(), b.x()) + reach - map_.origin.x()) / map_.texel));
    const int y0 = std::max(0, static_cast<int>((std::min(a.y(), b.y()) - reach - map_.origin.y()) / map_.texel));
    const int y1 = std::min(map_.height - 1, static_cast<int>((std::max(a.y(), b.y()) + reach - map_.origin.y()) / map_.texel));
    const Eigen::Vector2d ab = b - a;
    const double len2 = std::max(ab.squaredNorm(), 1e-9);
    for (int y = y0; y <= y1; ++y) {
      for (int x = x0; x <= x1; ++x) {
        const Eigen::Vector2d p = map_.origin + Eigen::Vector2d((x + 0.5) * map_.texel, (y + 0.5) * map_.texel);
        const double t = std::clamp((p - a).dot(ab) / len2, 0.0, 1.0);
        const double d = (a + t * ab - p).norm();
        if (d > reach) continue;
        // Texels are coarser than a trunk: the coverage fades the shadow rather than dropping it.
        const double coverage = std::min(1.0, (2 * r) / map_.texel) * std::clamp((reach - d) / (2 * soft), 0.0, 1.0);
        darken(x, y, opacity * static_cast<float>(coverage));
      }
    }
  }

 private:
  void darken(int x, int y, float a) {
    std::uint8_t& px = map_.light[static_cast<std::size_t>(y) * map_.width + x];
    const auto v = static_cast<std::uint8_t>(std::clamp(255.0f * (1.0f - a), 0.0f, 255.0f));
    px = std::min(px, v);  // shadows do not add up: one opaque crown is as dark as two
  }

  ShadowMap& map_;
  Eigen::Vector2d step_;
  std::vector<float> dapple_;
};

}  // namespace

ShadowMap compute_shadow_map(const World& world, const Eigen::Vector3d& sun, int pass) {
  ShadowMap map;
  const Eigen::Vector2d extent = world.terrain.extent();
  map.origin = world.terrain.origin();
  map.texel = std::max(0.25, std::max(extent.x(), extent.y()) / 4096.0);
  map.width = static_cast<int>(std::ceil(extent.x() / map.texel));
  map.height = static_cast<int>(std::ceil(extent.y() / map.texel));
  map.light.assign(static_cast<std::size_t>(map.width) * map.height, 255);
  // A point at height z casts its shadow z * step away from its foot, away from the sun.
  const double sz = std::max(0.08, sun.z());
  const Eigen::Vector2d step = -sun.head<2>() / sz;
  Splatter splat(map, step);
  // Far from the roads the ground is only ever seen at a distance, through fog: those trees' shadows
  // are left out, which halves the work for a large world.
  const double reach = std::min(110.0, world.params.terrain.margin_m);
  for (const ObjectInstance& inst : world.objects) {
    if (!inst.present_on(pass)) continue;
    const Eigen::Vector2d base(inst.position.x(), inst.position.y());
    if (world.distance_to_road(base.x(), base.y()) > reach) continue;
    const double h = inst.scale_z, w = inst.scale_xy;
    switch (inst.kind) {
      case ObjectKind::kSpruce: {
        const double bottom = 0.15 * h;
        for (int k = 0; k < 7; ++k) {
          const double t = k / 6.0;
          const double z = bottom + t * (h - bottom);
          splat.disc(base, z, 0.13 * w * (1.0 - 0.85 * t) + 0.1, 0.85f, true);
        }
        splat.trunk(base, bottom + 0.2 * h, 0.012 * w, 0.9f);
        break;
      }
      case ObjectKind::kPine:
        for (int k = 0; k < 4; ++k) splat.disc(base, (0.74 + 0.07 * k) * h, 0.14 * w, 0.7f, true);
        splat.trunk(base, 0.8 * h, 0.013 * w, 0.9f);
        break;
      case ObjectKind::kBirch:
        for (int k = 0; k < 6; ++k) {
          const double t = k / 5.0;
          splat.disc(base, (0.42 + 0.5 * t) * h, 0.14 * w * std::sqrt(1.0 - std::pow(2 * t - 1, 2) * 0.8), 0.65f, true);
        }
        splat.trunk(base, 0.5 * h, 0.011 * w, 0.85f);
        break;
      case ObjectKind::kRock:
        splat.disc(base, 0.25 * h, 0.45 * w, 0.7f, false);
        break;
      case ObjectKind::kCabin:
        for (int k = 0; k < 5; ++k) splat.disc(base, 0.9 * k, 2.6, 0.85f, false);
        break;
      case ObjectKind::kTower:
        for (int k = 0; k < 3; ++k) splat.disc(base, 4.4 + 0.7 * k, 1.0, 0.8f, false);
        break;
      default:
        break;
    }
  }
  return map;
}

}  // namespace retrace::tools::synth
