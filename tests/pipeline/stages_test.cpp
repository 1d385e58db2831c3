// The encode and regress stages on their own. Encode: small random models through the reference
// engine, on a frame from a buffer pool (descriptor size and unit norm, the branch vector, the
// thumbnail, the buffer handed back, errors naming the keyframe). Regress: a stand-in regressor
// whose outputs are the scaled ground truth, so the stage's unscaling and its inversion to
// T_match_query are checked against known world poses of the two cameras.
#include "pipeline/stages.h"

#include <cmath>
#include <map>
#include <random>

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>

#include "models/preprocess.h"
#include "models/random_model.h"
#include "pipeline/structure_check.h"
#include "tests/pipeline/rig_fixture.h"
#include "tests/support/test_support.h"

namespace retrace::pipeline {
namespace {

using platform::Pose;

// --- Encode -----------------------------------------------------------------------------------

struct LoadedModel {
  std::unique_ptr<models::ModelFile> file;
  std::unique_ptr<models::InferenceEngine> engine;
};

LoadedModel random_model(const testing::ScratchDir& dir, const std::string& spec, std::uint64_t seed) {
  LoadedModel m;
  auto network = models::network_preset(spec);
  EXPECT_TRUE(network) << network.message();
  const std::string path = dir.file(std::to_string(seed) + ".safetensors");
  auto written = models::write_random_model(path, *network, {seed, true});
  EXPECT_TRUE(written) << written.message();
  auto file = models::ModelFile::open(path);
  EXPECT_TRUE(file) << file.message();
  m.file = std::make_unique<models::ModelFile>(std::move(*file));
  auto engine = models::make_engine(*m.file, {"reference", 1});
  EXPECT_TRUE(engine) << engine.message();
  m.engine = std::move(*engine);
  return m;
}

// A frame of random pixels in a buffer lent by `pool`.
drivers::Frame random_frame(platform::BufferPool& pool, int width, int height, std::uint32_t seed) {
  drivers::Frame frame;
  frame.width = width;
  frame.height = height;
  frame.format = drivers::PixelFormat::kBgr8;
  frame.t_capture_ns = 1234;
  frame.buffer = pool.acquire();
  std::mt19937 rng(seed);
  for (auto& byte : frame.buffer.bytes()) byte = static_cast<std::uint8_t>(rng());
  return frame;
}

KeyframeJob job_for(drivers::Frame frame, std::uint64_t id) {
  KeyframeJob job;
  job.ref = {id, 5'000'000'000, 42.5, 3};
  job.stamps.capture = frame.t_capture_ns;
  job.stamps.selected = frame.t_capture_ns + 1;
  job.frame = std::move(frame);
  return job;
}

class EncodeStageTest : public ::testing::Test {
 protected:
  EncodeStageTest()
      : dir_("encode_stage"),
        place_(random_model(dir_, "netvlad:vgg16-w1/16@64", 21)),
        pose_(random_model(dir_, "pose_regressor:vgg16-w1/16@64", 22)) {}
  const models::Preprocessing& place_pre() const { return place_.file->metadata().preprocessing; }
  const models::Preprocessing& pose_pre() const { return pose_.file->metadata().preprocessing; }

  testing::ScratchDir dir_;
  LoadedModel place_;
  LoadedModel pose_;
};

TEST_F(EncodeStageTest, GivesAUnitDescriptorOfThePlaceModelsSizeTheBranchAndAThumbnail) {
  constexpr int kWidth = 320, kHeight = 240;
  platform::BufferPool pool(1, kWidth * kHeight * 3);
  EncodeStage stage(*place_.engine, place_pre(), pose_.engine.get(), &pose_pre());
  drivers::Frame frame = random_frame(pool, kWidth, kHeight, 7);
  const cv::Mat image = frame.image().clone();
  ASSERT_EQ(pool.available(), 0U);

  auto encoded = stage.process(job_for(std::move(frame), 9));
  ASSERT_TRUE(encoded) << encoded.message();
  EXPECT_EQ(pool.available(), 1U) << "the frame's buffer goes back to the pool before the next stage";

  EXPECT_EQ(encoded->ref.keyframe, 9U);
  EXPECT_EQ(encoded->ref.session, 3U);
  EXPECT_DOUBLE_EQ(encoded->ref.s_m, 42.5);
  ASSERT_EQ(encoded->descriptor.size(), static_cast<std::size_t>(place_.file->network().output_size()));
  double norm = 0;
  for (float x : encoded->descriptor) norm += double(x) * x;
  EXPECT_NEAR(std::sqrt(norm), 1.0, 1e-5);
  // Exactly what the place engine makes of the preprocessed image.
  auto input = models::preprocess(image, place_pre());
  ASSERT_TRUE(input);
  auto direct = place_.engine->encode(*input);
  ASSERT_TRUE(direct);
  EXPECT_EQ(encoded->descriptor, *direct);

  ASSERT_EQ(encoded->branch.size(), static_cast<std::size_t>(pose_.file->network().branch_vector_size()));
  auto pose_input = models::preprocess(image, pose_pre());
  ASSERT_TRUE(pose_input);
  auto branch = pose_.engine->branch_vector(*pose_input);
  ASSERT_TRUE(branch);
  EXPECT_EQ(encoded->branch, *branch);

  const cv::Mat thumbnail = cv::imdecode(encoded->thumbnail_jpeg, cv::IMREAD_COLOR);
  ASSERT_FALSE(thumbnail.empty()) << "the thumbnail is a JPEG";
  EXPECT_EQ(thumbnail.cols, 160);
  EXPECT_EQ(thumbnail.rows, 120);  // aspect ratio kept
  EXPECT_TRUE(encoded->geometry.empty()) << "no rig, no geometry";

  EXPECT_EQ(encoded->stamps.capture, 1234);
  EXPECT_EQ(encoded->stamps.selected, 1235);
  EXPECT_GT(encoded->stamps.encode_start, 0);
  EXPECT_GE(encoded->stamps.encode_end, encoded->stamps.encode_start);
}

// The structure check's block matching runs on a thread of its own beside the CNN and the
// features (`beside`, the default) or after them on the encode thread: the same landmarks either
// way, and the stamps say which ran where. The pair: random texture, the partner the same image
// 12 px to the left (a wall 8 m ahead of the 0.3 m rig, 2.5 m up: stems' heights on its rows).
TEST_F(EncodeStageTest, BlockMatchingBesideTheCnnGivesTheSameLandmarksAsAfterIt) {
  constexpr int kWidth = 640, kHeight = 480, kDisparity = 12;
  platform::BufferPool pool(2, kWidth * kHeight * 3);
  const StereoGeometry rig{fixture::test_camera(), 0.3};
  std::map<bool, LandmarkSet> landmarks;
  for (const bool beside : {true, false}) {
    VerificationOptions options;
    options.structure.beside = beside;
    EncodeStage stage(*place_.engine, place_pre(), nullptr, nullptr, &rig, options);
    stage.set_rig({fixture::front_camera()});
    KeyframeJob job = job_for(random_frame(pool, kWidth, kHeight, 7), 1);
    const cv::Mat left = job.frame.image();
    job.partner = cv::Mat::zeros(left.size(), left.type());
    left(cv::Rect(kDisparity, 0, kWidth - kDisparity, kHeight))
        .copyTo(job.partner(cv::Rect(0, 0, kWidth - kDisparity, kHeight)));
    auto encoded = stage.process(std::move(job));
    ASSERT_TRUE(encoded) << encoded.message();
    landmarks[beside] = encoded->geometry.structure;
    const auto ms = latency_breakdown(encoded->stamps);
    ASSERT_TRUE(ms.contains("encode.structure") && ms.contains("encode.structure_wait"));
    // After the features, the keyframe waits for all of the block matching; beside them, for what
    // is left of it.
    if (!beside) {
      EXPECT_GE(ms.at("encode.structure_wait") + 1e-6, ms.at("encode.structure"));
    }
    EXPECT_LE(ms.at("encode.structure"), ms.at("encode") + 1e-6);
  }
  ASSERT_GE(landmarks[true].landmarks.size(), 3u);
  ASSERT_EQ(landmarks[true].landmarks.size(), landmarks[false].landmarks.size());
  for (std::size_t i = 0; i < landmarks[true].landmarks.size(); ++i) {
    const Landmark &a = landmarks[true].landmarks[i], &b = landmarks[false].landmarks[i];
    EXPECT_EQ(a.x, b.x);
    EXPECT_EQ(a.y, b.y);
    EXPECT_EQ(a.weight, b.weight);
    EXPECT_NEAR(a.x, 9.0, 0.5) << "the wall stands 8 m ahead of the camera, 1 m ahead of the vehicle origin";
  }
}

TEST_F(EncodeStageTest, WithoutAPoseModelTheBranchIsEmpty) {
  platform::BufferPool pool(1, 128 * 96 * 3);
  EncodeStage stage(*place_.engine, place_pre(), nullptr, nullptr);
  auto encoded = stage.process(job_for(random_frame(pool, 128, 96, 8), 1));
  ASSERT_TRUE(encoded) << encoded.message();
  EXPECT_EQ(encoded->descriptor.size(), static_cast<std::size_t>(place_.file->network().output_size()));
  EXPECT_TRUE(encoded->branch.empty());
}

TEST_F(EncodeStageTest, AnImageItCannotPreprocessIsAnErrorNamingTheKeyframe) {
  EncodeStage stage(*place_.engine, place_pre(), pose_.engine.get(), &pose_pre());
  KeyframeJob job = job_for(drivers::Frame{}, 17);  // no pixels
  auto encoded = stage.process(std::move(job));
  ASSERT_FALSE(encoded);
  EXPECT_NE(encoded.message().find("keyframe 17: preprocess"), std::string::npos) << encoded.message();
}

TEST_F(EncodeStageTest, APoseRegressorAsPlaceModelIsAnErrorNamingTheKeyframeAndTheModel) {
  platform::BufferPool pool(1, 128 * 96 * 3);
  EncodeStage stage(*pose_.engine, pose_pre(), nullptr, nullptr);
  auto encoded = stage.process(job_for(random_frame(pool, 128, 96, 9), 4));
  ASSERT_FALSE(encoded);
  EXPECT_NE(encoded.message().find("keyframe 4: place model: "), std::string::npos) << encoded.message();
  EXPECT_NE(encoded.message().find("needs a place-recognition network"), std::string::npos)
      << encoded.message();
}

// --- Regress ----------------------------------------------------------------------------------

// A pose regressor that answers with fixed outputs and remembers what it was asked.
class FixedRegressor final : public models::InferenceEngine {
 public:
  FixedRegressor() : network_(*models::network_preset("pose_regressor:vgg16-w1/16@64")) {}
  const models::NetworkDescription& network() const override { return network_; }
  std::string describe() const override { return "fixed"; }
  platform::Result<std::vector<float>> encode(const models::FeatureMap&) override {
    return platform::make_error("fixed: no encode");
  }
  platform::Result<std::vector<float>> branch_vector(const models::FeatureMap&) override {
    return platform::make_error("fixed: no branch_vector");
  }
  platform::Result<std::array<float, 7>> regress(const std::vector<float>& a,
                                                 const std::vector<float>& b) override {
    ++calls;
    branch_a = a;
    branch_b = b;
    if (!failure.empty()) return platform::make_error("{}", failure);
    return outputs;
  }

  std::array<float, 7> outputs{};
  std::string failure;
  int calls = 0;
  std::vector<float> branch_a, branch_b;

 private:
  models::NetworkDescription network_;
};

// Ranges unlike the default ones, so a stage that skipped unscaling would be far off.
models::PoseScaling test_scaling() {
  models::PoseScaling s;
  s.min = {-20, -4, -15, -1, -1, -1, -1};
  s.max = {5, 4, 25, 1, 1, 1, 1};
  s.scaled_min = -1;
  s.scaled_max = 1;
  return s;
}

// The regressor's outputs for a relative pose T_query_positive (what it is trained to predict).
std::array<float, 7> outputs_for(const Pose& T_query_positive) {
  const auto scaled = models::scale_pose(test_scaling(), models::pose_to_vector(T_query_positive));
  std::array<float, 7> out{};
  for (std::size_t i = 0; i < out.size(); ++i) out[i] = static_cast<float>(scaled[i]);
  return out;
}

Pose pose(const Eigen::Vector3d& t, const Eigen::Quaterniond& q) { return {t, q.normalized()}; }

MatchedKeyframe accepted_closure(Direction direction) {
  MatchedKeyframe keyframe;
  keyframe.ref.keyframe = 30;
  LoopClosureEvent closure;
  closure.query.keyframe = 30;
  closure.match.keyframe = 4;
  closure.accepted = true;
  closure.direction = direction;
  keyframe.closures.push_back(closure);
  keyframe.pose_inputs.emplace_back(std::make_pair(std::vector<float>{1, 2, 3}, std::vector<float>{4, 5, 6}));
  return keyframe;
}

// A few points, in world coordinates.
std::vector<Eigen::Vector3d> world_points() {
  return {{2, 1, 0.5}, {-3, 4, 1.5}, {5, -2, 2.0}, {0.5, 0.5, 0.2}};
}

// p_match = T_match_query * p_query for every world point seen by both cameras.
void expect_maps_query_into_match(const Pose& T_match_query, const Pose& T_world_query,
                                  const Pose& T_world_match) {
  for (const Eigen::Vector3d& p_world : world_points()) {
    const Eigen::Vector3d p_query = T_world_query.inverse() * p_world;
    const Eigen::Vector3d p_match = T_world_match.inverse() * p_world;
    EXPECT_LT((T_match_query * p_query - p_match).norm(), 1e-4)
        << "p_world " << p_world.transpose() << ": T_match_query maps the query point to "
        << (T_match_query * p_query).transpose() << ", the match camera sees it at " << p_match.transpose();
  }
}

TEST(RegressStage, TMatchQueryMapsQueryCameraPointsIntoTheMatchCamera) {
  // Two cameras at known world poses, about 3 m apart and 25 degrees apart in heading.
  const Pose T_world_query =
      pose({10, 2, 1.4}, Eigen::Quaterniond(Eigen::AngleAxisd(0.4, Eigen::Vector3d::UnitZ())));
  const Pose T_world_match =
      pose({12, 4, 1.3}, Eigen::Quaterniond(Eigen::AngleAxisd(0.83, Eigen::Vector3d::UnitZ()) *
                                            Eigen::AngleAxisd(0.05, Eigen::Vector3d::UnitX())));
  const Pose T_query_match = T_world_query.inverse() * T_world_match;  // the training target
  FixedRegressor regressor;
  regressor.outputs = outputs_for(T_query_match);
  RegressStage stage(&regressor, test_scaling());
  MatchedKeyframe keyframe = accepted_closure(Direction::kSame);

  const auto errors = stage.process(keyframe);
  ASSERT_TRUE(errors.empty()) << errors.front().message;
  EXPECT_EQ(regressor.calls, 1);
  EXPECT_EQ(regressor.branch_a, (std::vector<float>{1, 2, 3})) << "the query's branch first";
  EXPECT_EQ(regressor.branch_b, (std::vector<float>{4, 5, 6}));
  const auto& closure = keyframe.closures[0];
  ASSERT_TRUE(closure.relative_pose);
  EXPECT_EQ(closure.pose_source, "regressor");
  const Pose want = T_world_match.inverse() * T_world_query;
  EXPECT_LT((closure.relative_pose->t - want.t).norm(), 1e-4);
  EXPECT_LT(platform::rotation_angle(closure.relative_pose->q, want.q), 1e-4);
  expect_maps_query_into_match(*closure.relative_pose, T_world_query, T_world_match);
  // The poses are far enough from a pure translation that the inverse would not pass as well.
  EXPECT_GT((closure.relative_pose->inverse().t - want.t).norm(), 1.0);
  EXPECT_GT(keyframe.stamps.regress_start, 0);
  EXPECT_GE(keyframe.stamps.regress_end, keyframe.stamps.regress_start);
}

TEST(RegressStage, OppositeViewsTakeTheHalfTurnAboutUpAndStillMapQueryIntoMatch) {
  // A camera pitched down by 10 degrees (so up is -y tilted towards -z) and a match camera 6 m ahead
  // facing it. A half turn is its own inverse, and so is its translation except along the turn's
  // axis: a level camera with no height difference would not tell T_match_query from its inverse.
  const Eigen::Vector3d up_cam =
      Eigen::AngleAxisd(0.17, Eigen::Vector3d::UnitX()) * -Eigen::Vector3d::UnitY();
  const Pose T_world_query =
      pose({3, -1, 1.5}, Eigen::Quaterniond(Eigen::AngleAxisd(1.1, Eigen::Vector3d::UnitZ()) *
                                            Eigen::AngleAxisd(-M_PI / 2, Eigen::Vector3d::UnitX())));
  const Pose T_query_match = pose({0.4, 0.2, 6.0}, Eigen::Quaterniond(Eigen::AngleAxisd(M_PI, up_cam)));
  const Pose T_world_match = T_world_query * T_query_match;
  // The regressor gets the translation right and the rotation wrong (no turn at all), as the
  // shipped one does for opposite views; the stage replaces the rotation by the half turn.
  FixedRegressor regressor;
  regressor.outputs = outputs_for(pose(T_query_match.t, Eigen::Quaterniond::Identity()));
  RegressStage stage(&regressor, test_scaling(), up_cam);
  MatchedKeyframe keyframe = accepted_closure(Direction::kOpposite);

  ASSERT_TRUE(stage.process(keyframe).empty());
  const auto& closure = keyframe.closures[0];
  ASSERT_TRUE(closure.relative_pose);
  const Pose want = T_world_match.inverse() * T_world_query;
  EXPECT_LT((closure.relative_pose->t - want.t).norm(), 1e-4);
  EXPECT_LT(platform::rotation_angle(closure.relative_pose->q, want.q), 1e-4);
  expect_maps_query_into_match(*closure.relative_pose, T_world_query, T_world_match);
  EXPECT_GT((closure.relative_pose->inverse().t - want.t).norm(), 1.0);
}

TEST(RegressStage, LeavesPnpPosesRejectedClosuresAndClosuresWithoutInputsAlone) {
  FixedRegressor regressor;
  regressor.outputs = outputs_for(pose({1, 0, 2}, Eigen::Quaterniond::Identity()));
  RegressStage stage(&regressor, test_scaling());
  MatchedKeyframe keyframe = accepted_closure(Direction::kSame);
  const Pose pnp = pose({0.1, 0.2, 0.3}, Eigen::Quaterniond::Identity());
  keyframe.closures[0].relative_pose = pnp;
  keyframe.closures[0].pose_source = "pnp";
  MatchedKeyframe rejected = accepted_closure(Direction::kSame);
  rejected.closures[0].accepted = false;
  MatchedKeyframe no_inputs = accepted_closure(Direction::kSame);
  no_inputs.pose_inputs[0] = std::nullopt;
  for (auto* k : {&keyframe, &rejected, &no_inputs}) EXPECT_TRUE(stage.process(*k).empty());
  EXPECT_EQ(regressor.calls, 0);
  EXPECT_EQ(keyframe.closures[0].pose_source, "pnp");
  EXPECT_EQ(keyframe.closures[0].relative_pose->t, pnp.t);
  EXPECT_FALSE(rejected.closures[0].relative_pose);
  EXPECT_FALSE(no_inputs.closures[0].relative_pose);

  // Without a regressor (or its scaling) an accepted closure carries no pose.
  MatchedKeyframe unposed = accepted_closure(Direction::kSame);
  EXPECT_TRUE(RegressStage(nullptr, test_scaling()).process(unposed).empty());
  EXPECT_TRUE(RegressStage(&regressor, std::nullopt).process(unposed).empty());
  EXPECT_FALSE(unposed.closures[0].relative_pose);
  EXPECT_EQ(unposed.closures[0].pose_source, "");
}

TEST(RegressStage, AFailedRegressionIsReportedAndLeavesTheClosureWithoutAPose) {
  FixedRegressor regressor;
  regressor.failure = "fixed: out of memory";
  RegressStage stage(&regressor, test_scaling());
  MatchedKeyframe keyframe = accepted_closure(Direction::kSame);
  auto errors = stage.process(keyframe);
  ASSERT_EQ(errors.size(), 1U);
  EXPECT_EQ(errors[0].message, "fixed: out of memory");
  EXPECT_FALSE(keyframe.closures[0].relative_pose);

  // Outputs whose quaternion unscales to zero: no rotation can be read from them.
  regressor.failure.clear();
  regressor.outputs = {0, 0, 0, 0, 0, 0, 0};  // scaled mid-range: q = (0, 0, 0, 0)
  MatchedKeyframe zero = accepted_closure(Direction::kSame);
  errors = stage.process(zero);
  ASSERT_EQ(errors.size(), 1U);
  EXPECT_FALSE(zero.closures[0].relative_pose);
}

}  // namespace
}  // namespace retrace::pipeline
