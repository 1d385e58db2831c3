// The structure check of opposite-view candidates: the sibling of the road-surface check
// (ground_check.h, docs/verification.md) for the stems beside the road. Two vehicles on one forest
// road that face each other see the same stems, rocks, stumps and log piles from opposite sides; no
// descriptor matches a stem's front to its back, but the layout of the stems seen from above is the
// same from either end. So each keyframe's stereo pair gives the 3-D points above the ground,
// projected onto the ground plane as a few landmarks (vertical columns of points: stems); a local
// map gathers them over the last metres of travel by dead reckoning; and two local maps are
// registered by a rigid 2-D search over (x, y, yaw): a metric planar pose between the two vehicles
// and an inlier count, whichever way either camera looks.
//
// The vehicle frame's z = 0 is the ground (docs/hardware.md): a camera mounted 2.5 m up has
// T_vehicle_cam.t.z = 2.5. Heights are measured from that plane; a road over a few metres nearly is
// one, and min_height_m keeps the ground's own points (and the stereo noise on them) out.
//
// Thread-safety: the functions are pure; a LocalLandmarkMap is not thread-safe (the match stage
// owns one).
#pragma once

#include <cstddef>
#include <deque>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include <opencv2/core/mat.hpp>

#include "platform/config.h"
#include "platform/geometry.h"
#include "platform/planar_pose.h"
#include "platform/result.h"

namespace retrace::pipeline {

struct StereoGeometry;

struct StructureOptions {
  bool enabled = true;
  // What counts as structure: points this high above the ground (vehicle z; below are the road and
  // its stereo noise, above are crowns, whose sides differ more than stems') ... With 0.25 m instead
  // of 0.4 the stumps and rocks of a sparse stand count too: on the tuning runs (with accumulate_m
  // 28) opposite recall rose on four of five, every accepted closure still right by its pose.
  double min_height_m = 0.25;
  double max_height_m = 4.0;
  // ... and this far from the camera, horizontally. min_range_m also bounds the disparity search
  // (nearer than 2 m there is rarely a stem in view, and every 16 px of disparity range costs a
  // fifth of the block matching). At 20 m one pixel of disparity is 4 m of depth on a 0.3 m, 320 px
  // rig, but block matching's sub-pixel disparity and the many samples of a stem average it to
  // decimetres; on the tuning runs 14 m left a local map 50 landmarks, 20 m 70, and verified a
  // third more opposite pairs with no false ones.
  double min_range_m = 2.0;
  double max_range_m = 20.0;
  double cell_m = 0.2;  // bird's-eye accumulation cell
  // Non-maximum suppression and merge radius, and the largest stem radius a landmark is corrected
  // for (see extract_structure).
  double landmark_radius_m = 0.6;
  // Travel a local map gathers. Two local maps share the structure between the two vehicles and
  // beside their past tracks; with 24 m of it (over which dead reckoning drifts by centimetres)
  // 61 % of the tuning runs' opposite pairs 3-12 m apart verified, with 12 m 20 % (min_inliers 12).
  // In the pipeline (docs/results.md, third stop) 28 m closed more opposite revisits on every tuning
  // run than 24 m; 32 m a few more again but accepted one wrong closure on the demo run (with
  // min_height_m 0.4), 40 m six: the maps' own drift and chance alignments grow with their length.
  double accumulate_m = 28.0;
  int max_landmarks = 160;  // strongest kept, of one keyframe and of a local map
  // A cell's evidence is the number of height slices of slice_m it is occupied in (a stem is a
  // vertical column, ground noise and a tuft of grass are not); a landmark needs min_evidence.
  double slice_m = 0.3;
  double min_evidence = 2.0;
  // Inlier distance. The tuning runs' verified poses are 0.14 m RMS off; 0.35 m let chance
  // alignments of two unrelated maps gather a third more inliers.
  double max_error_m = 0.25;
  // On the tuning runs, unrelated maps reached 13 inliers in a 10 m, 20 deg window, with a distinct
  // second hypothesis of at least 0.6 of that; true pairs 12-22 with a second of a third. With the
  // ratio, 11 let a place 47 m off through (12 inliers, second 7), 12 refused all 5936 unrelated
  // pairs. A hypothesis is only accepted when a second check agrees (opposite_evidence.h), so 12:
  // on the pipeline's tuning runs it closed the first revisit of the pines world (recall 0.42 ->
  // 0.61) where 13 never got started, and no run accepted a wrong closure.
  int min_inliers = 12;
  // Inside a prior window no wider than the pose prior's relaxed_max_radius_m (an accepted closure
  // a few metres back anchors it), a few dozen times smaller than the 10 m, 20 deg one above, chance
  // gathers far fewer inliers, and the look-alike rule also wants the pose within a metre or so of
  // what that closure predicts (opposite_evidence.h). 7 there: on the tuning runs (the demo run,
  // forest-small-twice seed 9, forest-small seed 5) it closed a fifth more opposite revisits than 9,
  // every accepted closure still right by its pose.
  int relaxed_min_inliers = 7;
  // An unanchored window smaller than the reference one (window_reference_m, window_reference_yaw_deg:
  // where min_inliers was chosen) holds fewer chance alignments: the search tries a number of poses
  // proportional to radius^2 x yaw tolerance, and the most inliers chance gathers grows with the log
  // of that number. So there min_inliers drops by window_inliers_per_log for each factor e the
  // window is smaller, down to small_window_min_inliers; a wider window keeps min_inliers. This is
  // what lets an out-and-back drive start: its first opposite revisits come right after the turn,
  // a few tens of metres of travel apart, in windows of 5-8 m where true pairs gather 9-11.
  double window_reference_m = 10.0;
  double window_reference_yaw_deg = 20.0;
  double window_inliers_per_log = 1.7;
  int small_window_min_inliers = 9;
  double min_spread_m = 1.5;  // RMS of the inliers about their centroid
  // A distinct second hypothesis (translation more than 2 m or yaw more than 10 deg from the best)
  // with at least ratio x the best's inliers: the layout repeats (a plantation's rows), or the best
  // is no more than chance. Refuse.
  double ambiguity_ratio = 0.6;
  double yaw_step_deg = 1.0;  // the search's yaw resolution (at 14 m, 1 deg is 0.24 m)
  // Landmarks are extracted from a keyframe when the vehicle travelled at least this far since the
  // last extraction: a local map gathers 24 m, and stereo block matching is the costliest step of a
  // keyframe after the network (12 ms), so at ten keyframes a second (a keyframe every frame) one in
  // several is enough. With the shipped 2 m keyframe spacing every keyframe extracts.
  double every_m = 1.0;
  // Block matching on a thread of its own, beside the place CNN and the features, which need
  // nothing of it (the keyframe waits for it after its features); false: after them on the encode
  // thread, for a one-core machine. The landmarks are the same either way.
  bool beside = true;
};

platform::Status load_options(const platform::ConfigTable& table, StructureOptions& options);
std::string describe(const StructureOptions& options);

// The inliers a registration needs inside an unanchored prior window of radius_m and yaw_tol_rad
// (see window_inliers_per_log): min_inliers for the reference window or a wider one, fewer for a
// smaller one, never under small_window_min_inliers (nor over min_inliers).
int window_min_inliers(const StructureOptions& options, double radius_m, double yaw_tol_rad);

struct Landmark {
  float x = 0, y = 0;  // vehicle frame, metres
  float weight = 0;    // evidence: height slices occupied, summed over the keyframes that saw it
};

struct LandmarkSet {
  std::vector<Landmark> landmarks;

