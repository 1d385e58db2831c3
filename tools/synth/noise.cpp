#include "tools/synth/noise.h"

#include <algorithm>
#include <cmath>
#include <utility>

namespace retrace::tools::synth {
namespace {

std::uint32_t mix(std::uint32_t h) {
  h ^= h >> 16;
  h *= 0x7FEB352Du;
  h ^= h >> 15;
  h *= 0x846CA68Bu;
  h ^= h >> 16;
  return h;
}

float quintic(float t) { return t * t * t * (t * (t * 6.0f - 15.0f) + 10.0f); }

int wrap(int v, int period) {
  const int m = v % period;
  return m < 0 ? m + period : m;
}

}  // namespace

float lattice_hash(int x, int y, std::uint32_t seed) {
  const std::uint32_t h = mix(static_cast<std::uint32_t>(x) * 0x8DA6B343u ^ mix(static_cast<std::uint32_t>(y) * 0xD8163841u ^ seed));
  return static_cast<float>(h >> 8) * (1.0f / 16777216.0f);
}

namespace {

// Smooth interpolation of the lattice values around (x, y); `cell` maps a lattice corner to the
// corner whose hash is used (the identity, or a wrap for tileable noise). In [-1, 1].
template <typename CellOf>
float interpolate_lattice(float x, float y, std::uint32_t seed, CellOf cell) {
  const float fx = std::floor(x);
  const float fy = std::floor(y);
  const int ix = static_cast<int>(fx);
  const int iy = static_cast<int>(fy);
  const float tx = quintic(x - fx);
  const float ty = quintic(y - fy);
  const auto [x0, y0] = cell(ix, iy);
  const auto [x1, y1] = cell(ix + 1, iy + 1);
  const float a = lattice_hash(x0, y0, seed);
  const float b = lattice_hash(x1, y0, seed);
  const float c = lattice_hash(x0, y1, seed);
  const float d = lattice_hash(x1, y1, seed);
  const float v = a + (b - a) * tx + (c - a) * ty + (a - b - c + d) * tx * ty;
  return v * 2.0f - 1.0f;
}

}  // namespace

float value_noise(float x, float y, std::uint32_t seed) {
  return interpolate_lattice(x, y, seed, [](int cx, int cy) { return std::pair(cx, cy); });
}

float value_noise_periodic(float x, float y, int period, std::uint32_t seed) {
  return interpolate_lattice(x, y, seed,
                             [period](int cx, int cy) { return std::pair(wrap(cx, period), wrap(cy, period)); });
}

float fbm(float x, float y, std::uint32_t seed, int octaves, float gain) {
  float sum = 0.0f, amplitude = 1.0f, norm = 0.0f;
  for (int i = 0; i < octaves; ++i) {
    // Each octave is rotated a little and offset so lattice artefacts do not line up.
    sum += amplitude * value_noise(x, y, seed + static_cast<std::uint32_t>(i) * 7919u);
    norm += amplitude;
    const float nx = 1.6f * x + 1.2f * y + 17.3f;
    const float ny = -1.2f * x + 1.6f * y + 5.1f;
    x = nx;
    y = ny;
    amplitude *= gain;
  }
  return sum / norm;
}

float fbm_periodic(float x, float y, int period, std::uint32_t seed, int octaves, float gain) {
  float sum = 0.0f, amplitude = 1.0f, norm = 0.0f;
  int p = period;
  for (int i = 0; i < octaves; ++i) {
    sum += amplitude * value_noise_periodic(x, y, p, seed + static_cast<std::uint32_t>(i) * 7919u);
    norm += amplitude;
    x *= 2.0f;
    y *= 2.0f;
    p *= 2;
    amplitude *= gain;
  }
  return sum / norm;
}

float worley_periodic(float x, float y, int period, std::uint32_t seed) {
  const int ix = static_cast<int>(std::floor(x));
  const int iy = static_cast<int>(std::floor(y));
  float best = 4.0f;
  for (int dy = -1; dy <= 1; ++dy) {
    for (int dx = -1; dx <= 1; ++dx) {
      const int cx = ix + dx, cy = iy + dy;
      const int wx = wrap(cx, period), wy = wrap(cy, period);
      const float px = static_cast<float>(cx) + lattice_hash(wx, wy, seed);
      const float py = static_cast<float>(cy) + lattice_hash(wx, wy, seed ^ 0x9E3779B9u);
      const float d = (px - x) * (px - x) + (py - y) * (py - y);
      best = std::min(best, d);
    }
  }
  return std::sqrt(best);
}

}  // namespace retrace::tools::synth
