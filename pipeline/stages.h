// The pipeline's stages as plain objects with a process() step each, so the same code runs
// threaded (pipeline.h joins them with bounded queues, one worker each) and stepped on the calling
// thread (tests, deterministic replays):
//
//   KeyframeJob ──EncodeStage──▶ EncodedKeyframe ──MatchStage──▶ MatchedKeyframe ──RegressStage──▶ (sinks)
//
// Every item carries StageStamps: when it was captured and when each stage took and finished it,
// on the pipeline clock, so latency is measured per stage and queue waits are visible.
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <unordered_map>
#include <vector>

#include "drivers/camera/camera.h"
#include "models/engine.h"
#include "models/model_file.h"
#include "models/pose_scaling.h"
#include "pipeline/candidate_sources.h"
#include "pipeline/confidence_sharing.h"
#include "pipeline/events.h"
#include "pipeline/half.h"
#include "pipeline/keyframe_database.h"
#include "pipeline/match_rows.h"
#include "pipeline/pipeline_config.h"
#include "pipeline/verification.h"
#include "pipeline/verifiers.h"
#include "platform/clock.h"
#include "platform/log.h"
#include "platform/result.h"
#include "platform/side_thread.h"

namespace retrace::pipeline {

struct StageStamps {
  platform::TimeNs capture = 0;   // the frame reached the pipeline (Frame::t_capture_ns)
  platform::TimeNs selected = 0;  // odometry known, chosen as keyframe
  platform::TimeNs encode_start = 0, encode_end = 0;
  // Inside encode, where its time goes: each step ends at its stamp (0: the step did not run), in
  // this order: the place CNN (with its preprocessing), the pose branch, the thumbnail, the
  // features with stereo depth (and road-surface features), the wait for the structure's block
  // matching (which runs beside them from structure_start to structure_end), the rig's further
  // views.
  platform::TimeNs place_end = 0, pose_end = 0, thumbnail_end = 0, geometry_end = 0, structure_joined = 0,
                   views_end = 0;
  platform::TimeNs structure_start = 0, structure_end = 0;
  platform::TimeNs match_start = 0, match_end = 0;
  platform::TimeNs verify_start = 0, verify_end = 0;  // inside match: geometric verification
  platform::TimeNs regress_start = 0, regress_end = 0;
};

// Milliseconds per stage: "select" (capture -> keyframe decision, including the odometry wait),
// "encode" (of which "encode.place", "encode.pose", "encode.thumbnail", "encode.geometry",
// "encode.structure_wait" and "encode.views", each where it ran, and "encode.structure", the block
// matching that runs beside them), "match" (of which "verify": geometric
// verification), "regress", the waits in between ("queue_encode", "queue_match", "queue_regress"),
// and "total" (capture -> regress_end, i.e. the event).
std::map<std::string, double> latency_breakdown(const StageStamps& stamps);

// A further view of a keyframe: the image another camera of the rig took at the keyframe's time
// (docs/rigs.md).
struct ViewImage {
  int camera = 0;
  cv::Mat image;  // a copy
};

struct KeyframeJob {
  KeyframeRef ref;  // id, sensor time, travelled distance, session, the keyframe camera
  drivers::Frame frame;
  cv::Mat partner;  // the stereo partner's image at the same time (a copy), or empty
  std::vector<ViewImage> views;  // the rig's other cameras (pipeline.cameras after the first)
  StageStamps stamps;
};

// The place descriptor and features of a further view (ViewImage).
struct EncodedView {
  int camera = 0;
  std::vector<float> descriptor;
  KeyframeGeometry geometry;  // features without depth (empty: verification off)
};

struct EncodedKeyframe {
  KeyframeRef ref;
  std::vector<float> descriptor;              // unit-norm place descriptor
  std::vector<float> branch;                  // pose-regressor branch vector (empty without one)
  std::vector<std::uint8_t> thumbnail_jpeg;   // small JPEG of the keyframe, for the map
  KeyframeGeometry geometry;                  // features and stereo points (empty: verification off)
  std::vector<EncodedView> views;             // the rig's other cameras
  StageStamps stamps;
};

struct MatchedKeyframe {
  KeyframeRef ref;
  StageStamps stamps;
  bool database_ready = false;                 // the database held min_database keyframes
  std::vector<LoopClosureEvent> closures;      // every verdict settled by this keyframe
  // Parallel to `closures`: the branch vectors of query and match for accepted ones (with a pose
  // model), so the regress stage needs no access to the database.
  std::vector<std::optional<std::pair<std::vector<float>, std::vector<float>>>> pose_inputs;
};

class EncodeStage {
 public:
  // `pose` may be null (no pose regressor). Engines and model files are borrowed.
  // `rig` (may be null: no geometry) is what verification extracts features with.
  EncodeStage(models::InferenceEngine& place, const models::Preprocessing& place_preprocessing,
              models::InferenceEngine* pose, const models::Preprocessing* pose_preprocessing,
              const StereoGeometry* rig = nullptr, const VerificationOptions& verification = {});
  // The rig's cameras: each view's road-surface features (ground_check.h) are extracted through its
  // camera's bird's-eye view, made at the first frame of that camera. Without it, none are.
  void set_rig(std::vector<RigCamera> cameras) { rig_cameras_ = std::move(cameras); }
  // Runs first on the side thread the structure check's block matching runs on (e.g. pinning it).
  void set_side_thread_start(std::function<void()> on_start) { side_thread_start_ = std::move(on_start); }
  // Preprocesses and encodes the keyframe's image; the frame's buffer is released before it returns.
  platform::Result<EncodedKeyframe> process(KeyframeJob job);

