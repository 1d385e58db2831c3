// The verifiers on their own (pipeline/verifiers.h), on synthetic keyframe geometry with a known
// pose: 3-D points in front of the match camera with random descriptors, seen again from the query
// camera. PnpVerifier recovers the pose whichever side has the depth and composes it into the
// vehicle frames through the mountings; a relaxed inlier count is honoured; GroundVerifier leaves
// views that odometry says face the same way to PnP and does not try views without road features.
#include "pipeline/verifiers.h"

#include <cmath>
#include <random>

#include <gtest/gtest.h>

#include "platform/planar_pose.h"
#include "tests/pipeline/rig_fixture.h"
#include "tests/support/test_support.h"

namespace retrace::pipeline {
namespace {

PinholeCamera camera() { return fixture::test_camera(); }
RigCamera front() { return fixture::front_camera(); }

struct Pair {
  KeyframeGeometry match, query;
};

// `n` points 4-20 m in front of the match camera, seen by the query camera at T_match_query; the
// match keeps their depth (or the query does, `depth_in_query`), the other side only pixels.
Pair views(std::mt19937_64& rng, const platform::Pose& T_match_query, int n, bool depth_in_query = false) {
  std::uniform_real_distribution<float> x(-6, 6), y(-2, 2), z(4, 20);
  std::uniform_int_distribution<int> byte(0, 255);
  const PinholeCamera c = camera();
  Pair out;
  out.match.descriptors.create(0, 32, CV_8U);
  out.query.descriptors.create(0, 32, CV_8U);
  const platform::Pose T_query_match = T_match_query.inverse();
  for (int i = 0; i < n; ++i) {
    const Eigen::Vector3d p_match(x(rng), y(rng), z(rng));
    const Eigen::Vector3d p_query = T_query_match * p_match;
    if (p_query.z() < 1.0) continue;
    const cv::Point2f in_match(static_cast<float>(c.fx * p_match.x() / p_match.z() + c.cx),
                               static_cast<float>(c.fy * p_match.y() / p_match.z() + c.cy));
    const cv::Point2f in_query(static_cast<float>(c.fx * p_query.x() / p_query.z() + c.cx),
                               static_cast<float>(c.fy * p_query.y() / p_query.z() + c.cy));
    if (in_query.x < 0 || in_query.x >= 640 || in_query.y < 0 || in_query.y >= 480) continue;
    cv::Mat descriptor(1, 32, CV_8U);
    for (int b = 0; b < 32; ++b) descriptor.at<std::uint8_t>(0, b) = static_cast<std::uint8_t>(byte(rng));
    out.match.pixels.push_back(in_match);
    out.query.pixels.push_back(in_query);
    out.match.descriptors.push_back(descriptor);
    out.query.descriptors.push_back(descriptor);
    const auto point = [](const Eigen::Vector3d& p) {
      return cv::Point3f(static_cast<float>(p.x()), static_cast<float>(p.y()), static_cast<float>(p.z()));
    };
    out.match.points.push_back(depth_in_query ? cv::Point3f(0, 0, 0) : point(p_match));
    out.query.points.push_back(depth_in_query ? point(p_query) : cv::Point3f(0, 0, 0));
  }
  (depth_in_query ? out.query : out.match).with_depth = static_cast<int>(out.match.pixels.size());
  return out;
}

platform::Pose known_pose() {
  platform::Pose T;
  T.t = {0.4, -0.1, 1.5};
  T.q = Eigen::Quaterniond(Eigen::AngleAxisd(6 * M_PI / 180, Eigen::Vector3d::UnitY()));
  return T;
}

DatabaseRow row_of(KeyframeGeometry geometry) {
  DatabaseRow row;
  row.ref.keyframe = 3;
  row.geometry = std::move(geometry);
  return row;
}

TEST(PnpVerifier, RecoversTheKnownPoseAndComposesItIntoTheVehicleFrames) {
  std::mt19937_64 rng = testing::seeded_rng(31);
  const Pair pair = views(rng, known_pose(), 200);
  const RigCameras rig(camera(), {front()});
  const DatabaseRow match = row_of(pair.match);
  const QueryView query{0, {}, &pair.query};
  const auto check = PnpVerifier(VerificationOptions{}).check(query, match, rig);
  ASSERT_TRUE(check);
  ASSERT_TRUE(check->verified) << check->reason;
  EXPECT_EQ(check->method, "pnp");
  EXPECT_LT((check->T_match_query.t - known_pose().t).norm(), 0.02);
  EXPECT_LT(platform::rotation_angle(check->T_match_query.q, known_pose().q) * 180 / M_PI, 0.2);
  ASSERT_TRUE(check->T_match_query_vehicle);
  const platform::Pose expected = front().T_vehicle_cam * known_pose() * front().T_vehicle_cam.inverse();
  EXPECT_LT((check->T_match_query_vehicle->t - expected.t).norm(), 0.02);
  EXPECT_EQ(vehicle_direction(*check->T_match_query_vehicle), Direction::kSame);
}

TEST(PnpVerifier, UsesTheQuerysDepthWhenTheMatchHasNoneAndInvertsThePose) {
  std::mt19937_64 rng = testing::seeded_rng(31);
  const Pair pair = views(rng, known_pose(), 200, true);
  const RigCameras rig(camera(), {front()});
  const DatabaseRow match = row_of(pair.match);
  const QueryView query{0, {}, &pair.query};
  const auto check = PnpVerifier(VerificationOptions{}).check(query, match, rig);
  ASSERT_TRUE(check && check->verified) << (check ? check->reason : "not tried");
  EXPECT_LT((check->T_match_query.t - known_pose().t).norm(), 0.02);
}

TEST(PnpVerifier, TooFewPointsFailWithTheReasonUnlessARelaxedCountIsAsked) {
  std::mt19937_64 rng = testing::seeded_rng(31);
  Pair pair = views(rng, known_pose(), 40);
  // Keep 12 points: under min_inliers 20, over a relaxed 8.
  for (auto* g : {&pair.match, &pair.query}) {
    g->pixels.resize(12);
    g->points.resize(12);
    g->descriptors = g->descriptors.rowRange(0, 12).clone();
  }
  pair.match.with_depth = 12;
  const RigCameras rig(camera(), {front()});
  const DatabaseRow match = row_of(pair.match);
  const QueryView query{0, {}, &pair.query};
  const PnpVerifier pnp{VerificationOptions{}};
  const auto strict = pnp.check(query, match, rig);
  ASSERT_TRUE(strict);
  EXPECT_FALSE(strict->verified);
  EXPECT_NE(strict->reason.find("fewer than min_inliers 20"), std::string::npos) << strict->reason;
  const auto relaxed = pnp.check(query, match, rig, 8);
  ASSERT_TRUE(relaxed);
  EXPECT_TRUE(relaxed->verified) << relaxed->reason;
  // Without features there is nothing to try.
  const KeyframeGeometry none;
  EXPECT_FALSE(pnp.check(QueryView{0, {}, &none}, match, rig));
}

TEST(GroundVerifier, LeavesSameFacingViewsToPnpAndDoesNotTryViewsWithoutRoadFeatures) {
  const RigCameras rig(camera(), {front()});
  KeyframeGeometry with_ground;
  with_ground.ground.points = {{3, 0}, {4, 1}, {5, -1}};
  with_ground.ground.descriptors = cv::Mat::zeros(3, 32, CV_8U);
  DatabaseRow match = row_of(with_ground);
  match.ref.session = 1;
  match.ref.odometry_yaw_rad = 0.0;
  KeyframeRef query_ref;
  query_ref.session = 1;
  query_ref.odometry_yaw_rad = 0.1;  // facing the same way by odometry
  const GroundVerifier ground{GroundCheckOptions{}};
  const QueryView query{0, {}, &with_ground};
  EXPECT_FALSE(ground.check(query_ref, query, match, rig)) << "same-facing views are PnP's";
  query_ref.odometry_yaw_rad = M_PI;  // facing back: tried (and refused: three features)
  const auto tried = ground.check(query_ref, query, match, rig);
  ASSERT_TRUE(tried);
  EXPECT_FALSE(tried->verified);
  EXPECT_EQ(tried->method, "ground");
  const KeyframeGeometry none;
  EXPECT_FALSE(ground.check(query_ref, QueryView{0, {}, &none}, match, rig));
}

}  // namespace
}  // namespace retrace::pipeline