  bool empty() const { return landmarks.empty(); }
  std::size_t bytes() const { return landmarks.capacity() * sizeof(Landmark); }
};

// One keyframe's observations of structure, vehicle frame (not yet accumulated): block-matching
// disparity of the rectified pair (gray or BGR, the calibrated size), back-projected, kept between
// the heights and ranges, and reduced to the strongest columns. Empty without a stereo baseline.
LandmarkSet extract_structure(const cv::Mat& left, const cv::Mat& right, const StereoGeometry& rig,
                              const platform::Pose& T_vehicle_cam, const StructureOptions& options);

// The pose of one vehicle frame in another, planar (platform/planar_pose.h).
using platform::PlanarPose;

// Accumulates keyframes' structure along dead reckoning (the odometry frame: integrated travelled
// distance along the yaw-rate heading); snapshot() gives the landmarks of the last accumulate_m
// metres of travel in the newest keyframe's vehicle frame, one landmark for a stem that several
// keyframes saw. Over 12 m, dead reckoning drifts by a few centimetres, well inside the merge radius.
class LocalLandmarkMap {
 public:
  explicit LocalLandmarkMap(const StructureOptions& options);

  // s_m: travelled distance of the keyframe; keyframes must come in travel order (an earlier one
  // starts the map afresh: a new session).
  void add(double s_m, const PlanarPose& T_odom_vehicle, const LandmarkSet& observed);
  LandmarkSet snapshot() const;
  void clear() { keyframes_.clear(); }

 private:
  struct Keyframe {
    double s_m = 0;
    PlanarPose T_odom_vehicle;
    LandmarkSet observed;
  };
  StructureOptions options_;
  std::deque<Keyframe> keyframes_;
};

// One keyframe's landmarks and where that keyframe's vehicle frame sits in the frame they are
// merged into.
struct PlacedLandmarks {
  PlanarPose T_frame_keyframe;
  const LandmarkSet* landmarks = nullptr;
};
// The landmarks of several keyframes in one frame, a stem that several saw one landmark (what
// LocalLandmarkMap::snapshot() does with the last accumulate_m metres; the match stage also builds
// a database keyframe's map from the keyframes before and after it).
LandmarkSet merge_landmarks(std::span<const PlacedLandmarks> keyframes, const StructureOptions& options);

// Where dead reckoning expects the query vehicle in the match vehicle's frame.
struct StructurePrior {
  PlanarPose T_match_query;
  double radius_m = 0;     // position uncertainty
  double yaw_tol_rad = 0;  // heading uncertainty
  // An accepted closure a few metres back anchors the window (the pose prior's tight window): then
  // the prior ranks the hypotheses too, and a distinct second one farther from what it predicts
  // than the best does not make the best ambiguous (see register_structure).
  bool tight = false;
};

struct StructureResult {
  bool verified = false;
  int inliers = 0;         // of the best hypothesis
  int second_inliers = 0;  // of the best distinct other hypothesis
  double rms_m = 0;        // of the inliers' residuals
  double spread_m = 0;     // RMS of the inliers about their centroid
  // The query vehicle pose in the match vehicle's frame (planar: z, roll and pitch 0); valid when
  // verified.
  platform::Pose T_match_query_vehicle;
  std::string reason;  // why not verified
};

// Query landmarks against the match's: the rigid (x, y, yaw) that most landmarks agree with within
// max_error_m, searched within the prior's window when there is one (over every yaw and shift
// otherwise, about ten times slower).
StructureResult register_structure(const LandmarkSet& query, const LandmarkSet& match,
                                   const std::optional<StructurePrior>& prior,
                                   const StructureOptions& options);

}  // namespace retrace::pipeline