 private:
  GroundFeatures ground_features(int camera, const cv::Mat& image);

  models::InferenceEngine& place_;
  models::Preprocessing place_preprocessing_;
  models::InferenceEngine* pose_;
  std::optional<models::Preprocessing> pose_preprocessing_;
  std::optional<StereoGeometry> rig_;
  VerificationOptions verification_;
  std::vector<RigCamera> rig_cameras_;
  std::map<int, std::optional<GroundProjector>> projectors_;  // by camera; nullopt: not calibrated
  std::optional<double> structure_s_m_;  // travelled distance of the last structure extraction
  std::function<void()> side_thread_start_;
  std::unique_ptr<platform::SideThread> structure_thread_;  // made at the first keyframe it serves
};

// Keyframe database + neighbour confidence sharing + verification. The current session's keyframes
// are added after their own search; keyframes of earlier sessions come from the map before the run
// (preload()). A query is first checked geometrically against its nearest keyframes (PnP on the
// keyframe's stereo points, verification.h): a verified one is accepted with the PnP pose (and one
// verified within the session is followed by a try against the map's earlier sessions). Otherwise
// the best hit goes to confidence sharing, and an acceptance stands only if its direction's check
// agrees: same-direction views must have verified (they did not), opposite views need a receding
// sequence (docs/verification.md). Without a camera model (`camera` null) or with verification
// disabled, confidence sharing decides alone, as before.
class MatchStage {
 public:
  MatchStage(const MatchOptions& match, const ConfidenceOptions& confidence, int dimension,
             std::uint32_t session, const VerificationOptions& verification = {},
             const PinholeCamera* camera = nullptr);

  // The rig's cameras (the keyframe camera among them): each view of a keyframe is searched against
  // every view in the database, and a closure between two cameras gets relative_pose_vehicle. Without
  // it, only the keyframe camera's model (the constructor's) is known and views of other cameras
  // are not verified.
  void set_rig(std::vector<RigCamera> cameras) { rig_ = RigCameras(camera_, std::move(cameras)); }

  void preload(const KeyframeRef& ref, std::span<const std::int8_t> codes, float scale,
               std::vector<float> branch, KeyframeGeometry geometry = {},
               std::optional<platform::PlanarPose> odometry = std::nullopt);
  // Every row of `loaded` (keyframes read from the map), with branches[i], geometry[i] and
  // odometry[i] (its dead-reckoned pose in its session) for row i (or none).
  void preload(const KeyframeDatabase& loaded, std::vector<std::vector<float>> branches,
               std::vector<KeyframeGeometry> geometry = {},
               std::vector<std::optional<platform::PlanarPose>> odometry = {});

