#include "models/pose_scaling.h"

#include <cmath>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "tests/support/test_support.h"

namespace retrace::models {
namespace {

PoseScaling sample_scaling() {
  PoseScaling s;
  s.min = {-12.5, -3.0, -0.75, -1.0, -0.9, -0.2, 0.1};
  s.max = {20.0, 3.5, 0.25, 1.0, 0.8, 0.3, 1.0};
  return s;
}

TEST(PoseScalingTest, EndpointsMapExactlyToTheScaledRange) {
  const PoseScaling s = sample_scaling();
  const PoseVector lo = scale_pose(s, s.min);
  const PoseVector hi = scale_pose(s, s.max);
  for (std::size_t i = 0; i < 7; ++i) {
    EXPECT_EQ(lo[i], 0.0) << kPoseComponents[i];
    EXPECT_EQ(hi[i], 1.0) << kPoseComponents[i];
  }
  EXPECT_EQ(unscale_pose(s, lo), s.min);
  EXPECT_EQ(unscale_pose(s, hi), s.max);
}

TEST(PoseScalingTest, RoundTripWithinAFewUlp) {
  auto rng = retrace::testing::seeded_rng(5);
  PoseScaling s = sample_scaling();
  s.scaled_min = -1.0;
  s.scaled_max = 2.0;
  std::uniform_real_distribution<double> u(0.0, 1.0);
  for (int trial = 0; trial < 1000; ++trial) {
    PoseVector raw{};
    for (std::size_t i = 0; i < 7; ++i) raw[i] = s.min[i] + (s.max[i] - s.min[i]) * u(rng);
    const PoseVector scaled = scale_pose(s, raw);
    for (std::size_t i = 0; i < 7; ++i) {
      EXPECT_GE(scaled[i], s.scaled_min - 1e-12);
      EXPECT_LE(scaled[i], s.scaled_max + 1e-12);
    }
    const PoseVector back = unscale_pose(s, scaled);
    for (std::size_t i = 0; i < 7; ++i) {
      // Two affine maps in double: a handful of ulp of the range, far below float precision.
      EXPECT_NEAR(back[i], raw[i], 1e-14 * (s.max[i] - s.min[i]) + 4 * std::abs(raw[i]) * 0x1.0p-52);
    }
  }
}

TEST(PoseScalingTest, OutputsBecomeAPoseWithAUnitQuaternion) {
  PoseScaling s;
  s.min = {-1, -1, -1, -1, -1, -1, -1};
  s.max = {1, 1, 1, 1, 1, 1, 1};
  // Scaled 0.75 -> 0.5; quaternion (0, 0, 0.5, 1) unnormalised -> (0, 0, 1, 2) / sqrt(5).
  const std::array<float, 7> outputs = {0.75F, 0.25F, 0.5F, 0.5F, 0.5F, 0.75F, 1.0F};
  auto pose = pose_from_outputs(s, outputs);
  ASSERT_TRUE(pose) << pose.message();
  EXPECT_DOUBLE_EQ(pose->t.x(), 0.5);
  EXPECT_DOUBLE_EQ(pose->t.y(), -0.5);
  EXPECT_DOUBLE_EQ(pose->t.z(), 0.0);
  EXPECT_NEAR(pose->q.norm(), 1.0, 1e-15);
  EXPECT_NEAR(pose->q.z(), 0.5 / std::sqrt(1.25), 1e-12);
  EXPECT_NEAR(pose->q.w(), 1.0 / std::sqrt(1.25), 1e-12);
  EXPECT_EQ(pose_to_vector(*pose)[6], pose->q.w());

  const std::array<float, 7> zero_q = {0.5F, 0.5F, 0.5F, 0.5F, 0.5F, 0.5F, 0.5F};
  auto bad = pose_from_outputs(s, zero_q);
  ASSERT_FALSE(bad);
  EXPECT_THAT(bad.message(), ::testing::HasSubstr("cannot be normalised"));
}

// A relative pose turned by `yaw_deg` about the camera's vertical (y) axis, its quaternion negated
// when `negate` (the same rotation).
platform::Pose turned(double yaw_deg, bool negate) {
  platform::Pose p;
  p.q = Eigen::Quaterniond(Eigen::AngleAxisd(yaw_deg * M_PI / 180.0, Eigen::Vector3d::UnitY()));
  if (negate) p.q.coeffs() *= -1.0;
  return p;
}

TEST(PoseScalingTest, TargetsAreOneQuaternionPerRotationAndContinuousAcrossTheHalfTurn) {
  for (const double yaw : {-80.0, -30.0, 0.0, 30.0, 150.0, 179.0, 180.0, 181.0, 210.0, 260.0}) {
    const PoseVector a = pose_to_vector(turned(yaw, false));
    const PoseVector b = pose_to_vector(turned(yaw, true));
    for (std::size_t i = 0; i < 7; ++i) EXPECT_DOUBLE_EQ(a[i], b[i]) << "yaw " << yaw << " component " << i;
    EXPECT_GE(a[6] + a[4], 0.0) << yaw;
  }
  // Opposite-direction loop closures (about 180°) get nearby targets on both sides of the half turn,
  // not qy = +1 on one side and -1 on the other.
  const PoseVector before = pose_to_vector(turned(179.0, false));
  const PoseVector after = pose_to_vector(turned(181.0, true));
  EXPECT_NEAR(before[4], after[4], 1e-3);
  EXPECT_NEAR(before[4], 1.0, 1e-3);
  EXPECT_NEAR(before[6], -after[6], 1e-12);  // qw passes through 0
  // Same-direction ones (about 0°) likewise.
  EXPECT_NEAR(pose_to_vector(turned(-2.0, true))[6], pose_to_vector(turned(2.0, false))[6], 1e-12);
  EXPECT_GT(pose_to_vector(turned(0.0, true))[6], 0.99);
}

TEST(PoseScalingTest, JsonRoundTripIsExactAndStrict) {
  PoseScaling s = sample_scaling();
  s.min[0] = -0.1 - 0.2;  // not representable briefly: exercises 17-digit output
  auto back = pose_scaling_from_json(to_json(s));
  ASSERT_TRUE(back) << back.message();
  EXPECT_EQ(*back, s);

  PoseScaling empty = s;
  empty.max[6] = empty.min[6];
  auto v = validate(empty);
  ASSERT_FALSE(v);
  EXPECT_THAT(v.message(), ::testing::HasSubstr("pose_scaling.max[qw]"));
  EXPECT_FALSE(
      pose_scaling_from_json(R"({"components":["tx","ty","tz","qw","qx","qy","qz"],"min":[0,0,0,0,0,0,0],
                                         "max":[1,1,1,1,1,1,1]})"));
  EXPECT_FALSE(pose_scaling_from_json(R"({"min":[0,0,0,0,0,0],"max":[1,1,1,1,1,1]})"));
}

}  // namespace
}  // namespace retrace::models
