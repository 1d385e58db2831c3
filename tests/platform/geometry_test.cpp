#include "platform/geometry.h"

#include <cmath>

#include <gtest/gtest.h>

#include "tests/support/test_support.h"

namespace retrace::platform {
namespace {

Pose random_pose(std::mt19937_64& rng) {
  std::normal_distribution<double> n(0.0, 1.0);
  Pose p;
  p.t = Eigen::Vector3d(n(rng), n(rng), n(rng)) * 10.0;
  p.q = Eigen::Quaterniond(n(rng), n(rng), n(rng), n(rng)).normalized();
  return p;
}

TEST(Pose, CompositionMatchesMatrixProduct) {
  auto rng = testing::seeded_rng(11);
  for (int i = 0; i < 50; ++i) {
    const Pose a = random_pose(rng);
    const Pose b = random_pose(rng);
    const Eigen::Matrix4d expected = a.matrix() * b.matrix();
    EXPECT_TRUE((a * b).matrix().isApprox(expected, 1e-12));
  }
}

TEST(Pose, InverseUndoesThePose) {
  auto rng = testing::seeded_rng(12);
  for (int i = 0; i < 50; ++i) {
    const Pose a = random_pose(rng);
    const Pose identity = a * a.inverse();
    EXPECT_LT(identity.t.norm(), 1e-12);
    EXPECT_LT(rotation_angle(identity.q, Eigen::Quaterniond::Identity()), 1e-7);
    const Eigen::Vector3d p(1.0, -2.0, 3.0);
    EXPECT_TRUE((a.inverse() * (a * p)).isApprox(p, 1e-12));
  }
}

TEST(Pose, RotationAngleOfAKnownTurn) {
  const Eigen::Quaterniond a(Eigen::AngleAxisd(0.3, Eigen::Vector3d::UnitZ()));
  const Eigen::Quaterniond b(Eigen::AngleAxisd(0.3 + M_PI, Eigen::Vector3d::UnitZ()));
  EXPECT_NEAR(rotation_angle(a, b), M_PI, 1e-9);
  // q and -q are the same rotation.
  EXPECT_NEAR(rotation_angle(a, Eigen::Quaterniond(-a.coeffs())), 0.0, 1e-7);
}

TEST(Trajectory, InterpolatesBetweenSamples) {
  Pose a;
  Pose b;
  b.t = Eigen::Vector3d(10, 0, 0);
  b.q = Eigen::Quaterniond(Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitZ()));
  auto trajectory = Trajectory::from_samples({{1000, a}, {2000, b}});
  ASSERT_TRUE(trajectory.ok());
  auto mid = trajectory->at(1250);
  ASSERT_TRUE(mid.ok());
  EXPECT_NEAR(mid->t.x(), 2.5, 1e-12);
  EXPECT_NEAR(rotation_angle(mid->q, a.q), M_PI / 8, 1e-9);
  EXPECT_TRUE(trajectory->at(2000)->t.isApprox(b.t));
}

TEST(Trajectory, RefusesOutOfSpanAndUnorderedSamples) {
  auto trajectory = Trajectory::from_samples({{1000, Pose{}}, {2000, Pose{}}});
  ASSERT_TRUE(trajectory.ok());
  EXPECT_FALSE(trajectory->at(999).ok());
  EXPECT_FALSE(trajectory->at(2001).ok());
  auto bad = Trajectory::from_samples({{1000, Pose{}}, {1000, Pose{}}});
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.message().find("sample 1"), std::string::npos);
}

}  // namespace
}  // namespace retrace::platform
