#include "tools/synth/textures.h"

#include <algorithm>
#include <cmath>
#include <functional>
#include <numbers>

#include <Eigen/Core>

#include "tools/synth/noise.h"
#include "tools/synth/random.h"

namespace retrace::tools::synth {
namespace {

using Color = Eigen::Vector3f;

float smoothstep(float a, float b, float x) {
  const float t = std::clamp((x - a) / (b - a), 0.0f, 1.0f);
  return t * t * (3.0f - 2.0f * t);
}

Color mix(const Color& a, const Color& b, float t) { return a + (b - a) * t; }

// Periodic fbm over the unit tile, `period` lattice cells across, in about [-1, 1].
float pn(float u, float v, int period, std::uint32_t seed, int octaves = 4, float gain = 0.5f) {
  return fbm_periodic(u * static_cast<float>(period), v * static_cast<float>(period), period, seed, octaves, gain);
}

class Generator {
 public:
  explicit Generator(std::uint64_t seed) : rng_(seed, kStreamTextures) {}
  std::uint32_t next() { return rng_.next_u32(); }

  Color ground(float u, float v, std::uint32_t s) {
    const Color moss(0.29f, 0.35f, 0.15f), litter(0.40f, 0.32f, 0.21f), dark(0.17f, 0.19f, 0.10f),
        lichen(0.62f, 0.62f, 0.50f);
    const float a = pn(u, v, 4, s);
    const float b = pn(u, v, 16, s + 1, 3);
    const float fine = pn(u, v, 64, s + 2, 2);
    Color c = mix(moss, litter, smoothstep(-0.25f, 0.15f, a + 0.3f * b));
    c = mix(c, dark, smoothstep(0.2f, 0.6f, -b) * 0.6f);
    c = mix(c, lichen, smoothstep(0.55f, 0.7f, pn(u, v, 8, s + 3, 3)) * 0.7f);
    // Twigs and needles: fine streaks.
    const float twig = value_noise_periodic(u * 128.0f, v * 16.0f, 16, s + 4);
    if (twig > 0.82f) c = mix(c, Color(0.30f, 0.22f, 0.14f), 0.6f);
    return c * (0.85f + 0.25f * fine);
  }

  Color road(float u, float v, std::uint32_t s) {
    // u: 0..1 across verge-gravel-verge (5.6 m for a 4 m road), v: along, 8 m per tile.
    const Color gravel(0.55f, 0.51f, 0.45f), rut(0.40f, 0.35f, 0.28f), grass(0.33f, 0.40f, 0.17f),
        dirt(0.42f, 0.35f, 0.25f);
    const float pebble = worley_periodic(u * 96.0f, v * 96.0f, 96, s);
    const float speck = pn(u, v, 128, s + 1, 2);
    const float patch = pn(u, v, 8, s + 2, 3);
    Color c = gravel * (0.9f + 0.15f * patch) + Color::Constant(0.12f * speck);
    c *= 0.82f + 0.25f * smoothstep(0.15f, 0.6f, pebble);
    const float d = std::abs(u - 0.5f);
    // Wheel ruts, wandering a little along the road.
    const float wobble = 0.012f * pn(0.0f, v, 4, s + 3, 2);
    // Compacted, darker, with fewer loose stones; a damp darker line where the tyre runs.
    const float rut_w = std::exp(-std::pow((d - 0.24f + wobble) / 0.05f, 2.0f));
    const float rut_core = std::exp(-std::pow((d - 0.24f + wobble) / 0.022f, 2.0f));
    c = mix(c, rut * (0.95f + 0.08f * speck), 0.85f * rut_w);
    c *= 1.0f - 0.22f * rut_core;
    // Grass in the middle strip and on the verges, ragged at the edges.
    const float ragged = 0.03f * pn(u, v, 32, s + 4, 3);
    const float middle = 1.0f - smoothstep(0.03f, 0.07f, d + ragged);
    const float tufts = smoothstep(-0.1f, 0.3f, pn(u, v, 32, s + 5, 3));
    c = mix(c, grass * (0.8f + 0.3f * speck), middle * tufts * 0.85f);
    const float verge = smoothstep(0.34f, 0.40f, d + ragged);
    c = mix(c, mix(dirt, grass, smoothstep(0.38f, 0.46f, d + 2 * ragged)) * (0.85f + 0.3f * speck), verge);
    return c;
  }