  // One database row of the keyframe just added: the keyframe camera's first, then each further
  // view's, with the int8 codes and scale as stored there and the row's geometry.
  struct AddedRow {
    int camera = 0;
    std::span<const std::int8_t> codes;
    float scale = 0;
    const KeyframeGeometry* geometry = nullptr;
    std::optional<platform::PlanarPose> odometry;  // the keyframe's dead-reckoned pose
  };
  // Called after the keyframe and its views are in the database, before its events go downstream:
  // the map store commits it here, so a keyframe event means the keyframe is durable. A failure is
  // the callback owner's to report; matching goes on. `kf`'s geometry and views' geometry have
  // moved into the rows by then (read them from `rows`).
  using AddedCallback = std::function<void(const EncodedKeyframe& kf, std::span<const AddedRow> rows)>;
  void on_keyframe_added(AddedCallback callback) { on_added_ = std::move(callback); }

  MatchedKeyframe process(EncodedKeyframe keyframe);
  // Settles the candidates still tentative at the end of the run.
  MatchedKeyframe finish(const StageStamps& stamps);

  const KeyframeDatabase& database() const { return database_; }
  // What one more keyframe costs this stage: its database row, its pose-regressor branch vector and
  // its index entry. The memory that grows with a run's length, against which a run's resident-set
  // growth is read (retrace bench pipeline).
  std::size_t bytes_per_keyframe() const;

 private:
  struct Check {  // what verification said about a query's best hits
    ClosureVerification verification;
    std::string failure;                 // why the best hit did not verify ("" if it did, or was not tried)
    std::optional<platform::Pose> pose;  // the geometric pose of a verified candidate
    std::optional<platform::Pose> pose_vehicle;  // the same between the vehicle poses (a calibrated rig)
    std::string pose_source = "pnp";             // "pnp", "ground" (the road surface) or "structure"
    Direction view = Direction::kSame;           // which way the verified views face
  };
  // A candidate a verifier proved, and which way the vehicles drove by its pose.
  struct Verified {
    Candidate candidate;
    Direction direction = Direction::kSame;
  };
  // A verified opposite view (the structure beside the road, the road surface), before the
  // look-alike rule (opposite_evidence.h) has settled it.
  struct Hypothesis {
    OppositeHypothesis hypothesis;
    Check check;
  };
  // One query keyframe as the checks see it: its views and its own row (not in the database yet).
  struct Query {
    const EncodedKeyframe& keyframe;
    std::span<const QueryView> views;
    DatabaseRow row;  // ref, odometry; no branch or geometry
    LandmarkSet structure;  // the local landmark map of its last metres of travel (structure_check.h)
  };

