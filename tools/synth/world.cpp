#include "tools/synth/world.h"

#include <algorithm>
#include <cmath>
#include <numbers>

#include "tools/synth/noise.h"
#include "tools/synth/random.h"

namespace retrace::tools::synth {

using platform::Result;

namespace {

constexpr double kPi = std::numbers::pi;

double smoothstep(double a, double b, double x) {
  const double t = std::clamp((x - a) / (b - a), 0.0, 1.0);
  return t * t * (3.0 - 2.0 * t);
}

struct Disc {
  Eigen::Vector2d c;
  double r;
};

bool excluded(const std::vector<Disc>& discs, const Eigen::Vector2d& p, double extra = 0) {
  for (const Disc& d : discs) {
    if ((d.c - p).squaredNorm() < (d.r + extra) * (d.r + extra)) return true;
  }
  return false;
}

std::uint8_t tint_byte(double factor) { return static_cast<std::uint8_t>(std::clamp(128.0 * factor, 0.0, 255.0)); }

std::array<std::uint8_t, 4> tint(Rng& rng, double spread_r, double spread_g, double spread_b, double ao = 1.0) {
  const double common = rng.normal(0, 0.06);
  return {tint_byte(1 + common + rng.normal(0, spread_r)), tint_byte(1 + common + rng.normal(0, spread_g)),
          tint_byte(1 + common + rng.normal(0, spread_b)), static_cast<std::uint8_t>(std::clamp(255 * ao, 0.0, 255.0))};
}

// The fbm threshold below which a share `q` of the area lies, estimated from samples, so that
// forest.clearings means what it says whatever the noise's distribution.
float quantile(std::uint32_t seed, double scale, const Eigen::AlignedBox2d& box, double q, Rng& rng) {
  if (q <= 0) return -10.0f;
  std::vector<float> values;
  for (int i = 0; i < 2000; ++i) {
    const double x = rng.uniform(box.min().x(), box.max().x());
    const double y = rng.uniform(box.min().y(), box.max().y());
    values.push_back(fbm(static_cast<float>(x / scale), static_cast<float>(y / scale), seed, 3));
  }
  std::sort(values.begin(), values.end());
  return values[static_cast<std::size_t>(std::clamp(q, 0.0, 0.999) * static_cast<double>(values.size()))];
}

class Placer {
 public:
  Placer(World& world, Rng rng) : w_(world), rng_(rng) {}

  void landmarks_and_piles() {
    const ForestParams& f = w_.params.forest;
    std::vector<const Road*> roads = {&w_.roads.main()};
    if (w_.roads.has_branch()) roads.push_back(&w_.roads.branch());
    for (const Road* road : roads) {
      const double half = road->width_m * 0.5;
      if (f.landmark_spacing_m > 0) {
        double s = rng_.uniform(0.3, 1.0) * std::min(f.landmark_spacing_m, road->length() * 0.5);
        while (s < road->length() - 10) {
          place_landmark(*road, s, half);
          s += f.landmark_spacing_m * rng_.uniform(0.6, 1.4);
        }
      }
      if (f.log_pile_spacing_m > 0) {
        double s = rng_.uniform(0.2, 1.0) * std::min(f.log_pile_spacing_m, road->length() * 0.5);
        while (s < road->length() - 10) {
          const RoadPoint rp = road->at(s);
          const double side = rng_.chance(0.5) ? 1.0 : -1.0;
          const Eigen::Vector2d n(-std::sin(rp.heading), std::cos(rp.heading));
          const Eigen::Vector2d c = rp.p + side * (half + kShoulder + 1.6) * n;
          if (!excluded(discs_, c, 3.0)) {
            add(ObjectKind::kLogPile, c, rp.heading + rng_.normal(0, 0.05), 1.0f, 1.0f, tint(rng_, 0.04, 0.04, 0.04));
            discs_.push_back({c, 3.2});
          }
          s += f.log_pile_spacing_m * rng_.uniform(0.6, 1.4);
        }
      }
    }
  }

