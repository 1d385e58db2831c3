// Procedural textures, generated at start into the layers of one texture array (no image assets):
// forest floor, road gravel with wheel ruts, three barks, three foliages, rock, wood end grain,
// cabin planks, roof, sign, fern, weathered wood; plus a cloud layer for the sky. Every texel is a
// pure function of the seed, so textures are part of the deterministic world.
#pragma once

#include <cstdint>
#include <vector>

namespace retrace::tools::synth {

enum TextureLayer : int {
  kTexGround,
  kTexRoad,          // u runs across the road (0..1 = verge to verge), v along it
  kTexSpruceBark,
  kTexPineBark,
  kTexBirchBark,
  kTexSpruceNeedles,
  kTexPineNeedles,
  kTexBirchLeaves,
  kTexRock,
  kTexWoodEnd,       // rings around the centre (0.5, 0.5)
  kTexPlanks,
  kTexRoof,
  kTexSign,
  kTexFern,
  kTexWeatheredWood,
  kTexPlain,
  kTexLayers
};

constexpr int kTextureSize = 256;
constexpr int kCloudTextureSize = 512;

struct TextureSet {
  int size = kTextureSize;
  // RGBA8, layer after layer, kTextureSize^2 texels each.
  std::vector<std::uint8_t> layers;
  // R8 cloud density, kCloudTextureSize^2, tiling.
  std::vector<std::uint8_t> clouds;
};

TextureSet generate_textures(std::uint64_t seed);

}  // namespace retrace::tools::synth
