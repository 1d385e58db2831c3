// Geometric verification of loop-closure candidates (docs/verification.md). A candidate whose two
// views face the same way is checked with geometry: ORB features of the query image against 3-D
// points that the database keyframe's rectified stereo pair gave it, PnP RANSAC, a minimum inlier
// count. The PnP pose is metric (centimetres), so a verified closure publishes it instead of the
// regressor's. Views that face opposite ways share no features a detector can match (the paper,
// sec. III-C); those candidates are left to the sequence check (sequence_check.h).
//
// Thread-safety: the functions are pure; KeyframeGeometry is immutable once made.
#pragma once

#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include <opencv2/core/mat.hpp>

#include "pipeline/confidence_sharing.h"
#include "pipeline/ground_check.h"
#include "pipeline/opposite_evidence.h"
#include "pipeline/structure_check.h"
#include "platform/config.h"
#include "platform/geometry.h"
#include "platform/result.h"

namespace retrace::pipeline {

// A pinhole camera (OpenCV plumb-bob distortion k1 k2 p1 p2 k3), pixels.
struct PinholeCamera {
  double fx = 0, fy = 0, cx = 0, cy = 0;
  std::vector<double> distortion = {0, 0, 0, 0, 0};
};

// A camera of the rig as matching needs it: its intrinsics (verification) and its place on the
// vehicle (composing a closure between two cameras into one between two vehicle poses).
struct RigCamera {
  int camera = 0;  // RunInputs::cameras index
  PinholeCamera model;
  platform::Pose T_vehicle_cam;
};

// The keyframe camera and, where the rig has one, its rectified stereo partner: the same
// intrinsics, the partner `baseline_m` to the right along x (rows are epipolar lines).
struct StereoGeometry {
  PinholeCamera left;
  double baseline_m = 0;  // 0: monocular, no depth
};

// The pose prior, a candidate source (candidate_sources.h, [verification.prior]).
struct PosePriorOptions {
  bool enabled = true;
  // Position uncertainty: abs_m + rel x travel (since the anchoring closure, or between the two
  // keyframes without one): the position check's 2 m + 10 % (verification.h), which dead
  // reckoning with a 2 % wheel-scale error and a wandering yaw-rate bias stays inside.
  double abs_m = 2.0;
  double rel = 0.1;
  // Heading uncertainty: yaw_abs_deg + yaw_rel_deg_per_m x the same travel (a 0.002 rad/s gyro bias
  // at 2.5 m/s is 0.05 deg a metre).
  double yaw_abs_deg = 5.0;
  double yaw_rel_deg_per_m = 0.1;
  double max_radius_m = 30.0;  // a prior wider than this says too little: no candidates from it
  int opposite_candidates = 2;  // opposite-facing keyframes tried per query (the structure check)
  int same_candidates = 2;      // same-facing keyframes tried per query (PnP)
  // Where the best opposite-facing keyframe sits: this far ahead of the query vehicle (two vehicles
  // facing each other see most of the same roadside then; the paper's backward window is 2-11 m).
  double opposite_ahead_m = 6.0;
  // Where the prior is at most relaxed_max_radius_m wide (an accepted closure a few metres back
  // anchors it), a same-facing PnP pose inside its window needs only relaxed_min_inliers: a pose
  // fitted to a look-alike lands anywhere, not within metres of where odometry and the last closure
  // put the vehicle. PnP on wrong candidates keeps at most 6 inliers (docs/verification.md).
  int relaxed_min_inliers = 8;
  double relaxed_max_radius_m = 4.0;
};

platform::Status load_options(const platform::ConfigTable& table, PosePriorOptions& options);
std::string describe(const PosePriorOptions& options);

struct VerificationOptions {
  bool enabled = true;               // false: candidates go through confidence sharing only (as before)
  int features = 1000;               // ORB features per image
  int candidates = 5;                // nearest keyframes (score >= tau) tried, best first
  int min_inliers = 20;              // PnP inliers a verified closure needs
  double max_reprojection_px = 2.0;  // RANSAC inlier threshold
  double ratio = 0.8;                // Lowe's ratio test on Hamming distances
  int max_hamming = 64;              // a descriptor match farther than this is no match
  double stereo_max_row_px = 1.5;    // |row difference| of a stereo match
  double min_depth_m = 0.5;
  double max_depth_m = 40.0;  // beyond this a 1-px disparity error is metres of depth
  // Opposite-view candidates: a run of matched keyframes receding against odometry, at least this
  // long in query travel, with no hole longer than sequence_max_gap_m (sequence_check.h).
  double sequence_min_m = 6.0;
  double sequence_max_gap_m = 4.5;
  int sequence_min_matches = 3;
  // How far a run member's match may sit from where the receding hypothesis puts it, plus a share
  // of the query travel between them (tighter than confidence sharing's 3 m + 25 %: a run must
  // recede, and one keyframe matched by queries 4 m apart must not pass as one).
  double sequence_tol_abs_m = 2.0;
  double sequence_tol_rel = 0.1;
  // What becomes of an opposite-view closure that the sequence backs: "reject" (the default) holds
  // it back, since its translation comes from a regressor that predicts about the mean of its
  // training pairs (docs/verification.md); "accept" publishes it with that pose.
  bool accept_opposite = false;
  // Heading consistency with odometry (docs/verification.md): a PnP pose whose heading between the
  // two vehicle poses disagrees by more than consistency_yaw_deg with the last verified closure
  // within consistency_window_m of query travel, carried over by the odometry yaw of both sessions
  // between them, is not accepted. A wrong PnP solution that passes min_inliers (a place seen while
  // turning, few inliers in one corner) is tens of degrees off; the odometry yaw over a few metres
  // is right to a degree. 10 deg is the pose rule's own rotation tolerance. 0 turns it off.
  double consistency_window_m = 10.0;
  double consistency_yaw_deg = 10.0;
  // Position consistency with odometry (docs/verification.md): within a session and within
  // odometry_window_m of travel between the two keyframes, dead reckoning knows where the query
  // vehicle is relative to the match vehicle to a few per cent of that travel; a verified pose that
  // puts it farther from there than odometry_tol_abs_m + odometry_tol_rel x travel is not accepted.
  // A PnP solution on a far-away look-alike (40 m of travel, "1 m apart") fails this. 0: off.
  double odometry_window_m = 80.0;
  double odometry_tol_abs_m = 2.0;
  double odometry_tol_rel = 0.1;
  // The road-surface check of candidates that PnP cannot verify, opposite views above all
  // ([verification.ground], ground_check.h).
  GroundCheckOptions ground;
  // Candidates from where dead reckoning puts the vehicle ([verification.prior]).
  PosePriorOptions prior;
  // The structure check of opposite-view candidates ([verification.structure], structure_check.h).
  StructureOptions structure;
  // What an opposite-view closure needs besides its own check ([verification.evidence]).
  OppositeEvidenceOptions evidence;
};

platform::Status load_options(const platform::ConfigTable& table, VerificationOptions& options);
std::string describe(const VerificationOptions& options);

// What verification needs of one keyframe: its ORB features (pixel positions and descriptors) and,
// for the features the stereo partner saw too, their 3-D position in the keyframe camera's frame.
struct KeyframeGeometry {
  std::vector<cv::Point2f> pixels;
  cv::Mat descriptors;              // CV_8U, one 32-byte ORB row per pixel
  std::vector<cv::Point3f> points;  // parallel to pixels; z = 0 where there is no depth
  int with_depth = 0;
  GroundFeatures ground;  // the road-surface check's (empty: none)
  LandmarkSet structure;  // the structure check's, this keyframe's own observations (empty: none)