  // Walks a grid of `cell` metres over `box`, one jittered candidate per cell, and calls
  // place(p, u, nearest_road, edge) for those within `reach` of a road; `edge` is the distance
  // from the gravel edge. Every cell draws exactly kDraws uniforms (u[0], u[1] jitter the point)
  // whether or not it is placed, so one cell's outcome never shifts the next cell's numbers.
  template <std::size_t kDraws, typename Place>
  void jittered_cells(const Eigen::AlignedBox2d& box, double cell, double reach, Place place) {
    for (double gy = box.min().y(); gy < box.max().y(); gy += cell) {
      for (double gx = box.min().x(); gx < box.max().x(); gx += cell) {
        double u[kDraws];
        for (double& v : u) v = rng_.uniform();
        const Eigen::Vector2d p(gx + u[0] * cell, gy + u[1] * cell);
        if (w_.distance_to_road(p.x(), p.y()) > reach) continue;
        const NearestRoad near = w_.roads.nearest(p);
        const double half = near.road >= 0 ? w_.roads.roads()[static_cast<std::size_t>(near.road)].width_m * 0.5 : 0;
        place(p, static_cast<const double*>(u), near, near.distance - half);  // edge: infinity far from roads
      }
    }
  }

  void trees() {
    const ForestParams& f = w_.params.forest;
    if (f.tree_density <= 0) return;
    const std::uint32_t s_density = rng_.next_u32(), s_clearing = rng_.next_u32(), s_age = rng_.next_u32();
    const std::uint32_t s_species[3] = {rng_.next_u32(), rng_.next_u32(), rng_.next_u32()};
    const Eigen::AlignedBox2d box(w_.terrain.origin(), w_.terrain.origin() + w_.terrain.extent());
    const float clearing_threshold = quantile(s_clearing, 110.0, box, f.clearings, rng_);
    const double oversample = 1.6;
    const double cell = 1.0 / std::sqrt(f.tree_density * oversample);
    const double margin = w_.params.terrain.margin_m;
    const double weights[3] = {f.spruce, f.pine, f.birch};
    jittered_cells<8>(box, cell, margin, [&](const Eigen::Vector2d& p, const double* u, const NearestRoad& near, double edge) {
      if (edge < f.clearance_m + 1.5 * u[2]) return;
      if (excluded(discs_, p)) return;
      const float fx = static_cast<float>(p.x()), fy = static_cast<float>(p.y());
      const double clearing = fbm(fx / 110.0f, fy / 110.0f, s_clearing, 3);
      const double open = 1.0 - smoothstep(clearing_threshold - 0.06, clearing_threshold + 0.06, clearing);
      const double density = std::clamp(0.8 + 0.7 * fbm(fx / 70.0f, fy / 70.0f, s_density, 3), 0.15, 1.4);
      bool sapling = false;
      if (open > 0.5) {
        if (u[3] > 0.12 * density) return;  // a clearing: only young trees, sparse
        sapling = true;
      } else if (u[3] * oversample > density * (1.0 - open)) {
        return;
      }
      // Species: patchy mixes; birch likes the road edges.
      double wsp[3];
      double total = 0;
      for (int k = 0; k < 3; ++k) {
        const double patch = fbm(fx / 90.0f, fy / 90.0f, s_species[k], 2);
        wsp[k] = weights[k] * std::max(0.0, 1.0 + 1.6 * patch + (k == 2 && edge < 12.0 ? 0.8 : 0.0));
        total += wsp[k];
      }
      if (total <= 0) return;
      int species = 0;
      double pick = u[4] * total;
      while (species < 2 && pick >= wsp[species]) pick -= wsp[species++];
      const double age = std::clamp(0.55 + 0.9 * fbm(fx / 80.0f, fy / 80.0f, s_age, 2) + 0.5 * (u[5] - 0.5), 0.0, 1.0);
      double height = f.tree_height_min_m + (f.tree_height_max_m - f.tree_height_min_m) * age;
      if (sapling) height = 1.5 + 3.0 * u[5];
      const auto kind = static_cast<ObjectKind>(species);
      double width = height * (0.85 + 0.3 * u[6]);
      // Low branches must not reach over the road to the camera: roadside trees are narrower
      // (as if pruned), or left out when that would make them too thin.
      const double crown_bottom[3] = {0.08, 0.7, 0.38};  // fraction of the height
      const double crown_radius[3] = {0.17, 0.16, 0.17};  // fraction of the width
      if (crown_bottom[species] * height < 4.5 && near.road >= 0) {
        const double room = near.distance - 2.2;
        if (crown_radius[species] * width > room) {
          const double narrower = room / crown_radius[species];
          if (narrower < 0.6 * width) return;
          width = narrower;
        }
      }
      const double z = w_.terrain.height_at(p.x(), p.y()) - 0.15;
      const auto variant = static_cast<std::uint8_t>(std::min(kVariants[static_cast<std::size_t>(species)] - 1,
                                                              static_cast<int>(u[7] * kVariants[static_cast<std::size_t>(species)])));
      std::array<std::uint8_t, 4> t = species == 2 ? tint(rng_, 0.08, 0.06, 0.08) : tint(rng_, 0.05, 0.07, 0.06);
      ObjectInstance& inst = add(kind, p, u[6] * 2 * kPi, static_cast<float>(width), static_cast<float>(height), t);
      inst.position.z() = static_cast<float>(z);
      inst.variant = variant;
    });
  }

