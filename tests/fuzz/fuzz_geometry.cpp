// Fuzzes the keyframe geometry blob of the map file (parse_geometry, docs/map-format.md): the only
// structured decoder of the bytes a map holds. The other blobs pipeline/map_store.cpp reads (the
// int8 descriptor codes, the branch features, the thumbnail) are copied as they are, the codes
// after a length check against the database's dimension, so there is no parser of theirs to fuzz.
// What parse_geometry accepts must be consistent (parallel arrays, finite values, depths >= 0, the
// count of features with depth), and for a version-3 blob, serialise() must give back the very
// bytes it read: the format has one encoding of each geometry.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <span>

#include "pipeline/verification.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace retrace::pipeline;
  const std::span<const std::uint8_t> bytes(data, size);
  auto geometry = parse_geometry(bytes);
  if (!geometry) return 0;
  const KeyframeGeometry& g = *geometry;
  if (g.points.size() != g.pixels.size()) __builtin_trap();
  if (!g.pixels.empty() && (g.descriptors.rows != static_cast<int>(g.pixels.size()) ||
                            g.descriptors.cols != 32 || g.descriptors.type() != CV_8U)) {
    __builtin_trap();
  }
  int with_depth = 0;
  for (std::size_t i = 0; i < g.pixels.size(); ++i) {
    const auto& p = g.points[i];
    if (!std::isfinite(g.pixels[i].x) || !std::isfinite(g.pixels[i].y) || !std::isfinite(p.x) ||
        !std::isfinite(p.y) || !std::isfinite(p.z) || p.z < 0) {
      __builtin_trap();
    }
    if (p.z > 0) ++with_depth;
  }
  if (with_depth != g.with_depth) __builtin_trap();
  for (const auto& l : g.structure.landmarks) {
    if (!std::isfinite(l.x) || !std::isfinite(l.y) || !std::isfinite(l.weight) || l.weight < 0)
      __builtin_trap();
  }
  std::uint32_t version = 0;
  if (size >= 8) std::memcpy(&version, data + 4, 4);  // little-endian hosts only, as the fuzzers run
  if (version == 3 && !g.empty()) {
    const auto again = serialise(g);
    if (again.size() != size || std::memcmp(again.data(), data, size) != 0) __builtin_trap();
  }
  return 0;
}
