// Training-data selection (paper III-C): triplets (query, positive, negative) and the relative
// ground-truth pose of every (query, positive) pair, mined from recordings with ground truth.
//
//   forward case   positives ahead of the query in the same direction (heading within
//                  heading_tol_deg), forward_min_m..forward_max_m away, kept only if stereo
//                  validation passes: keypoints triangulated from the query's rectified stereo pair,
//                  tracked into the positive, and projected there with the ground-truth relative
//                  pose; a median squared reprojection error above max_reprojection_px2 rejects it
//                  (paper Eq. 11 per point; the median, so that neither the number of tracked
//                  points nor a few tracks that slid along a branch decide).
//   backward case  positives from an opposite-direction pass: heading 180° ± heading_tol_deg apart,
//                  inside the query's horizontal field of view, backward_min_m..backward_max_m
//                  ahead of the query along its optical axis (the paper's 2–11 m). No reprojection
//                  check: features do not track across a 180° change of view.
//   negatives      frames at least negative_min_m from the query, drawn with the seeded RNG.
// Every rejected candidate is counted by reason.
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <random>
#include <string>
#include <vector>

#include <opencv2/core/mat.hpp>

#include "drivers/recording/recording.h"
#include "platform/config.h"
#include "platform/geometry.h"
#include "platform/result.h"

namespace retrace::tools::mine {

struct MineOptions {
  double query_spacing_m = 4.0;     // one query every this much ground-truth travel
  int triplets_per_query = 6;       // paper: 6
  double heading_tol_deg = 30.0;
  double forward_min_m = 1.0;
  double forward_max_m = 8.0;
  double backward_min_m = 2.0;      // paper's window for its cameras; sweep it for yours
  double backward_max_m = 11.0;
  double negative_min_m = 60.0;
  double max_reprojection_px2 = 4.0;
  int min_tracked_points = 20;
  int max_keypoints = 300;
  int max_positives_per_case = 6;
  std::uint64_t seed = 1;
};

platform::Status load_options(const platform::ConfigTable& table, MineOptions& options);
std::string describe(const MineOptions& options);

enum class Case { kForward, kBackward };
std::string_view to_string(Case c);

// One left-camera frame with its ground truth.
struct PoseSample {
  std::size_t frame = 0;         // index into Recording::frames()
  std::size_t right_frame = 0;   // the right image at the same time (stereo)
  platform::TimeNs t_ns = 0;
  platform::Pose T_world_cam;
  double s_m = 0;                // ground-truth travelled distance
};

struct Pair {
  Case kind = Case::kForward;
  std::size_t query = 0;          // index into samples
  std::size_t positive = 0;
  platform::Pose T_query_positive; // the positive camera's pose in the query camera frame
  double reprojection_px2 = -1;   // forward case: the validation's mean squared error
  int tracked_points = 0;
};

struct Triplet {
  std::size_t pair = 0;           // index into pairs
  std::size_t negative = 0;       // index into samples
};

struct Dataset {
  std::vector<PoseSample> samples;
  std::vector<std::size_t> queries;       // sample indices chosen as queries
  std::vector<Pair> pairs;
  std::vector<Triplet> triplets;
  std::map<std::string, int> rejected;    // reason -> count
};

// The left-camera samples of a recording (needs ground truth and a stereo pair).
platform::Result<std::vector<PoseSample>> collect_samples(const drivers::recording::Recording& recording);

// The geometric part of the backward rule: "" if `candidate` may be a backward positive of
// `query`, else the reason it may not.
std::string backward_rejection(const platform::Pose& T_world_query, const platform::Pose& T_world_candidate,
                               double hfov_rad, const MineOptions& options);

// The angle between two cameras' viewing directions projected on the ground plane (world z up),
// radians in [0, pi]: what "heading" means in every rule here.
double heading_difference(const platform::Pose& T_world_a, const platform::Pose& T_world_b);

// Whether a loop closure found on a run with ground truth is a true one. Same direction: within
// `radius_m` (the positive radius of `retrace eval`) and heading within heading_tol_deg. Opposite:
// heading 180° ± heading_tol_deg and either within `radius_m` (eval's backward positive) or in the
// backward window ahead (the backward rule above, as training pairs are chosen). Direction not known
// yet: either. "" if true, else why not.
enum class ClosureDirection { kSame, kOpposite, kUnknown };
std::string closure_rejection(const platform::Pose& T_world_query, const platform::Pose& T_world_match,
                              ClosureDirection direction, double hfov_rad, const MineOptions& options,
                              double radius_m = 5.0);

// Stereo validation of one forward pair (images BGR or gray). T_query_positive from ground truth.
struct Validation {
  bool accepted = false;
  double median_error_px2 = 0;
  int tracked = 0;
  std::string reason;  // why not accepted
};
Validation validate_forward(const cv::Mat& query_left, const cv::Mat& query_right, const cv::Mat& positive_left,
                            const drivers::recording::CameraCalibration& left, double baseline_m,
                            const platform::Pose& T_query_positive, const MineOptions& options);

// Mines one recording.
platform::Result<Dataset> mine(const drivers::recording::Recording& recording, const MineOptions& options);

// One mined recording, as write_dataset() takes them.
struct MinedRecording {
  const drivers::recording::Recording* recording = nullptr;
  Dataset dataset;
};

// Writes dataset format v1 (docs/mining.md, "Dataset format v1"): DIR/manifest.json, DIR/pairs.csv,
// DIR/triplets.csv, and DIR/selection.json (what the sample-selection figure is drawn from: the
// first recording's query with the most backward positives).
platform::Status write_dataset(const std::string& directory, const std::vector<MinedRecording>& mined,
                               const MineOptions& options, const std::string& command_line);

// Opens and mines every recording in `directories`, then writes the dataset to `out`. `on_mined`,
// when set, sees each recording's result before the write (the command prints it). Used by
// `retrace mine` and by the backward-window sweep of retrace-train.
platform::Status mine_recordings(const std::vector<std::string>& directories, const MineOptions& options,
                                 const std::string& out, const std::string& command_line,
                                 const std::function<void(const drivers::recording::Recording&, const Dataset&)>&
                                     on_mined = {});

}  // namespace retrace::tools::mine