  void undergrowth() {
    const ForestParams& f = w_.params.forest;
    if (f.undergrowth_density <= 0) return;
    const std::uint32_t s_density = rng_.next_u32();
    const Eigen::AlignedBox2d box(w_.terrain.origin(), w_.terrain.origin() + w_.terrain.extent());
    const double cell = 1.0 / std::sqrt(f.undergrowth_density);
    const double reach = std::min(70.0, w_.params.terrain.margin_m);  // undergrowth is only seen close
    jittered_cells<6>(box, cell, reach, [&](const Eigen::Vector2d& p, const double* u, const NearestRoad& /*near*/, double edge) {
      if (edge < 0.5) return;
      if (excluded(discs_, p, -0.5)) return;
      const float fx = static_cast<float>(p.x()), fy = static_cast<float>(p.y());
      const double density = std::clamp(0.6 + 0.8 * fbm(fx / 25.0f, fy / 25.0f, s_density, 2), 0.1, 1.0);
      if (u[2] > density) return;
      ObjectKind kind;
      double size;
      if (edge < 5.0) {  // road verge: grass and some bushes
        kind = u[3] < 0.6 ? ObjectKind::kGrass : (u[3] < 0.8 ? ObjectKind::kFern : ObjectKind::kBush);
      } else {
        kind = u[3] < 0.45 ? ObjectKind::kFern : (u[3] < 0.75 ? ObjectKind::kBush : ObjectKind::kGrass);
      }
      switch (kind) {
        case ObjectKind::kBush: size = 0.6 + 0.9 * u[4]; break;
        case ObjectKind::kFern: size = 0.5 + 0.6 * u[4]; break;
        default: size = 0.35 + 0.4 * u[4]; break;
      }
      const double z = w_.terrain.height_at(p.x(), p.y()) - 0.05;
      ObjectInstance& inst = add(kind, p, u[5] * 2 * kPi, static_cast<float>(size * (0.8 + 0.4 * u[5])),
                                 static_cast<float>(size), tint(rng_, 0.07, 0.08, 0.07));
      inst.position.z() = static_cast<float>(z);
      inst.variant = static_cast<std::uint8_t>(u[4] * 7.0) % kVariants[static_cast<std::size_t>(kind)];
    });
  }

  void scattered(ObjectKind kind, double density) {
    if (density <= 0) return;
    const Eigen::AlignedBox2d box(w_.terrain.origin(), w_.terrain.origin() + w_.terrain.extent());
    const double cell = 1.0 / std::sqrt(density);
    const double reach = std::min(120.0, w_.params.terrain.margin_m);
    jittered_cells<6>(box, cell, reach, [&](const Eigen::Vector2d& p, const double* u, const NearestRoad& /*near*/, double edge) {
      double size = 1.0;
      if (kind == ObjectKind::kRock) {
        size = std::min(3.0, 0.3 + 0.45 * -std::log(1.0 - u[2]));  // many small stones, few boulders
      } else {
        size = 0.8 + 0.5 * u[2];
      }
      if (edge < kShoulder + size + 0.3) return;
      if (excluded(discs_, p, size)) return;
      const double ground = w_.terrain.height_at(p.x(), p.y());
      ObjectInstance* inst;
      if (kind == ObjectKind::kRock) {
        inst = &add(kind, p, u[3] * 2 * kPi, static_cast<float>(size), static_cast<float>(size * (0.55 + 0.35 * u[4])),
                    tint(rng_, 0.04, 0.04, 0.04));
        inst->position.z() = static_cast<float>(ground - 0.25 * size);
      } else {
        inst = &add(kind, p, u[3] * 2 * kPi, static_cast<float>(size), static_cast<float>(0.8 + 0.5 * u[4]),
                    tint(rng_, 0.05, 0.05, 0.05));
        inst->position.z() = static_cast<float>(ground - 0.05);
      }
      inst->variant = static_cast<std::uint8_t>(u[5] * kVariants[static_cast<std::size_t>(kind)]);
    });
  }