  Color bark(float u, float v, std::uint32_t s, int kind) {
    if (kind == 0) {  // spruce: grey-brown, fine scales
      const float scales = pn(u, v * 4, 16, s, 3);
      return Color(0.34f, 0.28f, 0.23f) * (0.8f + 0.3f * scales) + Color::Constant(0.05f * pn(u, v, 64, s + 1, 2));
    }
    if (kind == 1) {  // pine: plates parted by dark fissures
      const float cell = worley_periodic(u * 6.0f, v * 24.0f, 6, s);
      const float plates = smoothstep(0.15f, 0.35f, cell);
      const Color plate = Color(0.50f, 0.36f, 0.26f) * (0.85f + 0.25f * pn(u, v, 32, s + 1, 2));
      return mix(Color(0.16f, 0.12f, 0.10f), plate, plates);
    }
    // birch: white with horizontal dark lenticels and black patches
    Color c = Color(0.88f, 0.87f, 0.83f) * (0.92f + 0.08f * pn(u, v, 8, s, 2));
    const float dash = value_noise_periodic(u * 8.0f, v * 96.0f, 8, s + 1);
    const float dash_fine = value_noise_periodic(u * 24.0f, v * 96.0f, 24, s + 4);
    if (dash > 0.45f && dash_fine > 0.0f) c = Color(0.12f, 0.11f, 0.10f);
    const float patches = pn(u, v, 4, s + 2, 3);
    c = mix(c, Color(0.10f, 0.09f, 0.08f), smoothstep(0.35f, 0.45f, patches));
    return c;
  }

  Color foliage(float u, float v, std::uint32_t s, int kind) {
    const float big = pn(u, v, 8, s, 3);
    const float fine = pn(u, v, 64, s + 1, 2);
    if (kind == 0) {  // spruce
      return Color(0.11f, 0.21f, 0.10f) * (0.75f + 0.3f * big + 0.35f * fine);
    }
    if (kind == 1) {  // pine
      return Color(0.20f, 0.28f, 0.12f) * (0.75f + 0.3f * big + 0.35f * fine);
    }
    // birch: bright leaves, with darker gaps between leaf clusters
    const float clusters = worley_periodic(u * 16.0f, v * 16.0f, 16, s + 2);
    Color c = Color(0.34f, 0.48f, 0.16f) * (0.8f + 0.25f * big + 0.2f * fine);
    return mix(c, c * 0.45f, smoothstep(0.55f, 0.85f, clusters));
  }

  Color rock(float u, float v, std::uint32_t s) {
    Color c = Color(0.46f, 0.46f, 0.44f) * (0.8f + 0.25f * pn(u, v, 8, s, 4)) + Color::Constant(0.06f * pn(u, v, 96, s + 1, 2));
    c = mix(c, Color(0.58f, 0.60f, 0.46f), smoothstep(0.35f, 0.5f, pn(u, v, 8, s + 2, 3)) * 0.8f);  // lichen
    c = mix(c, Color(0.22f, 0.22f, 0.21f), smoothstep(0.4f, 0.6f, pn(u, v, 4, s + 3, 3)) * 0.6f);
    return c;
  }

  Color wood_end(float u, float v, std::uint32_t s) {
    const float dx = u - 0.5f, dy = v - 0.5f;
    const float r = std::sqrt(dx * dx + dy * dy) * 2.0f;
    const float rings = 0.5f + 0.5f * std::sin(r * 55.0f + 3.0f * pn(u, v, 4, s, 2));
    Color c = Color(0.80f, 0.66f, 0.46f) * (0.9f + 0.1f * rings);
    c = mix(c, Color(0.55f, 0.40f, 0.26f), smoothstep(0.0f, 0.25f, 0.25f - r) * 0.4f);  // darker heart
    return mix(c, Color(0.30f, 0.22f, 0.16f), smoothstep(0.88f, 0.93f, r));               // bark ring
  }

  Color planks(float u, float v, std::uint32_t s) {
    const float boards = u * 8.0f;
    const int board = static_cast<int>(std::floor(boards));
    const float f = boards - static_cast<float>(board);
    const float shade = 0.9f + 0.1f * lattice_hash(board, 0, s);
    const float grain = 0.06f * value_noise_periodic(u * 64.0f, v * 4.0f, 64, s + 1);
    Color c = Color::Constant(0.82f * shade + grain);
    if (f < 0.06f) c *= 0.45f;  // the gap between boards
    return c;
  }

  Color roof(float u, float v, std::uint32_t s) {
    const float corrugation = 0.5f + 0.5f * std::sin(u * 2.0f * std::numbers::pi_v<float> * 24.0f);
    return Color(0.24f, 0.24f, 0.26f) * (0.75f + 0.3f * corrugation) + Color::Constant(0.04f * pn(u, v, 16, s, 3));
  }

  Color sign(float u, float v, std::uint32_t s) {
    (void)s;
    const float border = std::min(std::min(u, 1 - u), std::min(v, 1 - v));
    if (border < 0.05f) return Color(0.1f, 0.1f, 0.1f);
    // Three rows of "lettering".
    for (int row = 0; row < 3; ++row) {
      const float top = 0.2f + 0.22f * static_cast<float>(row);
      if (v > top && v < top + 0.12f) {
        const int glyph = static_cast<int>((u - 0.1f) * 14.0f);
        if (u > 0.1f && u < 0.9f - 0.1f * static_cast<float>(row) && lattice_hash(glyph, row, 7) > 0.25f &&
            std::fmod((u - 0.1f) * 14.0f, 1.0f) < 0.75f) {
          return Color(0.08f, 0.08f, 0.08f);
        }
      }
    }
    return Color(0.95f, 0.95f, 0.92f);
  }

