#include "tools/synth/world_params.h"

#include <algorithm>
#include <cmath>
#include <sstream>

#include <fmt/format.h>
#include <fmt/ranges.h>

#include "tools/synth/embedded_presets.h"
#include "tools/synth/random.h"

namespace retrace::tools::synth {

using platform::ConfigTable;
using platform::Error;
using platform::make_error;
using platform::Result;
using platform::Status;

namespace {

#define SYNTH_TRY(expr)                         \
  do {                                          \
    auto status_ = (expr);                      \
    if (!status_.ok()) return status_.error();  \
  } while (false)

Status number(const ConfigTable& t, std::string_view key, double& out, double lo, double hi) {
  SYNTH_TRY(t.get(key, out));
  if (!std::isfinite(out) || out < lo || out > hi) {
    return make_error("{}: key '{}': expected a number in [{}, {}], got {}", t.where(key), t.path(key), lo, hi, out);
  }
  return {};
}

Status integer(const ConfigTable& t, std::string_view key, int& out, int lo, int hi) {
  SYNTH_TRY(t.get(key, out));
  if (out < lo || out > hi) {
    return make_error("{}: key '{}': expected an integer in [{}, {}], got {}", t.where(key), t.path(key), lo, hi, out);
  }
  return {};
}

// A camera's lens and its field of view across the image width: "pinhole" up to 150 degrees, or
// "fisheye" (equidistant, rendered through a cube map: docs/synth.md) from 60 to 240 degrees.
Status lens(const ConfigTable& t, std::string& kind, double& hfov_deg) {
  SYNTH_TRY(t.get("lens", kind));
  if (kind != "pinhole" && kind != "fisheye") {
    return make_error("{}: key '{}': expected \"pinhole\" or \"fisheye\", got '{}'", t.where("lens"),
                      t.path("lens"), kind);
  }
  return kind == "fisheye" ? number(t, "hfov_deg", hfov_deg, 60.0, 240.0)
                           : number(t, "hfov_deg", hfov_deg, 20.0, 150.0);
}

// A [min, max] pair inside [lo, hi].
Status range(const ConfigTable& t, std::string_view key, std::vector<double>& out, double lo, double hi) {
  SYNTH_TRY(t.get(key, out));
  if (out.size() != 2 || !std::isfinite(out[0]) || !std::isfinite(out[1]) || out[0] > out[1] || out[0] < lo ||
      out[1] > hi) {
    return make_error("{}: key '{}': expected [min, max] with {} <= min <= max <= {}, got [{}]", t.where(key),
                      t.path(key), lo, hi, fmt::join(out, ", "));
  }
  return {};
}

Result<ConfigTable> section(const ConfigTable& root, std::string_view key,
                            std::initializer_list<std::string_view> known) {
  auto table = root.table(key);
  if (!table.ok()) return table.error();
  SYNTH_TRY(table->reject_unknown(known));
  return table;
}

Status parse_terrain(const ConfigTable& root, TerrainParams& p) {
  auto t = section(root, "terrain",
                   {"relief_m", "hill_wavelength_m", "roughness_m", "margin_m", "cell_m", "ground_detail"});
  if (!t.ok()) return t.error();
  SYNTH_TRY(number(*t, "relief_m", p.relief_m, 0.0, 60.0));
  SYNTH_TRY(number(*t, "hill_wavelength_m", p.hill_wavelength_m, 20.0, 5000.0));
  SYNTH_TRY(number(*t, "roughness_m", p.roughness_m, 0.0, 3.0));
  SYNTH_TRY(number(*t, "margin_m", p.margin_m, 20.0, 600.0));
  SYNTH_TRY(number(*t, "cell_m", p.cell_m, 0.5, 8.0));
  SYNTH_TRY(number(*t, "ground_detail", p.ground_detail, 0.0, 1.0));
  return {};
}

Status parse_road(const ConfigTable& root, RoadParams& p) {
  auto t = section(root, "road", {"main_length_m", "curviness", "width_m", "branch_length_m", "branch_at",
                                  "branch_angle_deg", "loop_radius_m"});
  if (!t.ok()) return t.error();
  SYNTH_TRY(number(*t, "main_length_m", p.main_length_m, 10.0, 20000.0));
  SYNTH_TRY(number(*t, "curviness", p.curviness, 0.0, 1.0));
  SYNTH_TRY(number(*t, "width_m", p.width_m, 2.5, 10.0));
  SYNTH_TRY(number(*t, "branch_length_m", p.branch_length_m, 0.0, 20000.0));
  SYNTH_TRY(number(*t, "branch_at", p.branch_at, 0.05, 0.95));
  SYNTH_TRY(number(*t, "branch_angle_deg", p.branch_angle_deg, 25.0, 90.0));
  SYNTH_TRY(number(*t, "loop_radius_m", p.loop_radius_m, 3.0, 30.0));
  if (p.branch_length_m > 0 && p.branch_length_m < 30.0) {
    return make_error("{}: key '{}': a branch must be 0 (none) or at least 30 m long, got {}",
                      t->where("branch_length_m"), t->path("branch_length_m"), p.branch_length_m);
  }
  return {};
}

Status parse_forest(const ConfigTable& root, ForestParams& p) {
  auto t = section(root, "forest",
                   {"tree_density", "spruce", "pine", "birch", "tree_height_min_m", "tree_height_max_m",
                    "clearance_m", "clearings", "undergrowth_density", "rock_density", "stump_density",
                    "log_pile_spacing_m", "log_pile_presence", "landmark_spacing_m"});
  if (!t.ok()) return t.error();
  SYNTH_TRY(number(*t, "tree_density", p.tree_density, 0.0, 0.5));
  SYNTH_TRY(number(*t, "spruce", p.spruce, 0.0, 1e3));
  SYNTH_TRY(number(*t, "pine", p.pine, 0.0, 1e3));
  SYNTH_TRY(number(*t, "birch", p.birch, 0.0, 1e3));
  SYNTH_TRY(number(*t, "tree_height_min_m", p.tree_height_min_m, 2.0, 50.0));
  SYNTH_TRY(number(*t, "tree_height_max_m", p.tree_height_max_m, 2.0, 50.0));
  SYNTH_TRY(number(*t, "clearance_m", p.clearance_m, 0.5, 50.0));
  SYNTH_TRY(number(*t, "clearings", p.clearings, 0.0, 0.9));
  SYNTH_TRY(number(*t, "undergrowth_density", p.undergrowth_density, 0.0, 5.0));
  SYNTH_TRY(number(*t, "rock_density", p.rock_density, 0.0, 0.5));
  SYNTH_TRY(number(*t, "stump_density", p.stump_density, 0.0, 0.5));
  SYNTH_TRY(number(*t, "log_pile_spacing_m", p.log_pile_spacing_m, 0.0, 1e5));
  SYNTH_TRY(number(*t, "log_pile_presence", p.log_pile_presence, 0.0, 1.0));
  SYNTH_TRY(number(*t, "landmark_spacing_m", p.landmark_spacing_m, 0.0, 1e5));
  if (p.tree_density > 0 && p.spruce + p.pine + p.birch <= 0) {
    return make_error("{}: keys 'forest.spruce', 'forest.pine', 'forest.birch': at least one species needs a "
                      "positive weight when forest.tree_density > 0", t->where());
  }
  if (p.tree_height_min_m > p.tree_height_max_m) {
    return make_error("{}: key '{}': must not exceed forest.tree_height_max_m ({}), got {}",
                      t->where("tree_height_min_m"), t->path("tree_height_min_m"), p.tree_height_max_m,
                      p.tree_height_min_m);
  }
  return {};
}

Status parse_route(const ConfigTable& root, RouteParams& p, const RoadParams& road) {
  auto t = section(root, "route", {"legs", "speed_min_mps", "speed_max_mps", "lateral_accel_mps2", "stops_per_km",
                                   "stop_min_s", "stop_max_s", "lateral_wander_m"});
  if (!t.ok()) return t.error();
  SYNTH_TRY(t->get("legs", p.legs));
  SYNTH_TRY(number(*t, "speed_min_mps", p.speed_min_mps, 0.1, 20.0));
  SYNTH_TRY(number(*t, "speed_max_mps", p.speed_max_mps, 0.1, 20.0));
  SYNTH_TRY(number(*t, "lateral_accel_mps2", p.lateral_accel_mps2, 0.1, 5.0));
  SYNTH_TRY(number(*t, "stops_per_km", p.stops_per_km, 0.0, 100.0));
  SYNTH_TRY(number(*t, "stop_min_s", p.stop_min_s, 0.0, 600.0));
  SYNTH_TRY(number(*t, "stop_max_s", p.stop_max_s, 0.0, 600.0));
  SYNTH_TRY(number(*t, "lateral_wander_m", p.lateral_wander_m, 0.0, 1.0));
  if (p.speed_min_mps > p.speed_max_mps) {
    return make_error("{}: key '{}': must not exceed route.speed_max_mps ({}), got {}", t->where("speed_min_mps"),
                      t->path("speed_min_mps"), p.speed_max_mps, p.speed_min_mps);
  }
  if (p.stop_min_s > p.stop_max_s) {
    return make_error("{}: key '{}': must not exceed route.stop_max_s ({}), got {}", t->where("stop_min_s"),
                      t->path("stop_min_s"), p.stop_max_s, p.stop_min_s);
  }
  if (p.legs.size() < 2) {
    return make_error("{}: key '{}': needs at least two road ends (where to start and where to go), got {}",
                      t->where("legs"), t->path("legs"), p.legs.size());
  }
  for (std::size_t i = 0; i < p.legs.size(); ++i) {
    const std::string& leg = p.legs[i];
    if (leg != "start" && leg != "end" && leg != "branch") {
      return make_error("{}: key '{}': element {} is '{}', expected \"start\", \"end\" or \"branch\"", t->where("legs"),
                        t->path("legs"), i, leg);
    }
    if (leg == "branch" && road.branch_length_m <= 0) {
      return make_error("{}: key '{}': element {} is \"branch\" but road.branch_length_m is 0 (no branch)",
                        t->where("legs"), t->path("legs"), i);
    }
    if (i > 0 && leg == p.legs[i - 1]) {
      return make_error("{}: key '{}': elements {} and {} are both '{}'; consecutive road ends must differ",
                        t->where("legs"), t->path("legs"), i - 1, i, leg);
    }
    if (i > 0 && ((leg == "end" && p.legs[i - 1] == "branch") || (leg == "branch" && p.legs[i - 1] == "end"))) {
      return make_error("{}: key '{}': elements {} and {} go between \"end\" and \"branch\", which would turn back "
                        "sharply at the junction (the branch leaves the main road towards its end); go via \"start\"",
                        t->where("legs"), t->path("legs"), i - 1, i);
    }
  }
  return {};
}

Status parse_camera(const ConfigTable& root, CameraParams& p) {
  auto t = section(root, "camera",
                   {"width", "height", "lens", "hfov_deg", "fps", "baseline_m", "height_m", "forward_m",
                    "pitch_deg", "jitter_deg", "jitter_m", "max_frames"});
  if (!t.ok()) return t.error();
  SYNTH_TRY(integer(*t, "width", p.width, 32, 4096));
  SYNTH_TRY(integer(*t, "height", p.height, 32, 4096));
  SYNTH_TRY(lens(*t, p.lens, p.hfov_deg));
  SYNTH_TRY(number(*t, "fps", p.fps, 0.5, 120.0));
  SYNTH_TRY(number(*t, "baseline_m", p.baseline_m, 0.01, 3.0));
  SYNTH_TRY(number(*t, "height_m", p.height_m, 0.3, 10.0));
  SYNTH_TRY(number(*t, "forward_m", p.forward_m, -5.0, 10.0));
  SYNTH_TRY(number(*t, "pitch_deg", p.pitch_deg, -30.0, 45.0));
  SYNTH_TRY(number(*t, "jitter_deg", p.jitter_deg, 0.0, 5.0));
  SYNTH_TRY(number(*t, "jitter_m", p.jitter_m, 0.0, 0.2));
  SYNTH_TRY(integer(*t, "max_frames", p.max_frames, 0, 100'000'000));
  return {};
}

Status parse_extra_cameras(const ConfigTable& root, std::vector<ExtraCameraParams>& out) {
  auto tables = root.tables("cameras");
  if (!tables.ok()) return tables.error();
  for (const ConfigTable& t : *tables) {
    SYNTH_TRY(t.reject_unknown(
        {"name", "lens", "hfov_deg", "forward_m", "lateral_m", "height_m", "yaw_deg", "pitch_deg"}));
    ExtraCameraParams p;
    SYNTH_TRY(t.get("name", p.name));
    const bool taken = p.name == "left" || p.name == "right" ||
                       std::ranges::any_of(out, [&](const ExtraCameraParams& c) { return c.name == p.name; });
    if (p.name.empty() || taken) {
      return make_error(
          "{}: key '{}': expected a camera name other than \"left\", \"right\" and the other "
          "[[cameras]], got '{}'",
          t.where("name"), t.path("name"), p.name);
    }
    SYNTH_TRY(lens(t, p.lens, p.hfov_deg));
    SYNTH_TRY(number(t, "forward_m", p.forward_m, -10.0, 10.0));
    SYNTH_TRY(number(t, "lateral_m", p.lateral_m, -3.0, 3.0));
    SYNTH_TRY(number(t, "height_m", p.height_m, 0.3, 10.0));
    SYNTH_TRY(number(t, "yaw_deg", p.yaw_deg, -360.0, 360.0));
    SYNTH_TRY(number(t, "pitch_deg", p.pitch_deg, -30.0, 45.0));
    out.push_back(std::move(p));
  }
  return {};
}

Status parse_environment(const ConfigTable& root, EnvironmentParams& p) {
  auto t = section(root, "environment",
                   {"sun_elevation_deg", "sun_azimuth_deg", "fog_density", "exposure", "transition_s",
                    "view_distance_m", "wetness", "snow", "autumn"});
  if (!t.ok()) return t.error();
  SYNTH_TRY(range(*t, "sun_elevation_deg", p.sun_elevation_deg, 5.0, 90.0));
  SYNTH_TRY(range(*t, "sun_azimuth_deg", p.sun_azimuth_deg, -360.0, 720.0));
  SYNTH_TRY(range(*t, "fog_density", p.fog_density, 0.0, 0.2));
  SYNTH_TRY(range(*t, "exposure", p.exposure, 0.2, 4.0));
  SYNTH_TRY(number(*t, "transition_s", p.transition_s, 0.0, 120.0));
  SYNTH_TRY(number(*t, "view_distance_m", p.view_distance_m, 20.0, 2000.0));
  SYNTH_TRY(range(*t, "wetness", p.wetness, 0.0, 1.0));
  SYNTH_TRY(range(*t, "snow", p.snow, 0.0, 1.0));
  SYNTH_TRY(range(*t, "autumn", p.autumn, 0.0, 1.0));
  return {};
}

Status parse_sensor(const ConfigTable& root, SensorParams& p) {
  auto t = section(root, "sensor", {"noise_sigma", "blur_px_per_mps", "jpeg_quality"});
  if (!t.ok()) return t.error();
  SYNTH_TRY(number(*t, "noise_sigma", p.noise_sigma, 0.0, 40.0));
  SYNTH_TRY(number(*t, "blur_px_per_mps", p.blur_px_per_mps, 0.0, 5.0));
  SYNTH_TRY(integer(*t, "jpeg_quality", p.jpeg_quality, 0, 100));
  return {};
}

Status parse_odometry(const ConfigTable& root, OdometryParams& p) {
  auto t = section(root, "odometry", {"rate_hz", "speed_scale", "speed_noise_mps", "slip_per_km", "slip_max",
                                      "yaw_rate_noise_rad_s", "yaw_rate_bias_rad_s", "ccvs_source", "vdc2_source"});
  if (!t.ok()) return t.error();
  SYNTH_TRY(number(*t, "rate_hz", p.rate_hz, 1.0, 1000.0));
  SYNTH_TRY(number(*t, "speed_scale", p.speed_scale, 0.5, 1.5));
  SYNTH_TRY(number(*t, "speed_noise_mps", p.speed_noise_mps, 0.0, 2.0));
  SYNTH_TRY(number(*t, "slip_per_km", p.slip_per_km, 0.0, 1000.0));
  SYNTH_TRY(number(*t, "slip_max", p.slip_max, 0.0, 1.0));
  SYNTH_TRY(number(*t, "yaw_rate_noise_rad_s", p.yaw_rate_noise_rad_s, 0.0, 1.0));
  SYNTH_TRY(number(*t, "yaw_rate_bias_rad_s", p.yaw_rate_bias_rad_s, -1.0, 1.0));
  SYNTH_TRY(integer(*t, "ccvs_source", p.ccvs_source, 0, 253));
  SYNTH_TRY(integer(*t, "vdc2_source", p.vdc2_source, 0, 253));
  return {};
}

Status parse_markers(const ConfigTable& root, MarkerParams& p) {
  auto t = section(root, "markers", {"count", "radius_m", "lateral_min_m", "lateral_max_m", "height_min_m",
                                     "height_max_m"});
  if (!t.ok()) return t.error();
  SYNTH_TRY(integer(*t, "count", p.count, 0, 100000));
  SYNTH_TRY(number(*t, "radius_m", p.radius_m, 0.01, 2.0));
  SYNTH_TRY(number(*t, "lateral_min_m", p.lateral_min_m, 0.0, 100.0));
  SYNTH_TRY(number(*t, "lateral_max_m", p.lateral_max_m, 0.0, 100.0));
  SYNTH_TRY(number(*t, "height_min_m", p.height_min_m, 0.0, 50.0));
  SYNTH_TRY(number(*t, "height_max_m", p.height_max_m, 0.0, 50.0));
  if (p.lateral_min_m > p.lateral_max_m || p.height_min_m > p.height_max_m) {
    return make_error("{}: table 'markers': the *_min_m values must not exceed the *_max_m values", t->where());
  }
  return {};
}

// [randomize]: a table per section, each key either [min, max] or { values = [...] }.
Status parse_randomize(const ConfigTable& root, std::vector<RandomizedKey>& out) {
  auto t = root.table("randomize");
  if (!t.ok()) return t.error();
  for (const std::string& section : t->keys()) {
    auto keys = t->table(section);
    if (!keys.ok()) {
      return make_error(
          "{}: key '{}': expected a table of world keys, e.g. [randomize.{}] or {}.relief_m = [2, 16]",
          t->where(section), t->path(section), section, section);
    }
    for (const std::string& key : keys->keys()) {
      RandomizedKey r;
      r.key = section + "." + key;
      r.where = keys->where(key);
      const bool ranged = keys->get(key, r.range).ok();
      if (ranged && r.range.size() == 2 && std::isfinite(r.range[0]) && std::isfinite(r.range[1]) &&
          r.range[0] <= r.range[1]) {
        out.push_back(std::move(r));
        continue;
      }
      r.range.clear();
      auto choice = keys->table(key);
      if (!ranged && choice.ok() && choice->reject_unknown({"values"}).ok() &&
          choice->get("values", r.values).ok() && !r.values.empty() &&
          std::ranges::all_of(r.values, [](double v) { return std::isfinite(v); })) {
        out.push_back(std::move(r));
        continue;
      }
      return make_error("{}: key '{}': expected [min, max] with min <= max, or {{ values = [a, b, ...] }}",
                        r.where, keys->path(key));
    }
  }
  return {};
}

}  // namespace

Result<WorldParams> parse_world(const ConfigTable& root) {
  SYNTH_TRY(root.reject_unknown({"name", "terrain", "road", "forest", "route", "camera", "cameras",
                                 "environment", "sensor", "odometry", "markers", "randomize"}));
  WorldParams world;
  world.source = root.source();
  SYNTH_TRY(root.get("name", world.name));
  SYNTH_TRY(parse_terrain(root, world.terrain));
  SYNTH_TRY(parse_road(root, world.road));
  SYNTH_TRY(parse_forest(root, world.forest));
  SYNTH_TRY(parse_route(root, world.route, world.road));
  SYNTH_TRY(parse_camera(root, world.camera));
  SYNTH_TRY(parse_extra_cameras(root, world.extra_cameras));
  SYNTH_TRY(parse_environment(root, world.environment));
  SYNTH_TRY(parse_sensor(root, world.sensor));
  SYNTH_TRY(parse_odometry(root, world.odometry));
  SYNTH_TRY(parse_markers(root, world.markers));
  SYNTH_TRY(parse_randomize(root, world.randomize));
  return world;
}

namespace {

Result<WorldParams> with_values(const platform::Config& config,
                                const std::vector<std::pair<std::string, double>>& values) {
  auto varied = config.with_numbers(values);
  if (!varied.ok()) return varied.error();
  return parse_world(varied->root());
}

}  // namespace

Result<WorldParams> draw_world(const WorldParams& world, std::uint64_t seed) {
  if (world.randomize.empty()) return world;
  if (!world.config) return make_error("{}: [randomize] needs the parsed world file", world.source);
  for (const RandomizedKey& r : world.randomize) {
    for (double end : r.range.empty() ? r.values : r.range) {
      if (auto checked = with_values(*world.config, {{r.key, end}}); !checked.ok()) {
        return make_error("{}: key 'randomize.{}': {} gives a world the file's keys refuse: {}", r.where,
                          r.key, end, checked.message());
      }
    }
  }
  Rng rng(seed, kStreamRandomize);
  std::string last_error;
  for (int attempt = 0; attempt < 100; ++attempt) {
    std::vector<std::pair<std::string, double>> drawn;
    for (const RandomizedKey& r : world.randomize) {
      const double v =
          r.range.empty()
              ? r.values[static_cast<std::size_t>(rng.uniform_int(0, static_cast<int>(r.values.size()) - 1))]
              : rng.uniform(r.range[0], r.range[1]);
      drawn.emplace_back(r.key, v);
    }
    auto drawn_world = with_values(*world.config, drawn);
    if (drawn_world.ok()) {
      drawn_world->drawn = std::move(drawn);
      drawn_world->config = world.config;
      drawn_world->source = world.source;
      return drawn_world;
    }
    last_error = drawn_world.message();
  }
  return make_error("{}: [randomize]: no valid world in 100 draws with seed {}; the last: {}", world.source,
                    seed, last_error);
}

namespace {

Result<WorldParams> keeping_config(Result<platform::Config> config) {
  if (!config.ok()) return config.error();
  auto shared = std::make_shared<const platform::Config>(std::move(*config));
  auto world = parse_world(shared->root());
  if (world.ok()) world->config = std::move(shared);
  return world;
}

}  // namespace

Result<WorldParams> parse_world_text(std::string_view text, const std::string& source) {
  return keeping_config(platform::Config::parse(text, source));
}

Result<WorldParams> load_world_file(const std::string& path) {
  return keeping_config(platform::Config::load_file(path));
}

std::vector<std::string> preset_names() {
  std::vector<std::string> names;
  for (int i = 0; i < kEmbeddedPresetCount; ++i) names.emplace_back(kEmbeddedPresets[i].name);
  return names;
}

std::string_view preset_text(std::string_view name) {
  for (int i = 0; i < kEmbeddedPresetCount; ++i) {
    if (name == kEmbeddedPresets[i].name) return kEmbeddedPresets[i].text;
  }
  return {};
}

Result<WorldParams> load_preset(std::string_view name) {
  const std::string_view text = preset_text(name);
  if (text.empty()) {
    return make_error("unknown preset '{}' (available: {})", name, fmt::join(preset_names(), ", "));
  }
  return parse_world_text(text, fmt::format("preset:{}", name));
}

std::string describe(const WorldParams& w) {
  std::string out;
  auto line = [&out](std::string_view key, const auto& value) { out += fmt::format("  {} = {}\n", key, value); };
  line("name", w.name);
  for (const auto& [key, value] : w.drawn) line(fmt::format("{} (drawn)", key), value);
  line("source", w.source);
  line("terrain.relief_m", w.terrain.relief_m);
  line("terrain.hill_wavelength_m", w.terrain.hill_wavelength_m);
  line("terrain.roughness_m", w.terrain.roughness_m);
  line("terrain.ground_detail", w.terrain.ground_detail);
  line("terrain.margin_m", w.terrain.margin_m);
  line("terrain.cell_m", w.terrain.cell_m);
  line("road.main_length_m", w.road.main_length_m);
  line("road.curviness", w.road.curviness);
  line("road.width_m", w.road.width_m);
  line("road.branch_length_m", w.road.branch_length_m);
  line("road.branch_at", w.road.branch_at);
  line("road.branch_angle_deg", w.road.branch_angle_deg);
  line("road.loop_radius_m", w.road.loop_radius_m);
  line("forest.tree_density", w.forest.tree_density);
  line("forest.spruce/pine/birch", fmt::format("{}/{}/{}", w.forest.spruce, w.forest.pine, w.forest.birch));
  line("forest.tree_height_m", fmt::format("{}..{}", w.forest.tree_height_min_m, w.forest.tree_height_max_m));
  line("forest.clearance_m", w.forest.clearance_m);
  line("forest.clearings", w.forest.clearings);
  line("forest.undergrowth_density", w.forest.undergrowth_density);
  line("forest.rock_density", w.forest.rock_density);
  line("forest.stump_density", w.forest.stump_density);
  line("forest.log_pile_spacing_m", w.forest.log_pile_spacing_m);
  line("forest.log_pile_presence", w.forest.log_pile_presence);
  line("forest.landmark_spacing_m", w.forest.landmark_spacing_m);
  line("route.legs", fmt::format("[{}]", fmt::join(w.route.legs, ", ")));
  line("route.speed_mps", fmt::format("{}..{}", w.route.speed_min_mps, w.route.speed_max_mps));
  line("route.lateral_accel_mps2", w.route.lateral_accel_mps2);
  line("route.stops_per_km", w.route.stops_per_km);
  line("route.stop_s", fmt::format("{}..{}", w.route.stop_min_s, w.route.stop_max_s));
  line("route.lateral_wander_m", w.route.lateral_wander_m);
  line("camera.size", fmt::format("{}x{}", w.camera.width, w.camera.height));
  line("camera.hfov_deg", w.camera.hfov_deg);
  if (w.camera.lens != "pinhole") line("camera.lens", w.camera.lens);
  line("camera.fps", w.camera.fps);
  line("camera.baseline_m", w.camera.baseline_m);
  line("camera.height_m", w.camera.height_m);
  line("camera.forward_m", w.camera.forward_m);
  line("camera.pitch_deg", w.camera.pitch_deg);
  line("camera.jitter", fmt::format("{} deg, {} m", w.camera.jitter_deg, w.camera.jitter_m));
  line("camera.max_frames", w.camera.max_frames);
  for (const auto& c : w.extra_cameras) {
    line("cameras." + c.name, fmt::format("{} {} deg, at ({}, {}, {}) m, yaw {} deg, pitch {} deg",
                                          c.lens == "pinhole" ? "hfov" : c.lens, c.hfov_deg, c.forward_m,
                                          c.lateral_m, c.height_m, c.yaw_deg, c.pitch_deg));
  }
  line("environment.sun_elevation_deg", fmt::format("[{}]", fmt::join(w.environment.sun_elevation_deg, ", ")));
  line("environment.sun_azimuth_deg", fmt::format("[{}]", fmt::join(w.environment.sun_azimuth_deg, ", ")));
  line("environment.fog_density", fmt::format("[{}]", fmt::join(w.environment.fog_density, ", ")));
  line("environment.exposure", fmt::format("[{}]", fmt::join(w.environment.exposure, ", ")));
  line("environment.wetness", fmt::format("[{}]", fmt::join(w.environment.wetness, ", ")));
  line("environment.snow", fmt::format("[{}]", fmt::join(w.environment.snow, ", ")));
  line("environment.autumn", fmt::format("[{}]", fmt::join(w.environment.autumn, ", ")));
  line("sensor", fmt::format("noise_sigma {}, blur_px_per_mps {}, jpeg_quality {}", w.sensor.noise_sigma,
                             w.sensor.blur_px_per_mps, w.sensor.jpeg_quality));
  line("environment.transition_s", w.environment.transition_s);
  line("environment.view_distance_m", w.environment.view_distance_m);
  line("odometry.rate_hz", w.odometry.rate_hz);
  line("odometry.speed_scale", w.odometry.speed_scale);
  line("odometry.speed_noise_mps", w.odometry.speed_noise_mps);
  line("odometry.slip", fmt::format("{} per km, up to {}", w.odometry.slip_per_km, w.odometry.slip_max));
  line("odometry.yaw_rate_noise_rad_s", w.odometry.yaw_rate_noise_rad_s);
  line("odometry.yaw_rate_bias_rad_s", w.odometry.yaw_rate_bias_rad_s);
  line("odometry.sources", fmt::format("ccvs 0x{:02X}, vdc2 0x{:02X}", w.odometry.ccvs_source, w.odometry.vdc2_source));
  line("markers.count", w.markers.count);
  return out;
}

}  // namespace retrace::tools::synth