  void markers() {
    const MarkerParams& m = w_.params.markers;
    const Road& road = w_.roads.main();
    for (int i = 0; i < m.count; ++i) {
      const RoadPoint rp = road.at(road.length() * (i + 0.5) / m.count);
      const double side = i % 2 == 0 ? 1.0 : -1.0;
      const Eigen::Vector2d n(-std::sin(rp.heading), std::cos(rp.heading));
      const Eigen::Vector2d p = rp.p + side * rng_.uniform(m.lateral_min_m, m.lateral_max_m) * n;
      const double z = w_.terrain.height_at(p.x(), p.y()) + rng_.uniform(m.height_min_m, m.height_max_m);
      w_.markers.emplace_back(p.x(), p.y(), z);
      ObjectInstance& inst = add(ObjectKind::kMarker, p, 0, static_cast<float>(m.radius_m), static_cast<float>(m.radius_m),
                                 {128, 128, 128, 255});
      inst.position.z() = static_cast<float>(z);
    }
  }

  // Ambient occlusion: a tree among many neighbours is darker than a lone one.
  void occlusion() {
    const double cell = 4.0;
    const Eigen::Vector2d o = w_.terrain.origin();
    const int nx = static_cast<int>(w_.terrain.extent().x() / cell) + 1;
    const int ny = static_cast<int>(w_.terrain.extent().y() / cell) + 1;
    std::vector<int> count(static_cast<std::size_t>(nx) * ny, 0);
    auto index = [&](const Eigen::Vector3f& p) {
      const int i = std::clamp(static_cast<int>((p.x() - o.x()) / cell), 0, nx - 1);
      const int j = std::clamp(static_cast<int>((p.y() - o.y()) / cell), 0, ny - 1);
      return std::pair(i, j);
    };
    for (const ObjectInstance& inst : w_.objects) {
      if (!is_tree(inst.kind)) continue;
      auto [i, j] = index(inst.position);
      ++count[static_cast<std::size_t>(j) * nx + i];
    }
    for (ObjectInstance& inst : w_.objects) {
      if (inst.kind == ObjectKind::kMarker || inst.kind >= ObjectKind::kCabin) continue;
      auto [i, j] = index(inst.position);
      int n = 0;
      for (int dj = -1; dj <= 1; ++dj) {
        for (int di = -1; di <= 1; ++di) {
          const int a = std::clamp(i + di, 0, nx - 1), b = std::clamp(j + dj, 0, ny - 1);
          n += count[static_cast<std::size_t>(b) * nx + a];
        }
      }
      const double ao = std::clamp(1.05 - 0.035 * n, 0.55, 1.0);
      inst.tint[3] = static_cast<std::uint8_t>(255 * ao);
    }
  }

 private:
  ObjectInstance& add(ObjectKind kind, const Eigen::Vector2d& p, double yaw, float sxy, float sz,
                      std::array<std::uint8_t, 4> t) {
    ObjectInstance inst;
    inst.kind = kind;
    inst.position = Eigen::Vector3f(static_cast<float>(p.x()), static_cast<float>(p.y()),
                                    static_cast<float>(w_.terrain.height_at(p.x(), p.y())));
    inst.yaw = static_cast<float>(yaw);
    inst.scale_xy = sxy;
    inst.scale_z = sz;
    inst.tint = t;
    w_.objects.push_back(inst);
    return w_.objects.back();
  }

