#include "pipeline/keyframe_database.h"

#include <algorithm>
#include <numeric>

#include <gtest/gtest.h>

#include "tests/support/test_support.h"

namespace retrace::pipeline {
namespace {

std::vector<float> random_unit(std::mt19937_64& rng, int dim) {
  std::normal_distribution<float> n(0.0f, 1.0f);
  std::vector<float> v(dim);
  for (float& x : v) x = n(rng);
  const float norm = std::sqrt(std::inner_product(v.begin(), v.end(), v.begin(), 0.0f));
  for (float& x : v) x /= norm;
  return v;
}

float distance_sq(const std::vector<float>& a, const std::vector<float>& b) {
  float d = 0;
  for (std::size_t i = 0; i < a.size(); ++i) d += (a[i] - b[i]) * (a[i] - b[i]);
  return d;
}

std::vector<std::int8_t> random_codes(std::mt19937_64& rng, std::size_t n) {
  std::uniform_int_distribution<int> code(-128, 127);
  std::vector<std::int8_t> v(n);
  for (auto& c : v) c = static_cast<std::int8_t>(code(rng));
  return v;
}

// Every SIMD kernel this build and CPU have (AVX2 on x86; NEON and, with SDOT, NEON dot product on
// aarch64) gives exactly the scalar integers, on random codes and on the extremes.
TEST(KeyframeDatabase, EverySimdDotEqualsScalarExactly) {
  const auto kernels = available_dot_int8_kernels();
  ASSERT_FALSE(kernels.empty());
  EXPECT_EQ(kernels.front().name, "scalar");
  EXPECT_EQ(KeyframeDatabase::kernel_name(), kernels.back().name);
  if (kernels.size() == 1) GTEST_SKIP() << "no SIMD kernel on this build or CPU";
  auto rng = testing::seeded_rng(21);
  // Rows are padded to 64 bytes: odd multiples of 64 too, so no kernel may assume 128 or more.
  for (std::size_t n : {64u, 128u, 192u, 704u, 4096u, 4160u}) {
    const auto a = random_codes(rng, n);
    const auto b = random_codes(rng, n);
    const std::vector<std::int8_t> lo(n, -128);
    const std::vector<std::int8_t> hi(n, 127);
    std::vector<std::int8_t> alternating(n);
    for (std::size_t i = 0; i < n; ++i) alternating[i] = (i % 2 == 0) ? -128 : 127;
    const std::int32_t big = static_cast<std::int32_t>(n) * 128 * 128;
    for (const auto& k : kernels) {
      SCOPED_TRACE(::testing::Message() << k.name << " n=" << n);
      EXPECT_EQ(k.kernel(a.data(), b.data(), n), dot_int8_scalar(a.data(), b.data(), n));
      EXPECT_EQ(k.kernel(lo.data(), lo.data(), n), big);
      EXPECT_EQ(k.kernel(lo.data(), hi.data(), n), -static_cast<std::int32_t>(n) * 128 * 127);
      EXPECT_EQ(k.kernel(hi.data(), hi.data(), n), static_cast<std::int32_t>(n) * 127 * 127);
      EXPECT_EQ(k.kernel(alternating.data(), lo.data(), n),
                dot_int8_scalar(alternating.data(), lo.data(), n));
      EXPECT_EQ(k.kernel(a.data(), lo.data(), n), dot_int8_scalar(a.data(), lo.data(), n));
    }
  }
}

#if defined(__x86_64__) || defined(__i386__)
TEST(KeyframeDatabase, Avx2DotEqualsScalarExactly) {
  if (!cpu_has_avx2()) GTEST_SKIP() << "CPU has no AVX2";
  auto rng = testing::seeded_rng(21);
  for (std::size_t n : {64u, 128u, 4096u, 4160u}) {
    const auto a = random_codes(rng, n);
    const auto b = random_codes(rng, n);
    EXPECT_EQ(dot_int8_avx2(a.data(), b.data(), n), dot_int8_scalar(a.data(), b.data(), n)) << "n=" << n;
  }
  std::vector<std::int8_t> extreme(4096, -128);
  EXPECT_EQ(dot_int8_avx2(extreme.data(), extreme.data(), 4096), 4096 * 128 * 128);
  EXPECT_EQ(KeyframeDatabase::kernel_name(), "avx2");
}
#endif

#if defined(__aarch64__)
TEST(KeyframeDatabase, NeonIsAlwaysAvailableOnAarch64) {
  const auto kernels = available_dot_int8_kernels();
  ASSERT_GE(kernels.size(), 2u);
  EXPECT_EQ(kernels[1].name, "neon");
  EXPECT_EQ(KeyframeDatabase::kernel_name(), cpu_has_dotprod() ? "neon-dotprod" : "neon");
}
#endif

TEST(KeyframeDatabase, FindsTheNoisyCopyOfEachQueryAsNearest) {
  auto rng = testing::seeded_rng(22);
  constexpr int kDim = 4096;
  KeyframeDatabase db(kDim);
  std::vector<std::vector<float>> stored;
  for (int i = 0; i < 200; ++i) {
    stored.push_back(random_unit(rng, kDim));
    db.add({static_cast<std::uint64_t>(i), 0, i * 2.0, 0}, stored.back());
  }
  std::normal_distribution<float> noise(0.0f, 0.005f);
  for (int i = 0; i < 200; i += 7) {
    std::vector<float> query = stored[i];
    for (float& x : query) x += noise(rng);
    auto hits = db.search(query, 5, SearchFilter{1, 0, 0});
    ASSERT_EQ(hits.size(), 5u);
    EXPECT_EQ(hits[0].row, static_cast<std::size_t>(i));
    EXPECT_NEAR(hits[0].distance_sq, distance_sq(query, stored[i]), 0.02f);
    for (std::size_t k = 1; k < hits.size(); ++k) EXPECT_LE(hits[k - 1].distance_sq, hits[k].distance_sq);
    // Unrelated random unit vectors in 4096-d are nearly orthogonal: d² ≈ 2, score ≈ 0.
    EXPECT_NEAR(hits[1].score(), 0.0f, 0.1f);
  }
}

TEST(KeyframeDatabase, QuantizedDistancesRankLikeFloatDistances) {
  auto rng = testing::seeded_rng(23);
  constexpr int kDim = 256;
  KeyframeDatabase db(kDim);
  std::vector<std::vector<float>> stored;
  const auto base = random_unit(rng, kDim);
  std::normal_distribution<float> spread(0.0f, 0.02f);
  for (int i = 0; i < 100; ++i) {
    auto v = base;
    for (float& x : v) x += spread(rng) * static_cast<float>(1 + i % 10);
    stored.push_back(v);
    db.add({static_cast<std::uint64_t>(i), 0, 0, 0}, v);
  }
  auto hits = db.search(base, 10, SearchFilter{1, 0, 0});
  std::vector<int> order(100);
  std::iota(order.begin(), order.end(), 0);
  std::sort(order.begin(), order.end(),
            [&](int a, int b) { return distance_sq(base, stored[a]) < distance_sq(base, stored[b]); });
  // The true 10 nearest are all among the 10 quantized hits (they are well separated from the rest).
  std::vector<std::size_t> got;
  for (const auto& h : hits) got.push_back(h.row);
  for (int k = 0; k < 10; ++k) {
    EXPECT_NE(std::find(got.begin(), got.end(), static_cast<std::size_t>(order[k])), got.end()) << "rank " << k;
  }
}

TEST(KeyframeDatabase, ExcludesTheRecentStretchOfTheCurrentSessionOnly) {
  auto rng = testing::seeded_rng(24);
  constexpr int kDim = 64;
  KeyframeDatabase db(kDim);
  const auto v = random_unit(rng, kDim);
  db.add({1, 7, 10.0, 0}, v);   // current session, long ago
  db.add({2, 7, 95.0, 0}, v);   // current session, within the last 50 m
  db.add({3, 6, 99.0, 0}, v);   // an earlier session: never excluded
  auto hits = db.search(v, 10, SearchFilter{7, 100.0, 50.0});
  std::vector<std::uint64_t> ids;
  for (const auto& h : hits) ids.push_back(db.info(h.row).id);
  std::sort(ids.begin(), ids.end());
  EXPECT_EQ(ids, (std::vector<std::uint64_t>{1, 3}));
}

TEST(KeyframeDatabase, QuantizationKeepsSignAndScale) {
  std::vector<float> v = {0.5f, -0.25f, 0.0f, 0.125f};
  std::vector<std::int8_t> codes(64);
  const float scale = quantize_int8(v, codes);
  EXPECT_FLOAT_EQ(scale, 0.5f / 127.0f);
  EXPECT_EQ(codes[0], 127);
  EXPECT_EQ(codes[1], -64);
  EXPECT_EQ(codes[2], 0);
  EXPECT_EQ(codes[3], 32);
  EXPECT_EQ(codes[4], 0);  // padding
  std::vector<float> zero(4, 0.0f);
  EXPECT_EQ(quantize_int8(zero, codes), 0.0f);
}

}  // namespace
}  // namespace retrace::pipeline
