// Keyframe contents derived from (seed, session, id) only, so a test can write a keyframe in one
// process and check it, byte for byte, in another.
#pragma once

#include <cstdint>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "pipeline/map_store.h"

namespace retrace::pipeline::map_test {

inline StoredKeyframe synthetic_keyframe(std::uint64_t seed, std::uint32_t session, std::uint64_t id,
                                            int dimension = 4096, int branch_size = 128) {
  std::mt19937_64 rng(seed ^ (std::uint64_t{session} << 40) ^ (id * 0x9E3779B97F4A7C15ULL));
  StoredKeyframe k;
  k.info = {id, session, 0.5 * static_cast<double>(id) + 0.25, static_cast<platform::TimeNs>(1'000'000 * id + session)};
  std::uniform_int_distribution<int> code(-127, 127);
  std::uniform_int_distribution<int> byte(0, 255);
  std::uniform_real_distribution<float> value(-4.0f, 4.0f);
  k.codes.resize(static_cast<std::size_t>(dimension));
  for (auto& c : k.codes) c = static_cast<std::int8_t>(code(rng));
  k.scale = std::uniform_real_distribution<float>(1e-4f, 1e-2f)(rng);
  k.branch.resize(static_cast<std::size_t>(branch_size));
  for (auto& b : k.branch) b = value(rng);
  k.thumbnail.resize(std::uniform_int_distribution<std::size_t>(1000, 6000)(rng));
  for (auto& t : k.thumbnail) t = static_cast<std::uint8_t>(byte(rng));
  return k;
}

// Compares everything a keyframe stores; returns whether it matched (failures are reported).
inline bool expect_same(const StoredKeyframe& stored, const StoredKeyframe& expected) {
  const ::testing::AssertionResult same =
      stored.info.id == expected.info.id && stored.info.session == expected.info.session &&
              stored.info.t_ns == expected.info.t_ns && stored.info.s_m == expected.info.s_m &&
              stored.codes == expected.codes && stored.scale == expected.scale && stored.branch == expected.branch &&
              stored.thumbnail == expected.thumbnail
          ? ::testing::AssertionSuccess()
          : ::testing::AssertionFailure() << "keyframe " << expected.info.id << " of session " << expected.info.session
                                          << " differs from what was written";
  EXPECT_TRUE(same);
  return static_cast<bool>(same);
}

}  // namespace retrace::pipeline::map_test