  void place_landmark(const Road& road, double s, double half) {
    const RoadPoint rp = road.at(s);
    const double side = rng_.chance(0.5) ? 1.0 : -1.0;
    const Eigen::Vector2d n(-std::sin(rp.heading), std::cos(rp.heading));
    const int type = rng_.uniform_int(0, 2);
    if (type == 0) {  // a red cabin facing the road
      const Eigen::Vector2d c = rp.p + side * (half + 10.0) * n;
      if (excluded(discs_, c, 7.0)) return;
      add(ObjectKind::kCabin, c, rp.heading + (side > 0 ? 0.0 : kPi) + rng_.normal(0, 0.1), 1, 1, tint(rng_, 0.04, 0.03, 0.03));
      flatten_base(c);
      discs_.push_back({c, 7.5});
    } else if (type == 1) {  // a sign post at the verge, its board turned to the traffic
      const Eigen::Vector2d c = rp.p + side * (half + kShoulder + 0.4) * n;
      if (excluded(discs_, c, 1.0)) return;
      add(ObjectKind::kSignPost, c, rp.heading + kPi / 2 + rng_.normal(0, 0.15), 1, 1, tint(rng_, 0.03, 0.03, 0.03))
          .variant = static_cast<std::uint8_t>(rng_.uniform_int(0, kVariants[static_cast<int>(ObjectKind::kSignPost)] - 1));
      discs_.push_back({c, 1.2});
    } else {  // a hunting tower at the forest edge, looking across the road
      const Eigen::Vector2d c = rp.p + side * (half + 9.0 + rng_.uniform(0, 6)) * n;
      if (excluded(discs_, c, 5.0)) return;
      add(ObjectKind::kTower, c, rp.heading + (side > 0 ? -kPi / 2 : kPi / 2), 1, 1, tint(rng_, 0.04, 0.04, 0.04));
      discs_.push_back({c, 5.0});
    }
  }

  // Cabins stand level: their base sits at the lowest ground under the footprint, so no corner floats.
  void flatten_base(const Eigen::Vector2d& c) {
    double low = 1e9;
    for (int k = 0; k < 16; ++k) {
      const double a = k * kPi / 8;
      low = std::min(low, w_.terrain.height_at(c.x() + 3.5 * std::cos(a), c.y() + 3.5 * std::sin(a)));
    }
    w_.objects.back().position.z() = static_cast<float>(low - 0.05);
  }

  World& w_;
  Rng rng_;
  std::vector<Disc> discs_;
};

}  // namespace

Eigen::Vector3d Environment::sun_direction() const {
  const double el = sun_elevation_deg * kPi / 180.0;
  const double az = sun_azimuth_deg * kPi / 180.0;
  return {std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el)};
}

double World::distance_to_road(double x, double y) const {
  const Eigen::Vector2d o = terrain.origin();
  const int i = static_cast<int>((x - o.x()) / kRoadDistanceCell);
  const int j = static_cast<int>((y - o.y()) / kRoadDistanceCell);
  if (i < 0 || j < 0 || i >= road_distance_nx || j >= road_distance_ny) return 1e9;
  return road_distance[static_cast<std::size_t>(j) * road_distance_nx + i];
}

int World::pass_at(double t) const {
  const auto& passes = route.passes();
  int k = 0;
  while (k + 1 < static_cast<int>(passes.size()) && t >= passes[static_cast<std::size_t>(k) + 1].t_begin) ++k;
  return k;
}

Environment World::environment_at(double t) const {
  const int k = pass_at(t);
  Environment env = environments[static_cast<std::size_t>(k)];
  const double since = t - route.passes()[static_cast<std::size_t>(k)].t_begin;
  const double transition = params.environment.transition_s;
  if (k > 0 && transition > 0 && since < transition) {
    const Environment& prev = environments[static_cast<std::size_t>(k) - 1];
    const double a = smoothstep(0.0, transition, since);
    env.fog_density = prev.fog_density + a * (env.fog_density - prev.fog_density);
    env.exposure = prev.exposure + a * (env.exposure - prev.exposure);
    env.cloud_cover = prev.cloud_cover + a * (env.cloud_cover - prev.cloud_cover);
    env.wetness = prev.wetness + a * (env.wetness - prev.wetness);
    env.snow = prev.snow + a * (env.snow - prev.snow);
    env.autumn = prev.autumn + a * (env.autumn - prev.autumn);
  }
  return env;
}