  Color fern(float u, float v, std::uint32_t s) {
    // u across the frond (0.5 = midrib), v along it: leaflets as slanted stripes.
    const float d = std::abs(u - 0.5f);
    const float leaflet = 0.5f + 0.5f * std::sin((v * 30.0f - d * 8.0f) * 2.0f * std::numbers::pi_v<float>);
    Color c = Color(0.22f, 0.42f, 0.13f) * (0.7f + 0.4f * leaflet) * (0.9f + 0.15f * pn(u, v, 16, s, 2));
    if (d < 0.03f) c = Color(0.30f, 0.38f, 0.15f);
    return c;
  }

  Color weathered(float u, float v, std::uint32_t s) {
    const float grain = pn(u * 0.25f, v, 32, s, 3);
    return Color(0.50f, 0.46f, 0.40f) * (0.85f + 0.2f * grain);
  }

 private:
  Rng rng_;
};

std::uint8_t to_byte(float x) { return static_cast<std::uint8_t>(std::clamp(x, 0.0f, 1.0f) * 255.0f + 0.5f); }

}  // namespace

TextureSet generate_textures(std::uint64_t seed) {
  TextureSet set;
  Generator g(seed);
  const int n = kTextureSize;
  set.layers.assign(static_cast<std::size_t>(n) * n * 4 * kTexLayers, 255);
  for (int layer = 0; layer < kTexLayers; ++layer) {
    const std::uint32_t s = g.next();
    std::function<Color(float, float)> fn;
    switch (layer) {
      case kTexGround: fn = [&](float u, float v) { return g.ground(u, v, s); }; break;
      case kTexRoad: fn = [&](float u, float v) { return g.road(u, v, s); }; break;
      case kTexSpruceBark: fn = [&](float u, float v) { return g.bark(u, v, s, 0); }; break;
      case kTexPineBark: fn = [&](float u, float v) { return g.bark(u, v, s, 1); }; break;
      case kTexBirchBark: fn = [&](float u, float v) { return g.bark(u, v, s, 2); }; break;
      case kTexSpruceNeedles: fn = [&](float u, float v) { return g.foliage(u, v, s, 0); }; break;
      case kTexPineNeedles: fn = [&](float u, float v) { return g.foliage(u, v, s, 1); }; break;
      case kTexBirchLeaves: fn = [&](float u, float v) { return g.foliage(u, v, s, 2); }; break;
      case kTexRock: fn = [&](float u, float v) { return g.rock(u, v, s); }; break;
      case kTexWoodEnd: fn = [&](float u, float v) { return g.wood_end(u, v, s); }; break;
      case kTexPlanks: fn = [&](float u, float v) { return g.planks(u, v, s); }; break;
      case kTexRoof: fn = [&](float u, float v) { return g.roof(u, v, s); }; break;
      case kTexSign: fn = [&](float u, float v) { return g.sign(u, v, s); }; break;
      case kTexFern: fn = [&](float u, float v) { return g.fern(u, v, s); }; break;
      case kTexWeatheredWood: fn = [&](float u, float v) { return g.weathered(u, v, s); }; break;
      default: fn = [](float, float) { return Color(1.0f, 1.0f, 1.0f); }; break;
    }
    std::uint8_t* out = set.layers.data() + static_cast<std::size_t>(layer) * n * n * 4;
    for (int y = 0; y < n; ++y) {
      for (int x = 0; x < n; ++x) {
        const Color c = fn((static_cast<float>(x) + 0.5f) / n, (static_cast<float>(y) + 0.5f) / n);
        std::uint8_t* px = out + (static_cast<std::size_t>(y) * n + x) * 4;
        px[0] = to_byte(c.x());
        px[1] = to_byte(c.y());
        px[2] = to_byte(c.z());
        px[3] = 255;
      }
    }
  }
  const int m = kCloudTextureSize;
  set.clouds.resize(static_cast<std::size_t>(m) * m);
  const std::uint32_t cs = g.next();
  for (int y = 0; y < m; ++y) {
    for (int x = 0; x < m; ++x) {
      const float d = pn((static_cast<float>(x) + 0.5f) / m, (static_cast<float>(y) + 0.5f) / m, 6, cs, 6, 0.55f);
      set.clouds[static_cast<std::size_t>(y) * m + x] = to_byte(0.5f + 0.9f * d);
    }
  }
  return set;
}

}  // namespace retrace::tools::synth
