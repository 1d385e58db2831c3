// Deterministic random numbers for the synthetic world. The standard library's distributions are
// implementation-defined (libstdc++ and libc++ give different normals for the same engine), so a
// world would change with the toolchain; these are written out here and give the same stream
// everywhere. Each subsystem (terrain, roads, trees, route, sensors) forks its own stream from the
// seed, so adding a draw in one never shifts the others.
#pragma once

#include <cmath>
#include <cstdint>
#include <numbers>

namespace retrace::tools::synth {

// SplitMix64: used to seed and to hash stream names into seeds.
constexpr std::uint64_t splitmix64(std::uint64_t& state) {
  std::uint64_t z = (state += 0x9E3779B97F4A7C15ull);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

constexpr std::uint64_t hash_combine(std::uint64_t a, std::uint64_t b) {
  std::uint64_t state = a ^ (b * 0xD6E8FEB86659FD93ull);
  return splitmix64(state);
}

// xoshiro256** (Blackman & Vigna): fast, small, good statistical quality.
class Rng {
 public:
  explicit Rng(std::uint64_t seed, std::uint64_t stream = 0) {
    std::uint64_t state = hash_combine(seed, stream);
    for (auto& word : s_) word = splitmix64(state);
  }

  // An independent generator for a named part of the world, derived from this one's seed words.
  Rng fork(std::uint64_t stream) const { return Rng(s_[0] ^ (s_[2] << 1), stream + 0x51A7); }

  std::uint64_t next_u64() {
    const std::uint64_t result = rotl(s_[1] * 5, 7) * 9;
    const std::uint64_t t = s_[1] << 17;
    s_[2] ^= s_[0];
    s_[3] ^= s_[1];
    s_[1] ^= s_[2];
    s_[0] ^= s_[3];
    s_[2] ^= t;
    s_[3] = rotl(s_[3], 45);
    return result;
  }
  std::uint32_t next_u32() { return static_cast<std::uint32_t>(next_u64() >> 32); }

  // Uniform in [0, 1), 53 bits.
  double uniform() { return static_cast<double>(next_u64() >> 11) * 0x1.0p-53; }
  double uniform(double lo, double hi) { return lo + (hi - lo) * uniform(); }
  // Uniform integer in [lo, hi].
  int uniform_int(int lo, int hi) {
    const auto span = static_cast<std::uint64_t>(hi - lo) + 1;
    return lo + static_cast<int>(next_u64() % span);
  }
  bool chance(double p) { return uniform() < p; }
  // Standard normal by Box-Muller (both values of a pair are not kept: simpler, and speed is moot).
  double normal() {
    double u1 = uniform();
    if (u1 < 1e-300) u1 = 1e-300;
    const double u2 = uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * std::numbers::pi * u2);
  }
  double normal(double mean, double sigma) { return mean + sigma * normal(); }

 private:
  static constexpr std::uint64_t rotl(std::uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  std::uint64_t s_[4];
};

// Stream ids, one per subsystem.
enum Stream : std::uint64_t {
  kStreamTerrain = 1,
  kStreamRoads,
  kStreamForest,
  kStreamRoute,
  kStreamEnvironment,
  kStreamJitter,
  kStreamOdometry,
  kStreamTextures,
  kStreamMeshes,
  kStreamMarkers,
  kStreamRandomize,
  kStreamAppearance,
  kStreamSensor,
  kStreamPresence,
};

}  // namespace retrace::tools::synth