Result<World> World::generate(const WorldParams& params, std::uint64_t seed) {
  World w;
  w.params = params;
  w.seed = seed;
  const BaseTerrain base(params.terrain, seed);
  auto roads = RoadNetwork::generate(params.road, base, Rng(seed, kStreamRoads));
  if (!roads.ok()) return roads.error();
  w.roads = std::move(*roads);
  const double margin = params.terrain.margin_m;
  const Eigen::Vector2d lo = w.roads.bounds().min() - Eigen::Vector2d(margin, margin);
  const Eigen::Vector2d hi = w.roads.bounds().max() + Eigen::Vector2d(margin, margin);
  w.terrain = Heightfield::build(base, w.roads, lo, hi, params.terrain.cell_m);

  // Coarse distance to the roads.
  w.road_distance_nx = static_cast<int>(w.terrain.extent().x() / kRoadDistanceCell) + 1;
  w.road_distance_ny = static_cast<int>(w.terrain.extent().y() / kRoadDistanceCell) + 1;
  w.road_distance.assign(static_cast<std::size_t>(w.road_distance_nx) * w.road_distance_ny, 1e9f);
  const double reach = margin + 2 * kRoadDistanceCell;
  const auto r_cells = static_cast<int>(std::ceil(reach / kRoadDistanceCell));
  for (const Road& road : w.roads.roads()) {
    for (std::size_t k = 0; k < road.points.size(); k += 8) {
      const Eigen::Vector2d p = road.points[k].p;
      const int ci = static_cast<int>((p.x() - lo.x()) / kRoadDistanceCell);
      const int cj = static_cast<int>((p.y() - lo.y()) / kRoadDistanceCell);
      for (int j = std::max(0, cj - r_cells); j <= std::min(w.road_distance_ny - 1, cj + r_cells); ++j) {
        for (int i = std::max(0, ci - r_cells); i <= std::min(w.road_distance_nx - 1, ci + r_cells); ++i) {
          const Eigen::Vector2d c = w.terrain.origin() + Eigen::Vector2d((i + 0.5) * kRoadDistanceCell, (j + 0.5) * kRoadDistanceCell);
          float& d = w.road_distance[static_cast<std::size_t>(j) * w.road_distance_nx + i];
          d = std::min(d, static_cast<float>((c - p).norm()));
        }
      }
    }
  }

  auto route = Route::plan(w.roads, params.route, Rng(seed, kStreamRoute));
  if (!route.ok()) return route.error();
  w.route = std::move(*route);

  Placer placer(w, Rng(seed, kStreamForest));
  placer.landmarks_and_piles();
  placer.markers();
  placer.trees();
  placer.scattered(ObjectKind::kRock, params.forest.rock_density);
  placer.scattered(ObjectKind::kStump, params.forest.stump_density);
  placer.undergrowth();
  placer.occlusion();

  Rng env_rng(seed, kStreamEnvironment);
  const EnvironmentParams& e = params.environment;
  for (std::size_t k = 0; k < w.route.passes().size(); ++k) {
    Environment env;
    env.sun_elevation_deg = env_rng.uniform(e.sun_elevation_deg[0], e.sun_elevation_deg[1]);
    env.sun_azimuth_deg = env_rng.uniform(e.sun_azimuth_deg[0], e.sun_azimuth_deg[1]);
    env.fog_density = env_rng.uniform(e.fog_density[0], e.fog_density[1]);
    env.exposure = env_rng.uniform(e.exposure[0], e.exposure[1]);
    env.cloud_cover = env_rng.uniform(0.15, 0.75);
    w.environments.push_back(env);
  }
  for (std::size_t k = 0; k < w.environments.size(); ++k) w.environments[k].pass = static_cast<int>(k);
  if (params.forest.log_pile_presence < 1.0) {
    Rng presence(seed, kStreamPresence);
    for (ObjectInstance& inst : w.objects) {
      if (inst.kind != ObjectKind::kLogPile) continue;
      for (std::size_t k = 0; k < w.environments.size() && k < 32; ++k) {
        if (!presence.chance(params.forest.log_pile_presence)) inst.absent_passes |= 1U << k;
      }
    }
  }
  Rng look_rng(seed, kStreamAppearance);
  for (Environment& env : w.environments) {
    env.wetness = look_rng.uniform(e.wetness[0], e.wetness[1]);
    env.snow = look_rng.uniform(e.snow[0], e.snow[1]);
    env.autumn = look_rng.uniform(e.autumn[0], e.autumn[1]);
  }
  return w;
}

}  // namespace retrace::tools::synth
