// Value noise and fractal sums of it (fbm), the one source of procedural variation in the synthetic
// world: terrain relief, vegetation patches and every texture. Integer-lattice hashing keeps it a
// pure function of (x, y, seed), so any part of the world can be evaluated in any order and still
// come out the same.
#pragma once

#include <cstdint>

namespace retrace::tools::synth {

// A hash of a lattice point to [0, 1).
float lattice_hash(int x, int y, std::uint32_t seed);

// Smooth (quintic-interpolated) value noise in [-1, 1].
float value_noise(float x, float y, std::uint32_t seed);
// The same, repeating with integer period `period` in both axes (for tiling textures).
float value_noise_periodic(float x, float y, int period, std::uint32_t seed);

// Sum of `octaves` noise layers, each at twice the frequency and `gain` times the amplitude of the
// last; normalised to about [-1, 1].
float fbm(float x, float y, std::uint32_t seed, int octaves, float gain = 0.5f);
float fbm_periodic(float x, float y, int period, std::uint32_t seed, int octaves, float gain = 0.5f);

// Cellular (Worley F1) distance to the nearest jittered lattice point, periodic; about [0, 1].
float worley_periodic(float x, float y, int period, std::uint32_t seed);

}  // namespace retrace::tools::synth
