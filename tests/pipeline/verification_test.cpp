// Geometric verification on a synthetic scene with a known pose: a textured plane 6 m in front of
// a rectified stereo rig (the right image is the left one shifted by the plane's disparity), seen
// again from a query camera at a known T_match_query (the plane warped by its homography). PnP must
// recover that pose to centimetres; an unrelated image must not verify. Then the match stage: a
// false candidate with a perfect descriptor score is rejected because geometry disagrees, a true one
// is accepted with the PnP pose; and the receding-sequence rule for opposite views.
#include "pipeline/verification.h"

#include <cmath>
#include <cstring>
#include <random>

#include <gtest/gtest.h>
#include <opencv2/core/eigen.hpp>
#include <opencv2/imgproc.hpp>

#include "models/pose_scaling.h"
#include "pipeline/stages.h"

namespace retrace::pipeline {
namespace {

constexpr int kWidth = 640;
constexpr int kHeight = 480;
constexpr double kPlaneDepth = 6.0;
constexpr double kBaseline = 0.3;

PinholeCamera camera() { return {400.0, 400.0, 319.5, 239.5, {0, 0, 0, 0, 0}}; }

// Blobs and edges of many sizes: corners for ORB everywhere, different for every seed.
cv::Mat texture(unsigned seed) {
  cv::Mat image(kHeight, kWidth, CV_8UC1, cv::Scalar(128));
  std::mt19937 rng(seed);
  std::uniform_int_distribution<int> x(0, kWidth), y(0, kHeight), r(3, 25), v(0, 255);
  for (int i = 0; i < 900; ++i) {
    if (i % 2 == 0) {
      cv::circle(image, {x(rng), y(rng)}, r(rng), cv::Scalar(v(rng)), cv::FILLED);
    } else {
      const cv::Point p(x(rng), y(rng));
      cv::rectangle(image, p, p + cv::Point(r(rng), r(rng)), cv::Scalar(v(rng)), cv::FILLED);
    }
  }
  return image;
}

// The plane z = kPlaneDepth of the match camera, seen from a camera at T_match_query.
cv::Mat view_from(const cv::Mat& match_image, const platform::Pose& T_match_query) {
  const platform::Pose T_query_match = T_match_query.inverse();
  const Eigen::Matrix3d R = T_query_match.rotation();
  const Eigen::Vector3d t = T_query_match.t;
  Eigen::Matrix3d K;
  K << camera().fx, 0, camera().cx, 0, camera().fy, camera().cy, 0, 0, 1;
  const Eigen::Vector3d n(0, 0, 1);
  const Eigen::Matrix3d H = K * (R + t * n.transpose() / kPlaneDepth) * K.inverse();
  cv::Mat Hcv;
  cv::eigen2cv(H, Hcv);
  cv::Mat out;
  cv::warpPerspective(match_image, out, Hcv, match_image.size(), cv::INTER_LINEAR, cv::BORDER_CONSTANT,
                      cv::Scalar(128));
  return out;
}

cv::Mat right_of(const cv::Mat& left) {
  // A point at depth z appears fx * b / z pixels further left in the right camera.
  const double disparity = camera().fx * kBaseline / kPlaneDepth;
  const cv::Mat shift = (cv::Mat_<double>(2, 3) << 1, 0, -disparity, 0, 1, 0);
  cv::Mat out;
  cv::warpAffine(left, out, shift, left.size(), cv::INTER_LINEAR, cv::BORDER_CONSTANT, cv::Scalar(128));
  return out;
}

platform::Pose known_pose() {
  platform::Pose T_match_query;
  T_match_query.t = Eigen::Vector3d(0.4, -0.05, -1.2);  // the query 1.2 m behind, a little right
  T_match_query.q = Eigen::Quaterniond(Eigen::AngleAxisd(0.08, Eigen::Vector3d::UnitY()) *
                                       Eigen::AngleAxisd(0.02, Eigen::Vector3d::UnitX()));
  return T_match_query;
}

StereoGeometry rig() { return {camera(), kBaseline}; }

TEST(Verification, StereoDepthOfAPlaneIsItsDistance) {
  const cv::Mat left = texture(1);
  const KeyframeGeometry g = extract_geometry(left, right_of(left), rig(), VerificationOptions{});
  ASSERT_GT(g.with_depth, 100) << "of " << g.pixels.size() << " features";
  int near_plane = 0;
  for (const auto& p : g.points) {
    if (p.z > 0 && std::abs(p.z - kPlaneDepth) < 0.3) ++near_plane;
  }
  // Nearly every stereo match is right: a wrong row match would put the point metres off.
  EXPECT_GT(near_plane, 0.95 * g.with_depth);
  EXPECT_GT(g.bytes(), g.pixels.size() * 32);
}

TEST(Verification, PnpRecoversAKnownPoseToCentimetres) {
  const cv::Mat match = texture(2);
  const VerificationOptions options;
  const KeyframeGeometry keyframe = extract_geometry(match, right_of(match), rig(), options);
  const KeyframeGeometry query = extract_geometry(view_from(match, known_pose()), {}, rig(), options);
  const VerificationResult r = verify_pnp(query, keyframe, camera(), options);
  ASSERT_TRUE(r.verified) << r.reason;
  EXPECT_GE(r.inliers, options.min_inliers);
  EXPECT_LT((r.T_match_query.t - known_pose().t).norm(), 0.05);
  EXPECT_LT(platform::rotation_angle(r.T_match_query.q, known_pose().q) * 180 / M_PI, 0.5);
}

TEST(Verification, AnUnrelatedViewDoesNotVerify) {
  const cv::Mat match = texture(3);
  const VerificationOptions options;
  const KeyframeGeometry keyframe = extract_geometry(match, right_of(match), rig(), options);
  const KeyframeGeometry query = extract_geometry(texture(4), {}, rig(), options);
  const VerificationResult r = verify_pnp(query, keyframe, camera(), options);
  EXPECT_FALSE(r.verified);
  EXPECT_LT(r.inliers, options.min_inliers);
  EXPECT_FALSE(r.reason.empty());
}

TEST(Verification, AMonocularKeyframeCannotBeVerified) {
  const cv::Mat match = texture(5);
  const VerificationOptions options;
  const KeyframeGeometry keyframe = extract_geometry(match, {}, rig(), options);
  EXPECT_EQ(keyframe.with_depth, 0);
  const VerificationResult r =
      verify_pnp(extract_geometry(match, {}, rig(), options), keyframe, camera(), options);
  EXPECT_FALSE(r.verified);
  EXPECT_NE(r.reason.find("stereo depth"), std::string::npos) << r.reason;
}

TEST(KeyframeGeometryBlob, RoundTripsAndRefusesEveryTruncationAndBadValue) {
  const cv::Mat left = texture(6);
  KeyframeGeometry g = extract_geometry(left, right_of(left), rig(), VerificationOptions{});
  ASSERT_GT(g.with_depth, 0);
  g.structure.landmarks = {{3.0F, -1.5F, 9.0F}, {7.25F, 4.0F, 3.5F}};
  const auto bytes = serialise(g);
  auto back = parse_geometry(bytes);
  ASSERT_TRUE(back) << back.message();
  EXPECT_EQ(back->pixels, g.pixels);
  EXPECT_EQ(back->points, g.points);
  EXPECT_EQ(back->with_depth, g.with_depth);
  EXPECT_EQ(cv::norm(back->descriptors, g.descriptors, cv::NORM_HAMMING), 0.0);
  ASSERT_EQ(back->structure.landmarks.size(), 2u);
  EXPECT_EQ(back->structure.landmarks[1].x, 7.25F);
  EXPECT_EQ(back->structure.landmarks[1].weight, 3.5F);
  EXPECT_TRUE(parse_geometry({})->empty()) << "no geometry stored is no geometry";

  for (std::size_t n = 1; n < bytes.size(); n += 97) {
    auto cut = parse_geometry(std::span(bytes).first(n));
    EXPECT_FALSE(cut) << n << " bytes";
  }
  auto bad_magic = bytes;
  bad_magic[0] = 'X';
  EXPECT_NE(parse_geometry(bad_magic).message().find("RGEO"), std::string::npos);
  auto bad_depth = bytes;
  const float minus = -1.0F;
  std::memcpy(bad_depth.data() + 12 + 16, &minus, sizeof minus);  // feature 0's z
  EXPECT_NE(parse_geometry(bad_depth).message().find("negative depth"), std::string::npos);
}

TEST(VerificationOptions, ConfigErrorsNameTheKey) {
  auto config = platform::Config::parse("[verification]\nmin_inliers = 3\n", "v.toml");
  ASSERT_TRUE(config) << config.message();
  auto table = config->root().table("verification");
  ASSERT_TRUE(table);
  VerificationOptions options;
  const auto status = load_options(*table, options);
  ASSERT_FALSE(status);
  EXPECT_NE(status.message().find("verification.min_inliers"), std::string::npos) << status.message();
  EXPECT_NE(status.message().find("v.toml:2"), std::string::npos) << status.message();
}

// --- The match stage ---------------------------------------------------------------------------

EncodedKeyframe keyframe(std::uint64_t id, double s_m, std::vector<float> descriptor,
                         KeyframeGeometry geometry) {
  EncodedKeyframe k;
  k.ref = {id, static_cast<platform::TimeNs>(id) * 1'000'000'000, s_m, 1};
  k.descriptor = std::move(descriptor);
  k.geometry = std::move(geometry);
  return k;
}

std::vector<float> one_hot(std::size_t n, std::size_t i) {
  std::vector<float> v(n, 0.0F);
  v[i] = 1.0F;
  return v;
}

TEST(VerifiedMatchStage, AFalseCandidateWithAPerfectScoreIsRejectedAndATrueOneCarriesThePnpPose) {
  constexpr std::size_t kDim = 16;
  MatchOptions match;
  match.min_database = 1;
  match.exclude_recent_m = 10;
  const VerificationOptions options;
  const PinholeCamera cam = camera();
  MatchStage stage(match, ConfidenceOptions{}, kDim, 1, options, &cam);

  const cv::Mat place_a = texture(10);
  const cv::Mat place_b = texture(11);
  stage.process(
      keyframe(0, 0.0, one_hot(kDim, 0), extract_geometry(place_a, right_of(place_a), rig(), options)));
  stage.process(
      keyframe(1, 20.0, one_hot(kDim, 1), extract_geometry(place_b, right_of(place_b), rig(), options)));

  // Descriptor identical to place A's (score 1, above tau_strong), but the image is another place:
  // confidence sharing alone would accept it; geometry refuses.
  MatchedKeyframe wrong =
      stage.process(keyframe(2, 60.0, one_hot(kDim, 0), extract_geometry(texture(12), {}, rig(), options)));
  ASSERT_EQ(wrong.closures.size(), 1u);
  EXPECT_FALSE(wrong.closures[0].accepted);
  EXPECT_NE(wrong.closures[0].reason.find("not verified"), std::string::npos) << wrong.closures[0].reason;
  EXPECT_EQ(wrong.closures[0].verification.method, "pnp");
  EXPECT_FALSE(wrong.closures[0].relative_pose);

  // Place B seen again from a known pose, with a descriptor that ranks place A first: the second
  // nearest keyframe verifies, and its PnP pose is published.
  std::vector<float> mostly_a = one_hot(kDim, 0);
  mostly_a[1] = 0.8F;
  const float norm = std::sqrt(1.0F + 0.64F);
  for (auto& x : mostly_a) x /= norm;
  MatchedKeyframe right = stage.process(
      keyframe(3, 80.0, mostly_a, extract_geometry(view_from(place_b, known_pose()), {}, rig(), options)));
  ASSERT_EQ(right.closures.size(), 1u);
  const auto& closure = right.closures[0];
  ASSERT_TRUE(closure.accepted) << closure.reason;
  EXPECT_EQ(closure.match.keyframe, 1u);
  EXPECT_EQ(closure.direction, Direction::kSame);
  EXPECT_EQ(closure.pose_source, "pnp");
  EXPECT_GE(closure.verification.inliers, options.min_inliers);
  ASSERT_TRUE(closure.relative_pose);
  EXPECT_LT((closure.relative_pose->t - known_pose().t).norm(), 0.05);
  EXPECT_FALSE(right.pose_inputs[0]) << "a verified closure needs no regression";
}

// --- A rig of two cameras: a front stereo pair and a rear camera (docs/rigs.md) -------------------

// Camera axes on the vehicle (x forward, y left, z up) for a level camera looking along yaw.
platform::Pose mounted(double yaw_rad, const Eigen::Vector3d& at) {
  Eigen::Matrix3d R;
  const Eigen::Vector3d ahead(std::cos(yaw_rad), std::sin(yaw_rad), 0);
  R.col(0) = Eigen::Vector3d(std::sin(yaw_rad), -std::cos(yaw_rad), 0);  // x right
  R.col(1) = -Eigen::Vector3d::UnitZ();                                  // y down
  R.col(2) = ahead;                                                      // z forward
  platform::Pose T;
  T.q = Eigen::Quaterniond(R);
  T.t = at;
  return T;
}

constexpr int kFront = 0;
constexpr int kRear = 2;

std::vector<RigCamera> front_and_rear() {
  return {{kFront, camera(), mounted(0.0, {1.0, 0.15, 2.5})},
          {kRear, camera(), mounted(M_PI, {-1.2, 0.0, 2.4})}};
}

MatchStage rig_stage(std::size_t dim, const VerificationOptions& verification = {}) {
  MatchOptions match;
  match.min_database = 1;
  match.exclude_recent_m = 10;
  const PinholeCamera cam = camera();
  MatchStage stage(match, ConfidenceOptions{}, static_cast<int>(dim), 1, verification, &cam);
  stage.set_rig(front_and_rear());
  return stage;
}

EncodedView view(int camera, std::vector<float> descriptor, KeyframeGeometry geometry) {
  return {camera, std::move(descriptor), std::move(geometry)};
}

TEST(RigMatchStage, ARearViewNowVerifiesAgainstAFrontViewThenAndThePoseComposesIntoTheVehicleFrame) {
  constexpr std::size_t kDim = 16;
  MatchStage stage = rig_stage(kDim);
  const VerificationOptions options;
  const auto rig_cameras = front_and_rear();
  const cv::Mat place = texture(21);
  // Then: the front pair at the place (stereo depth), the rear camera at something else.
  EncodedKeyframe then =
      keyframe(0, 0.0, one_hot(kDim, 0), extract_geometry(place, right_of(place), rig(), options));
  then.views.push_back(
      view(kRear, one_hot(kDim, 5), extract_geometry(texture(22), {}, StereoGeometry{}, options)));
  stage.process(std::move(then));
  // Now, driving back: the front pair sees an unrelated place, the rear camera sees the place from
  // a known pose relative to the front camera then.
  EncodedKeyframe now = keyframe(1, 40.0, one_hot(kDim, 7),
                                 extract_geometry(texture(23), right_of(texture(23)), rig(), options));
  now.views.push_back(view(kRear, one_hot(kDim, 0),
                           extract_geometry(view_from(place, known_pose()), {}, StereoGeometry{}, options)));
  MatchedKeyframe out = stage.process(std::move(now));

  ASSERT_EQ(out.closures.size(), 1u);
  const auto& closure = out.closures[0];
  ASSERT_TRUE(closure.accepted) << closure.reason;
  EXPECT_EQ(closure.query.camera, kRear);
  EXPECT_EQ(closure.match.camera, kFront);
  EXPECT_EQ(closure.match.keyframe, 0u);
  EXPECT_EQ(closure.pose_source, "pnp");
  EXPECT_EQ(closure.view, Direction::kSame) << "features matched, so the views face the same way";
  EXPECT_EQ(closure.direction, Direction::kOpposite)
      << "a rear view matching a front view: the vehicle turned";
  ASSERT_TRUE(closure.relative_pose);
  EXPECT_LT((closure.relative_pose->t - known_pose().t).norm(), 0.05);
  // The vehicle pose now in the vehicle frame then, from the cameras' extrinsics and the truth.
  const platform::Pose truth =
      rig_cameras[0].T_vehicle_cam * known_pose() * rig_cameras[1].T_vehicle_cam.inverse();
  ASSERT_TRUE(closure.relative_pose_vehicle);
  EXPECT_LT((closure.relative_pose_vehicle->t - truth.t).norm(), 0.05);
  EXPECT_LT(platform::rotation_angle(closure.relative_pose_vehicle->q, truth.q), 0.5 * M_PI / 180.0);
  EXPECT_GT(platform::rotation_angle(closure.relative_pose_vehicle->q, Eigen::Quaterniond::Identity()),
            0.9 * M_PI)
      << "the vehicle faces about the other way";
}

TEST(RigMatchStage, AFrontViewWithDepthVerifiesAgainstAMonocularRearViewInTheDatabase) {
  constexpr std::size_t kDim = 16;
  MatchStage stage = rig_stage(kDim);
  const VerificationOptions options;
  const cv::Mat place = texture(31);
  // Then: the rear camera (no depth) saw the place from where the front pair will be at a known
  // offset: the plane lives in the front camera now, the rear view then is at T_front_rear.
  const platform::Pose T_front_rear = known_pose();
  EncodedKeyframe then = keyframe(0, 0.0, one_hot(kDim, 3),
                                  extract_geometry(texture(32), right_of(texture(32)), rig(), options));
  then.views.push_back(view(kRear, one_hot(kDim, 0),
                            extract_geometry(view_from(place, T_front_rear), {}, StereoGeometry{}, options)));
  stage.process(std::move(then));
  MatchedKeyframe out = stage.process(
      keyframe(1, 40.0, one_hot(kDim, 0), extract_geometry(place, right_of(place), rig(), options)));

  ASSERT_EQ(out.closures.size(), 1u);
  const auto& closure = out.closures[0];
  ASSERT_TRUE(closure.accepted) << closure.reason;
  EXPECT_EQ(closure.query.camera, kFront);
  EXPECT_EQ(closure.match.camera, kRear);
  ASSERT_TRUE(closure.relative_pose);
  // T_match_query is the front camera now in the rear camera's frame then.
  const platform::Pose expected = T_front_rear.inverse();
  EXPECT_LT((closure.relative_pose->t - expected.t).norm(), 0.05);
  EXPECT_LT(platform::rotation_angle(closure.relative_pose->q, expected.q), 0.5 * M_PI / 180.0);
}

TEST(RigMatchStage, AVerifiedPoseWhoseHeadingOdometryContradictsIsNotAccepted) {
  constexpr std::size_t kDim = 16;
  // The heading check alone: this odometry drives straight on, which the position check (the next
  // test) would hold against every closure here.
  VerificationOptions options;
  options.odometry_window_m = 0;
  MatchStage stage = rig_stage(kDim, options);
  const cv::Mat place_a = texture(51);
  const cv::Mat place_b = texture(52);
  auto with_yaw = [](EncodedKeyframe k, double yaw_rad) {
    k.ref.odometry_yaw_rad = yaw_rad;
    return k;
  };
  stage.process(with_yaw(
      keyframe(0, 0.0, one_hot(kDim, 0), extract_geometry(place_a, right_of(place_a), rig(), options)), 0.0));
  stage.process(with_yaw(
      keyframe(1, 2.0, one_hot(kDim, 1), extract_geometry(place_b, right_of(place_b), rig(), options)), 0.0));
  // Back at A and then at B, seen from the same known pose each time, with odometry that agrees:
  // both verify.
  const cv::Mat again_a = view_from(place_a, known_pose());
  const cv::Mat again_b = view_from(place_b, known_pose());
  MatchedKeyframe first = stage.process(
      with_yaw(keyframe(2, 40.0, one_hot(kDim, 0), extract_geometry(again_a, {}, rig(), options)), 0.3));
  ASSERT_EQ(first.closures.size(), 1u);
  ASSERT_TRUE(first.closures[0].accepted) << first.closures[0].reason;
  MatchedKeyframe second = stage.process(
      with_yaw(keyframe(3, 42.0, one_hot(kDim, 1), extract_geometry(again_b, {}, rig(), options)), 0.3));
  ASSERT_EQ(second.closures.size(), 1u);
  EXPECT_TRUE(second.closures[0].accepted) << second.closures[0].reason;
  // The same view of B again, but odometry says the vehicle turned 30 deg in the 2 m since: the PnP
  // heading (unchanged) contradicts it, so it is not accepted, and the reason says why.
  MatchedKeyframe turned = stage.process(
      with_yaw(keyframe(4, 44.0, one_hot(kDim, 1), extract_geometry(again_b, {}, rig(), options)),
               0.3 + 30.0 * M_PI / 180.0));
  ASSERT_EQ(turned.closures.size(), 1u);
  EXPECT_FALSE(turned.closures[0].accepted);
  EXPECT_NE(turned.closures[0].reason.find("consistency_yaw_deg"), std::string::npos)
      << turned.closures[0].reason;
  // Beyond the window the check no longer applies: nothing recent to contradict.
  MatchedKeyframe later = stage.process(
      with_yaw(keyframe(5, 60.0, one_hot(kDim, 1), extract_geometry(again_b, {}, rig(), options)), 2.0));
  ASSERT_EQ(later.closures.size(), 1u);
  EXPECT_TRUE(later.closures[0].accepted) << later.closures[0].reason;
}

TEST(RigMatchStage, AVerifiedPoseThatDeadReckoningContradictsIsNotAccepted) {
  constexpr std::size_t kDim = 16;
  const VerificationOptions options;  // odometry check: 80 m window, 2 m + 10 %
  auto with_yaw = [](EncodedKeyframe k, double yaw_rad) {
    k.ref.odometry_yaw_rad = yaw_rad;
    return k;
  };
  const cv::Mat place = texture(61);
  const cv::Mat again = view_from(place, known_pose());  // 1.2 m from where the keyframe was taken
  // Straight on for 40 m: back at the place, says PnP; 40 m from it, says odometry.
  MatchStage straight = rig_stage(kDim);
  straight.process(with_yaw(
      keyframe(0, 0.0, one_hot(kDim, 0), extract_geometry(place, right_of(place), rig(), options)), 0.0));
  MatchedKeyframe contradicted = straight.process(
      with_yaw(keyframe(1, 40.0, one_hot(kDim, 0), extract_geometry(again, {}, rig(), options)), 0.0));
  ASSERT_EQ(contradicted.closures.size(), 1u);
  EXPECT_FALSE(contradicted.closures[0].accepted);
  EXPECT_NE(contradicted.closures[0].reason.find("dead reckoning"), std::string::npos)
      << contradicted.closures[0].reason;
  // Round a 40 m circle instead (keyframes every 2 m, turning 18 deg each): odometry agrees.
  MatchStage circle = rig_stage(kDim);
  circle.process(with_yaw(
      keyframe(0, 0.0, one_hot(kDim, 0), extract_geometry(place, right_of(place), rig(), options)), 0.0));
  for (std::uint64_t k = 1; k < 20; ++k) {
    circle.process(with_yaw(keyframe(k, 2.0 * static_cast<double>(k), one_hot(kDim, 1 + k % 15), {}),
                            2 * M_PI * static_cast<double>(k) / 20.0));
  }
  MatchedKeyframe closed = circle.process(
      with_yaw(keyframe(20, 40.0, one_hot(kDim, 0), extract_geometry(again, {}, rig(), options)), 2 * M_PI));
  ASSERT_EQ(closed.closures.size(), 1u);
  EXPECT_TRUE(closed.closures[0].accepted) << closed.closures[0].reason;
}

TEST(RigMatchStage, EveryViewIsARowAndCountsInTheMemoryPerKeyframe) {
  constexpr std::size_t kDim = 16;
  MatchStage one = rig_stage(kDim);
  MatchStage two = rig_stage(kDim);
  const VerificationOptions options;
  const cv::Mat place = texture(41);
  one.process(keyframe(0, 0.0, one_hot(kDim, 0), extract_geometry(place, right_of(place), rig(), options)));
  EncodedKeyframe both =
      keyframe(0, 0.0, one_hot(kDim, 0), extract_geometry(place, right_of(place), rig(), options));
  both.views.push_back(
      view(kRear, one_hot(kDim, 1), extract_geometry(texture(42), {}, StereoGeometry{}, options)));
  two.process(std::move(both));
  EXPECT_EQ(one.database().size(), 1u);
  ASSERT_EQ(two.database().size(), 2u);
  EXPECT_EQ(two.database().info(1).camera, kRear);
  EXPECT_GT(two.bytes_per_keyframe(), one.bytes_per_keyframe() + one.database().bytes_per_row());
}

TEST(RecedingSequence, AcceptsAReceedingRunAndRefusesAHubAndASameDirectionRun) {
  VerificationOptions options;  // 6 m, gaps <= 4.5 m, 3 matches
  auto candidate = [](std::uint64_t q, double qs, double ms) {
    Candidate c;
    c.query = q;
    c.query_s = qs;
    c.match = 1000 + q;
    c.match_session = 1;
    c.match_s = ms;
    return c;
  };
  {
    RecedingSequence sequence(options);
    for (int i = 0; i < 4; ++i) sequence.remember(candidate(i, 200.0 + 2 * i, 100.0 - 2 * i));
    const auto run = sequence.run_through(candidate(3, 206.0, 94.0));
    EXPECT_EQ(run.matches, 4);
    EXPECT_EQ(run.distinct, 4);
    EXPECT_DOUBLE_EQ(run.length_m, 6.0);
    EXPECT_TRUE(sequence.sufficient(run));
  }
  {
    // Every query matched to one keyframe that many places resemble.
    RecedingSequence sequence(options);
    for (int i = 0; i < 5; ++i) sequence.remember(candidate(i, 200.0 + 2 * i, 100.0));
    EXPECT_FALSE(sequence.sufficient(sequence.run_through(candidate(4, 208.0, 100.0))));
  }
  {
    // Queries 2 m apart each matched to one of two keyframes: it barely recedes; each keyframe
    // counts once.
    RecedingSequence sequence(options);
    for (int i = 0; i < 4; ++i) {
      Candidate c = candidate(i, 200.0 + 2 * i, i < 2 ? 100.0 : 98.0);
      c.match = i < 2 ? 1 : 2;
      sequence.remember(c);
    }
    Candidate last = candidate(3, 206.0, 98.0);
    last.match = 2;
    EXPECT_FALSE(sequence.sufficient(sequence.run_through(last)));
  }
  {
    // Matches advancing with the query: a same-direction run, no evidence for opposite views.
    RecedingSequence sequence(options);
    for (int i = 0; i < 5; ++i) sequence.remember(candidate(i, 200.0 + 2 * i, 100.0 + 2 * i));
    EXPECT_FALSE(sequence.sufficient(sequence.run_through(candidate(4, 208.0, 108.0))));
  }
  {
    // A hole longer than sequence_max_gap_m splits the run.
    RecedingSequence sequence(options);
    sequence.remember(candidate(0, 200.0, 100.0));
    sequence.remember(candidate(1, 202.0, 98.0));
    sequence.remember(candidate(2, 208.0, 92.0));
    sequence.remember(candidate(3, 210.0, 90.0));
    const auto run = sequence.run_through(candidate(3, 210.0, 90.0));
    EXPECT_EQ(run.matches, 2);
    EXPECT_FALSE(sequence.sufficient(run));
  }
}

TEST(OppositeViewPose, KeepsTheTranslationAndTurnsHalfAboutTheVerticalAxis) {
  platform::Pose regressed;
  regressed.t = Eigen::Vector3d(0.1, 0.0, 6.0);
  regressed.q = Eigen::Quaterniond(Eigen::AngleAxisd(0.3, Eigen::Vector3d::UnitY()));
  const platform::Pose level = models::opposite_view_pose(regressed, -Eigen::Vector3d::UnitY());
  EXPECT_EQ(level.t, regressed.t);
  // A level camera: the query camera's forward axis is the match camera's backward axis.
  EXPECT_NEAR((level.q * Eigen::Vector3d::UnitZ()).z(), -1.0, 1e-12);
  EXPECT_NEAR((level.q * Eigen::Vector3d::UnitY()).y(), 1.0, 1e-12);

  // A camera pitched 6 deg down on two vehicles facing each other: the truth is the half turn of
  // the vehicle, seen from the camera, which is not the half turn about camera y.
  platform::Pose T_vehicle_cam;
  T_vehicle_cam.q =
      Eigen::Quaterniond(Eigen::AngleAxisd(-M_PI / 2, Eigen::Vector3d::UnitZ()) *
                         Eigen::AngleAxisd(-M_PI / 2 - 6 * M_PI / 180, Eigen::Vector3d::UnitX()));
  const Eigen::Quaterniond vehicle_half_turn(Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitZ()));
  const Eigen::Quaterniond truth = T_vehicle_cam.q.conjugate() * vehicle_half_turn * T_vehicle_cam.q;
  const platform::Pose pitched = models::opposite_view_pose(regressed, models::up_in_camera(T_vehicle_cam));
  EXPECT_LT(platform::rotation_angle(pitched.q, truth), 1e-9);
  EXPECT_NEAR(platform::rotation_angle(level.q, truth) * 180 / M_PI, 12.0, 0.1) << "twice the pitch";
}

}  // namespace
}  // namespace retrace::pipeline
