// Low-poly meshes for everything in the forest, built in code: spruce (stacked drooping cone layers),
// pine (tall bare trunk, clumped high crown), birch (white trunk, rounded crown of leaf clusters),
// bushes, ferns, grass tufts, rocks, stumps, log piles, a red cabin, sign posts, a hunting tower and
// the test marker sphere; plus the static geometry (terrain tiles and road ribbons). Trees have a
// second, coarser level of detail for distant instances. Kept small so that llvmpipe, which shades
// vertices on one thread, stays fast.
#pragma once

#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "tools/synth/world.h"

namespace retrace::tools::synth {

// The vertex layout the renderer uploads as is.
struct Vertex {
  float pos[3];
  float normal[3];
  float uv[2];
  std::uint8_t color[4];  // rgb: albedo multiplier x2 (128 = 1.0); a: how much ground shadow darkens it
  float layer;            // texture layer; negative: emissive, layer -layer (unlit, no fog: the marker spheres)
  float wrap;             // wrap lighting (foliage lets light past the terminator)
};
static_assert(sizeof(Vertex) == 44);

struct Mesh {
  std::vector<Vertex> vertices;
  std::vector<std::uint32_t> indices;
  bool double_sided = false;
  // Bounding sphere in model units: centre (0, 0, centre_z), radius.
  float centre_z = 0;
  float radius = 0;
  void compute_bounds();
};

constexpr int kLods = 2;
constexpr float kLodDistance = 32.0f;  // trees farther than this use LOD 1

struct MeshLibrary {
  // meshes[mesh_index(kind, variant, lod)]
  std::vector<Mesh> meshes;
  static int mesh_index(ObjectKind kind, int variant, int lod);
  static int mesh_count();
};

MeshLibrary build_meshes(std::uint64_t seed);

// Terrain tiles and road ribbons in one mesh, cut into chunks that are culled separately.
struct StaticChunk {
  std::uint32_t first_index = 0;
  std::uint32_t index_count = 0;
  Eigen::Vector3f centre = Eigen::Vector3f::Zero();
  float radius = 0;
  bool road = false;  // drawn with polygon offset, before everything else
};

struct StaticGeometry {
  Mesh mesh;
  std::vector<StaticChunk> chunks;
};

StaticGeometry build_static_geometry(const World& world);

}  // namespace retrace::tools::synth