  // Sessions below 2^20, cameras below 16, keyframes below 2^40.
  static std::uint64_t key(std::uint32_t session, std::uint64_t keyframe, int camera) {
    return (static_cast<std::uint64_t>(session) << 44) | (static_cast<std::uint64_t>(camera & 0xF) << 40) |
           keyframe;
  }
  Candidate candidate_of(const Query& query, const ViewCandidate& hit) const;
  // The verifiers in turn, each over its candidates, until one proves a candidate (and odometry
  // agrees with its pose): PnP on the descriptor's nearest keyframes, the road surface on tracked
  // and nearest ones, PnP on the same-facing keyframes the pose prior names.
  std::optional<Verified> verify_pnp_candidates(const Query& query, std::span<const ViewCandidate> hits, Check& check);
  // The road surface on tracked, prior and nearest keyframes: the verified pair, its row and pose.
  struct GroundVerified {
    Verified verified;
    std::size_t row = 0;
  };
  std::optional<GroundVerified> verify_ground_candidates(const Query& query, std::span<const ViewCandidate> hits,
                                                         std::span<const PriorCandidate> prior, Check& check);
  // The structure check on the opposite-facing keyframes the pose prior names: the hypotheses that
  // verified, most inliers first; the first failure's reason in `failure`.
  std::vector<Hypothesis> verify_structure(const Query& query, std::span<const PriorCandidate> prior,
                                             std::string& failure) const;
  // A database keyframe's landmark map: its session's keyframes within accumulate_m / 2 of travel
  // before and after it, by dead reckoning (all in the past of any query that may match it).
  LandmarkSet structure_map(std::size_t row) const;
  // The look-alike rule's verdicts as events; accepted ones also become localised neighbours and
  // anchor the pose prior.
  void settle_opposite(std::vector<EvidenceVerdict> verdicts, MatchedKeyframe& out);
  std::optional<Verified> verify_prior_same(const Query& query, std::span<const ViewCandidate> tried, Check& check,
                                            bool earlier_sessions_only = false);
  // After a closure within the session: the same-facing keyframes of the map's earlier sessions
  // (their descriptor's nearest, then the pose prior's), by PnP.
  std::optional<Verified> verify_map_same(const Query& query, Check& check);
  // A verified pose's vehicle part: rejected (reason) when odometry disagrees, else recorded.
  std::string odometry_verdict(const Query& query, const ViewCandidate& hit, const platform::Pose& pose_vehicle) const;
  void record_verified(const DatabaseRow& query, const DatabaseRow& match, const platform::Pose& pose_vehicle);
  void add_row(const KeyframeRef& ref, std::span<const float> descriptor, std::span<const float> branch,
               KeyframeGeometry geometry, std::optional<platform::PlanarPose> odometry = std::nullopt);
  void settle(const std::vector<Decision>& decisions, MatchedKeyframe& out);
  bool gating() const { return verification_.enabled && rig_.calibrated(); }

  MatchOptions options_;
  std::uint32_t session_;
  bool has_earlier_sessions_ = false;  // rows were preloaded from the map
  KeyframeDatabase database_;
  ConfidenceSharing confidence_;
  std::vector<DatabaseRow> rows_;  // parallel to database_ rows
  std::unordered_map<std::uint64_t, std::size_t> row_of_;
  AddedCallback on_added_;
  VerificationOptions verification_;
  std::optional<PinholeCamera> camera_;
  RigCameras rig_;
  std::size_t views_per_keyframe_ = 1;
  // Candidate sources and verifiers (candidate_sources.h, verifiers.h), each with its own state.
  DeadReckoning dead_reckoning_;
  PosePrior pose_prior_;
  RowIndex row_index_;  // rows_ by dead-reckoned position, for the pose prior
  PnpVerifier pnp_;
  GroundVerifier ground_;
  OdometryConsistency odometry_;
  RecedingSequence sequence_;
  LocalLandmarkMap local_map_;  // this session's structure over the last metres of travel
  OppositeEvidence evidence_;
  // What each check found, at trace level (`--log-level trace`): why a candidate did or did not verify.
  std::shared_ptr<spdlog::logger> trace_ = platform::logger("match");
  std::unordered_map<std::uint64_t, Check> checks_;       // by query keyframe, until its verdict settles
  std::unordered_map<std::uint64_t, Check> held_checks_;  // of opposite hypotheses the rule still holds
};

class RegressStage {
 public:
  // `pose` may be null: accepted closures then carry no relative pose. `up_cam`: the vehicle's up
  // axis in camera coordinates, the axis of the half turn between opposite views.
  RegressStage(models::InferenceEngine* pose, std::optional<models::PoseScaling> scaling,
               const Eigen::Vector3d& up_cam = -Eigen::Vector3d::UnitY());
  // Fills relative_pose (T_match_query) of every accepted closure. A regression that fails leaves
  // the closure without a pose and says why: one platform::Error per closure that failed, the
  // others still posed (empty when none failed).
  std::vector<platform::Error> process(MatchedKeyframe& keyframe);

 private:
  models::InferenceEngine* pose_;
  std::optional<models::PoseScaling> scaling_;
  Eigen::Vector3d up_cam_;
};

}  // namespace retrace::pipeline