  bool empty() const { return pixels.empty() && ground.empty() && structure.empty(); }
  // Heap bytes this keyframe's geometry holds (the memory figures count it per keyframe).
  std::size_t bytes() const;
};

// The geometry as bytes, for the map (docs/map-format.md): "RGEO", a little-endian u32 version (3)
// and feature count, then per feature 5 float32 (pixel x, y; point x, y, z) and its 32-byte
// descriptor; then a u32 count of road-surface features and per feature 2 float32 (ground x, y)
// and its descriptor; then a u32 count of structure landmarks and per landmark 3 float32 (x, y,
// weight). Versions 1 (no road-surface part) and 2 (no structure part) still parse.
// parse_geometry() checks every length and value and says what is wrong.
std::vector<std::uint8_t> serialise(const KeyframeGeometry& geometry);
platform::Result<KeyframeGeometry> parse_geometry(std::span<const std::uint8_t> bytes);

// ORB features of `left` (gray or BGR) and, with `right` and a stereo baseline, depth by matching
// along rows. `right` may be empty (monocular).
KeyframeGeometry extract_geometry(const cv::Mat& left, const cv::Mat& right, const StereoGeometry& rig,
                                  const VerificationOptions& options);

struct VerificationResult {
  bool verified = false;
  int matches = 0;               // descriptor matches to keyframe features with depth
  int inliers = 0;               // PnP RANSAC inliers
  platform::Pose T_match_query;  // camera frames; valid when verified
  std::string reason;            // why not verified
};

// Query features against the match keyframe's 3-D points. T_match_query maps query-camera
// coordinates into the match camera's frame.
VerificationResult verify_pnp(const KeyframeGeometry& query, const KeyframeGeometry& match,
                              const PinholeCamera& camera, const VerificationOptions& options);

// Evidence for an opposite-view candidate, as sequence matching (SeqSLAM) gathers it: the run of
// earlier candidates (each query keyframe's best hit above tau) whose matches recede along the
// matched session while the query advances, each agreeing with the candidate on travelled distance
// within sequence_tol_abs_m + sequence_tol_rel * distance. Forests look alike over a keyframe or
// two; a receding run over several metres, through several distinct keyframes, is the drive itself.
//
// Thread-safety: none; the match stage owns one.
class RecedingSequence {
 public:
  explicit RecedingSequence(const VerificationOptions& options);

  void remember(const Candidate& candidate);
  struct Run {
    double length_m = 0;  // query travel from the run's first candidate to its last
    int matches = 0;      // candidates in the run, the judged one included
    int distinct = 0;     // distinct matched keyframes among them
  };
  // The receding run through `candidate` (earlier and later remembered candidates alike, chained
  // with no gap longer than sequence_max_gap_m of query travel).
  Run run_through(const Candidate& candidate) const;
  bool sufficient(const Run& run) const;

 private:
  VerificationOptions options_;
  std::vector<Candidate> history_;  // query travel order; pruned beyond twice the window
};

}  // namespace retrace::pipeline
