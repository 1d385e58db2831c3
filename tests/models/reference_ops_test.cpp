#include <cmath>
#include <numeric>

#include <gtest/gtest.h>

#include "models/reference/ops.h"
#include "tests/models/naive.h"
#include "tests/support/test_support.h"

namespace retrace::models::reference {
namespace {

// fp32 GEMM against double loops: errors grow with the reduction length (C*9 up to ~600 here).
constexpr double kTolerance = 1e-5;

TEST(ReferenceOpsTest, Conv3x3MatchesNaiveLoops) {
  auto rng = retrace::testing::seeded_rng(101);
  for (const bool relu : {false, true}) {
    const FeatureMap in = naive::random_map(rng, 5, 9, 11);
    const auto w = naive::random_values(rng, 7 * 5 * 9);
    const auto b = naive::random_values(rng, 7);
    const BackboneLayer layer = naive::conv3x3_layer(in, 7, relu);
    const FeatureMap got = conv2d(in, w, b, layer);
    const FeatureMap want = naive::conv2d(in, w, b, layer);
    ASSERT_EQ(got.channels, 7);
    ASSERT_EQ(got.height, 9);
    ASSERT_EQ(got.width, 11);
    EXPECT_LT(naive::max_relative_error(got.data, want.data), kTolerance) << "relu " << relu;
    if (relu) {
      EXPECT_GE(*std::min_element(got.data.begin(), got.data.end()), 0.0F);
    }
  }
}

TEST(ReferenceOpsTest, Conv3x3InBandsMatchesNaiveLoops) {
  // 64 input channels x 300 columns forces im2col to split the 40 rows into several bands.
  auto rng = retrace::testing::seeded_rng(102);
  const FeatureMap in = naive::random_map(rng, 64, 40, 300);
  const auto w = naive::random_values(rng, 3 * 64 * 9, 0.1F);
  const auto b = naive::random_values(rng, 3);
  const BackboneLayer layer = naive::conv3x3_layer(in, 3, true);
  EXPECT_LT(naive::max_relative_error(conv2d(in, w, b, layer).data, naive::conv2d(in, w, b, layer).data),
            kTolerance);
}

TEST(ReferenceOpsTest, StridedGroupedAndAsymmetricConvsMatchNaiveLoops) {
  auto rng = retrace::testing::seeded_rng(105);
  struct Case {
    int channels, out, kernel, stride;
    Padding pad;
    int groups;
    Activation activation;
  };
  const Case cases[] = {
      {6, 6, 3, 2, {0, 0, 1, 1}, 6, Activation::kRelu6},  // MobileNetV2's depthwise, TF "same" on stride 2
      {6, 6, 3, 1, {1, 1, 1, 1}, 6, Activation::kRelu6},  // stride-1 depthwise
      {6, 4, 3, 2, {1, 1, 1, 1}, 2, Activation::kNone},   // two groups, symmetric padding
      {5, 9, 1, 1, {}, 1, Activation::kNone},             // 1x1 project
      {3, 8, 3, 2, {1, 0, 1, 1}, 1, Activation::kRelu},   // odd height, even width
  };
  for (const Case& c : cases) {
    const FeatureMap in = naive::random_map(rng, c.channels, 9, 12);
    const BackboneLayer layer =
        naive::conv_layer({c.channels, 9, 12}, c.out, c.kernel, c.stride, c.pad, c.groups, c.activation);
    const auto w = naive::random_values(rng, static_cast<std::size_t>(c.out) * layer.patch(), 2.0F);
    const auto b = naive::random_values(rng, c.out);
    const FeatureMap got = conv2d(in, w, b, layer);
    const FeatureMap want = naive::conv2d(in, w, b, layer);
    ASSERT_EQ(got.height, layer.out.height);
    ASSERT_EQ(got.width, layer.out.width);
    EXPECT_LT(naive::max_relative_error(got.data, want.data), kTolerance) << "groups " << c.groups;
    if (c.activation == Activation::kRelu6) {
      EXPECT_LE(*std::max_element(got.data.begin(), got.data.end()), 6.0F);
      EXPECT_GE(*std::min_element(got.data.begin(), got.data.end()), 0.0F);
    }
  }
}

TEST(ReferenceOpsTest, MaxPoolMatchesNaiveLoopsAndFloorsOddSizes) {
  auto rng = retrace::testing::seeded_rng(103);
  const FeatureMap in = naive::random_map(rng, 3, 7, 10);
  BackboneLayer pool;
  pool.op = LayerOp::kMaxPool;
  pool.kernel = pool.stride = 2;
  pool.in = {3, 7, 10};
  pool.out = {3, 3, 5};
  const FeatureMap got = max_pool(in, pool);
  EXPECT_EQ(got.height, 3);
  EXPECT_EQ(got.width, 5);
  EXPECT_EQ(got.data, naive::max_pool(in).data);  // exact: max is a selection
}

TEST(ReferenceOpsTest, SoftmaxSumsToOneAndIsStable) {
  auto rng = retrace::testing::seeded_rng(104);
  for (const float scale : {1.0F, 30.0F, 1000.0F}) {
    auto v = naive::random_values(rng, 64, scale);
    softmax(v);
    const double sum = std::accumulate(v.begin(), v.end(), 0.0);
    EXPECT_NEAR(sum, 1.0, 1e-6) << scale;
    for (const float x : v) EXPECT_TRUE(std::isfinite(x) && x >= 0.0F);
  }
  std::vector<float> equal(4, 3.0F);
  softmax(equal);
  for (const float x : equal) EXPECT_FLOAT_EQ(x, 0.25F);
}

TEST(ReferenceOpsTest, L2NormaliseGivesUnitNormAndKeepsZero) {
  auto rng = retrace::testing::seeded_rng(105);
  auto v = naive::random_values(rng, 4096);
  l2_normalize(v);
  double sum = 0.0;
  for (const float x : v) sum += static_cast<double>(x) * x;
  EXPECT_NEAR(std::sqrt(sum), 1.0, 1e-6);
  std::vector<float> zero(8, 0.0F);
  l2_normalize(zero);
  for (const float x : zero) EXPECT_EQ(x, 0.0F);
}

TEST(ReferenceOpsTest, NetVladMatchesEquation2) {
  auto rng = retrace::testing::seeded_rng(106);
  for (const bool normalize_input : {true, false}) {
    const int k = 8;
    const FeatureMap f = naive::random_map(rng, 16, 5, 6);
    const auto w = naive::random_values(rng, k * 16, 2.0F);
    const auto b = naive::random_values(rng, k);
    const auto c = naive::random_values(rng, k * 16);
    FeatureMap assign;
    const auto got = netvlad(f, w, b, c, k, normalize_input, &assign);
    const auto want = naive::netvlad(f, w, b, c, k, normalize_input);
    ASSERT_EQ(got.size(), static_cast<std::size_t>(k * 16));
    EXPECT_LT(naive::max_relative_error(got, want), kTolerance) << "normalize_input " << normalize_input;

    // Each cluster block was intra-normalised, then the whole: every block has norm 1/sqrt(K).
    for (int kk = 0; kk < k; ++kk) {
      double s = 0.0;
      for (int j = 0; j < 16; ++j) s += static_cast<double>(got[kk * 16 + j]) * got[kk * 16 + j];
      EXPECT_NEAR(std::sqrt(s), 1.0 / std::sqrt(k), 1e-6);
    }
    // The soft assignment of each location sums to 1 over clusters.
    ASSERT_EQ(assign.channels, k);
    for (std::size_t i = 0; i < assign.plane(); ++i) {
      double s = 0.0;
      for (int kk = 0; kk < k; ++kk) s += assign.data[kk * assign.plane() + i];
      EXPECT_NEAR(s, 1.0, 1e-6);
    }
  }
}

TEST(ReferenceOpsTest, DenseMatchesNaiveLoopsForEachActivation) {
  auto rng = retrace::testing::seeded_rng(107);
  const auto x = naive::random_values(rng, 37);
  const auto w = naive::random_values(rng, 11 * 37);
  const auto b = naive::random_values(rng, 11);
  for (const Activation a : {Activation::kNone, Activation::kRelu, Activation::kLeakyRelu}) {
    EXPECT_LT(naive::max_relative_error(dense(x, w, b, 11, a, 0.2F), naive::dense(x, w, b, 11, a, 0.2F)),
              kTolerance)
        << to_string(a);
  }
}

TEST(ReferenceOpsTest, VectoriseFlattensCHWOrAveragesChannels) {
  FeatureMap m(2, 2, 2);
  m.data = {1, 2, 3, 4, 10, 20, 30, 40};
  EXPECT_EQ(vectorise(m, Vectorisation::kFlatten), m.data);
  EXPECT_EQ(vectorise(m, Vectorisation::kGlobalAverage), (std::vector<float>{2.5F, 25.0F}));
}

}  // namespace
}  // namespace retrace::models::reference
