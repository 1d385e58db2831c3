// The parameters of a synthetic world: terrain, roads, forest, route, stereo rig, environment and
// odometry. They come from a TOML world file (or a built-in preset, which is the same TOML text) and
// are validated on load: an unknown key or a value out of range is an error naming the file, the
// line and the dotted key, so a typo never silently falls back to a default.
//
// Every struct has in-class defaults; a world file only states what it changes. docs/synth.md
// documents each key.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "platform/config.h"
#include "platform/result.h"

namespace retrace::tools::synth {

struct TerrainParams {
  double relief_m = 8.0;            // amplitude of the hills
  double hill_wavelength_m = 220.0;  // size of the hills
  double roughness_m = 0.35;        // small bumps on top
  double margin_m = 150.0;          // how far the terrain and forest reach beyond the roads
  double cell_m = 2.0;              // heightfield grid spacing
  // Strength (0..1) of a non-repeating detail layer over the ground and road textures, drawn in
  // world coordinates: patches of dirt, wet spots and stones that never repeat. Without it the
  // road texture repeats every 8 m, so the road surface itself is a place cue no real road gives.
  // 0 (the default) renders exactly as before.
  double ground_detail = 0.0;
};

struct RoadParams {
  double main_length_m = 400.0;
  double curviness = 0.5;        // 0 straight .. 1 winding
  double width_m = 4.0;          // gravel surface
  double branch_length_m = 0.0;  // 0: no branch
  double branch_at = 0.4;        // where the branch leaves the main road, as a fraction of its length
  double branch_angle_deg = 50.0;
  double loop_radius_m = 7.0;    // the turning loops at the dead ends
};

struct ForestParams {
  double tree_density = 0.05;         // trees per square metre (before clearings thin it)
  double spruce = 0.5;                // species mix, relative weights
  double pine = 0.3;
  double birch = 0.2;
  double tree_height_min_m = 8.0;
  double tree_height_max_m = 24.0;
  double clearance_m = 2.0;           // from the road edge to the nearest trunk
  double clearings = 0.25;            // share of the area thinned into clearings, 0..0.9
  double undergrowth_density = 0.35;  // bushes, ferns, grass tufts per square metre
  double rock_density = 0.006;
  double stump_density = 0.004;
  double log_pile_spacing_m = 150.0;  // mean spacing along the roads; 0: none
  // The chance that a log pile is there on a pass: on a haul road piles are stacked and hauled off
  // between visits. 1 (the default): every pile on every pass.
  double log_pile_presence = 1.0;
  double landmark_spacing_m = 220.0;  // cabins, sign posts, hunting towers; 0: none
};

struct RouteParams {
  // Road ends visited in order: "start" and "end" of the main road, "branch" (the branch's end).
  // Between two legs the vehicle turns around in the dead end's turning loop.
  std::vector<std::string> legs = {"start", "end", "start"};
  double speed_min_mps = 0.5;
  double speed_max_mps = 3.0;
  double lateral_accel_mps2 = 0.6;  // slows down in curves and turning loops
  double stops_per_km = 3.0;
  double stop_min_s = 2.0;
  double stop_max_s = 6.0;
  double lateral_wander_m = 0.15;   // slow side-to-side drift around the road's centre line
};

struct CameraParams {
  int width = 640;
  int height = 480;
  std::string lens = "pinhole";  // or "fisheye": equidistant, r = f * theta (docs/synth.md)
  double hfov_deg = 90.0;        // across the image width
  double fps = 10.0;
  double baseline_m = 0.3;
  double height_m = 2.5;        // above the ground under the vehicle origin
  double forward_m = 1.0;       // ahead of the vehicle origin
  double pitch_deg = 6.0;       // downward
  double jitter_deg = 0.12;     // vibration, standard deviation of each rotation angle
  double jitter_m = 0.004;      // vibration, standard deviation of each translation axis
  int max_frames = 0;           // 0: the whole route
};

// A camera of the rig besides the front stereo pair ([camera]), rendered at the same image size:
// e.g. a rear camera, which on the return pass of an out-and-back haul sees the road from the side
// the front camera saw it on the way out (docs/rigs.md). Vehicle frame: x forward, y left, z up.
struct ExtraCameraParams {
  std::string name;
  std::string lens = "pinhole";  // or "fisheye", as CameraParams::lens
  double hfov_deg = 90.0;
  double forward_m = -1.0;  // ahead of the vehicle origin (negative: behind)
  double lateral_m = 0.0;   // to the left of the vehicle's centre line
  double height_m = 2.5;    // above the ground under the vehicle origin
  double yaw_deg = 180.0;   // 0 looks forward, 180 backward, counter-clockwise seen from above
  double pitch_deg = 6.0;   // downward
};

struct EnvironmentParams {
  // Each pass draws its sun, fog and exposure from these [min, max] ranges.
  std::vector<double> sun_elevation_deg = {18.0, 55.0};
  std::vector<double> sun_azimuth_deg = {0.0, 360.0};
  std::vector<double> fog_density = {0.004, 0.012};  // per metre
  std::vector<double> exposure = {0.8, 1.2};
  double transition_s = 6.0;        // fog and exposure blend over this long at a pass start
  double view_distance_m = 160.0;
  // Revisits that differ (docs/synth.md): each pass draws these from [min, max] too, from a stream
  // of their own, so the draws above stay as they were. All 0 by default: the frames are exactly
  // what they were before the keys existed.
  std::vector<double> wetness = {0.0, 0.0};  // 0 dry .. 1 soaked: the road and ground darken
  std::vector<double> snow = {0.0, 0.0};     // share of the ground under snow, and snow on the tops of things
  std::vector<double> autumn = {0.0, 0.0};   // 0 summer green .. 1 yellow-orange foliage
};

// Sensor effects on every recorded image, drawn per frame from the seed (0: off, the default).
struct SensorParams {
  double noise_sigma = 0.0;      // Gaussian pixel noise, standard deviation in 8-bit levels
  double blur_px_per_mps = 0.0;  // blur with speed: Gaussian sigma in pixels per m/s of vehicle speed
  int jpeg_quality = 0;          // 1..100: every image goes through a JPEG of this quality; 0: none
};

struct OdometryParams {
  double rate_hz = 20.0;
  double speed_scale = 1.02;         // wheel speed reads this factor times the true speed
  double speed_noise_mps = 0.03;
  double slip_per_km = 6.0;          // wheel-slip events
  double slip_max = 0.15;            // extra wheel speed during a slip, as a fraction
  double yaw_rate_noise_rad_s = 0.004;
  double yaw_rate_bias_rad_s = 0.002;
  int ccvs_source = 0x00;            // J1939 source addresses
  int vdc2_source = 0x0B;
};

// Bright unlit spheres for testing the geometry: placed beside the route, their world positions are
// part of the world, and they are drawn pure magenta so they can be found in the images.
struct MarkerParams {
  int count = 0;
  double radius_m = 0.12;
  double lateral_min_m = 2.5;    // from the road's centre line
  double lateral_max_m = 5.0;
  double height_min_m = 0.5;     // above the ground
  double height_max_m = 3.0;
};

// One key of [randomize]: a world parameter drawn with the seed (docs/synth.md, "Randomised worlds").
struct RandomizedKey {
  std::string key;             // the dotted world-file key, e.g. "terrain.relief_m"
  std::vector<double> range;   // [min, max]: uniform; or empty, and then
  std::vector<double> values;  // one of these, equally likely
  std::string where;           // "file:line", for messages
};

struct WorldParams {
  std::string name = "custom";
  std::string source;            // file name or "preset:NAME", for messages and created_by
  TerrainParams terrain;
  RoadParams road;
  ForestParams forest;
  RouteParams route;
  CameraParams camera;
  std::vector<ExtraCameraParams> extra_cameras;  // [[cameras]]: recorded after "left" and "right"
  EnvironmentParams environment;
  SensorParams sensor;
  OdometryParams odometry;
  MarkerParams markers;
  std::vector<RandomizedKey> randomize;  // [randomize]; applied by draw_world()
  // What draw_world() drew, in [randomize]'s order: "key = value" reproduces the world.
  std::vector<std::pair<std::string, double>> drawn;
  std::shared_ptr<const platform::Config> config;  // the parsed file, which draw_world() varies
};

// Reads a world from a parsed TOML document; every key is optional.
platform::Result<WorldParams> parse_world(const platform::ConfigTable& root);
platform::Result<WorldParams> parse_world_text(std::string_view text, const std::string& source);
platform::Result<WorldParams> load_world_file(const std::string& path);

// Built-in presets, the same TOML text as tools/synth/presets/NAME.toml.
std::vector<std::string> preset_names();
platform::Result<WorldParams> load_preset(std::string_view name);
// The preset's TOML text, or empty if there is none by that name.
std::string_view preset_text(std::string_view name);

// The world with its [randomize] keys drawn with `seed`: each key is set in the parsed file and the
// file parsed again, so every bound and cross-check of a world file applies to the drawn values;
// a draw that breaks a cross-check (say tree_height_min_m above tree_height_max_m) is drawn again,
// up to 100 times. Each range's two ends are checked first, and an end out of a key's bounds is an
// error naming the [randomize] key. A world without [randomize] is returned as it is.
platform::Result<WorldParams> draw_world(const WorldParams& world, std::uint64_t seed);

// Every parameter, one per line, for the log at start.
std::string describe(const WorldParams& world);

}  // namespace retrace::tools::synth
