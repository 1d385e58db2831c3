// Fuzzes the synthetic world file (parse_world_text, docs/synth.md) and, for a world it accepts,
// draw_world's [randomize] pass, which sets the drawn numbers in the parsed TOML and parses it
// again. Whatever is accepted must satisfy the cross-checks the renderer relies on (ordered
// [min, max] pairs, a route of at least two legs that never repeats a road end), and describe()
// must format it.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "tools/synth/world_params.h"

namespace {

using retrace::tools::synth::WorldParams;

bool ordered(const std::vector<double>& range) {
  return range.size() == 2 && std::isfinite(range[0]) && std::isfinite(range[1]) && range[0] <= range[1];
}

void check(const WorldParams& w) {
  if (w.forest.tree_height_min_m > w.forest.tree_height_max_m) __builtin_trap();
  if (w.route.speed_min_mps > w.route.speed_max_mps || w.route.stop_min_s > w.route.stop_max_s)
    __builtin_trap();
  if (w.route.legs.size() < 2) __builtin_trap();
  for (std::size_t i = 1; i < w.route.legs.size(); ++i) {
    if (w.route.legs[i] == w.route.legs[i - 1]) __builtin_trap();
  }
  if (w.markers.lateral_min_m > w.markers.lateral_max_m || w.markers.height_min_m > w.markers.height_max_m) {
    __builtin_trap();
  }
  for (const auto* range :
       {&w.environment.sun_elevation_deg, &w.environment.sun_azimuth_deg, &w.environment.fog_density,
        &w.environment.exposure, &w.environment.wetness, &w.environment.snow, &w.environment.autumn}) {
    if (!ordered(*range)) __builtin_trap();
  }
  if (w.camera.width <= 0 || w.camera.height <= 0 || !(w.camera.fps > 0)) __builtin_trap();
  (void)describe(w);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace retrace::tools::synth;
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  auto world = parse_world_text(text, "fuzz.toml");
  if (!world) return 0;
  check(*world);
  auto drawn = draw_world(*world, 7);
  if (drawn) {
    check(*drawn);
    if (!world->randomize.empty() && drawn->drawn.size() != world->randomize.size()) __builtin_trap();
  }
  return 0;
}
