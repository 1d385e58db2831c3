// `retrace eval place` without the command line: ground-truth positives from poses, descriptors
// from a model, brute-force retrieval and the per-case metrics (paper IV-A, the PR figure).
// Definitions in docs/evaluation.md.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include <opencv2/core.hpp>

#include "drivers/camera/undistortion.h"
#include "drivers/recording/recording.h"
#include "models/model_file.h"
#include "platform/geometry.h"
#include "platform/result.h"
#include "tools/eval/closure_truth.h"
#include "tools/eval/metrics.h"

namespace retrace::tools::eval {

struct PlaceEvalOptions {
  double positive_radius_m = 5.0;  // camera-centre distance within which a database frame is a positive
  double heading_tol_deg = 30.0;   // positives must face within this of the same or opposite direction
  int every = 5;                   // use every Nth left frame of each recording
  // Applied only when database and queries are one recording, so the frames just before and after
  // a query (trivially similar, same pass) do not count as loop closures.
  double same_recording_exclusion_s = 30.0;
  // The query camera's horizontal field of view, for the view-overlap rule's backward window
  // (closure_truth.h: an opposite-direction frame 2-11 m ahead in view is a positive too). 0: no
  // window, backward positives within positive_radius_m only. `eval place` sets it from the recording.
  double hfov_rad = 0;
};
std::string describe(const PlaceEvalOptions& options, bool same_recording);

// The view-overlap rule (closure_truth.h) with these options' radius and heading tolerance.
ClosureTruthOptions view_overlap_options(const PlaceEvalOptions& options);

enum class EvalCase { kForward, kBackward, kAll };
std::string_view to_string(EvalCase c);
inline constexpr EvalCase kAllCases[] = {EvalCase::kForward, EvalCase::kBackward, EvalCase::kAll};

// One left-camera frame with its ground-truth pose.
struct EvalSample {
  std::size_t frame = 0;  // index into Recording::frames()
  platform::TimeNs t_ns = 0;
  platform::Pose T_world_cam;
};

// Every `every`-th left-camera sample of a recording (needs ground truth and a stereo pair, as
// tools/mine/mining.h's collect_samples()).
platform::Result<std::vector<EvalSample>> select_samples(const drivers::recording::Recording& recording,
                                                         int every);

// What a database sample is to a query.
enum class Relation : std::uint8_t { kNegative, kForward, kBackward, kExcluded };

// relations[q][d]: what database sample d is to query q: forward / backward positive by the
// view-overlap rule of closure_truth.h (view_overlap(): kSame / kOpposite), else negative.
std::vector<std::vector<Relation>> ground_truth(const std::vector<EvalSample>& queries,
                                                const std::vector<EvalSample>& database, bool same_recording,
                                                const PlaceEvalOptions& options);

// Turns an image into a place descriptor, whatever the model file holds: a network (netvlad, fc,
// fcnorm; run by an engine of models/engine.h) or an ORB-VLAD vocabulary (models/orb_vlad/).
class PlaceDescriber {
 public:
  // `engine` is an engine kind for network models ("auto": the fastest, parity-tested against the
  // reference); ORB-VLAD ignores it.
  static platform::Result<PlaceDescriber> open(const std::string& path, const std::string& engine = "auto");
  PlaceDescriber(PlaceDescriber&&) noexcept;
  PlaceDescriber& operator=(PlaceDescriber&&) noexcept;
  ~PlaceDescriber();

  // `image` BGR or gray, 8-bit, as a camera or recording delivers it.
  platform::Result<std::vector<float>> describe(const cv::Mat& image);
  // "netvlad", "fc", "fcnorm" or "orb_vlad".
  const std::string& kind() const;

 private:
  struct Impl;
  explicit PlaceDescriber(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// The descriptor of each sample's image, undistorted first when `undistort` is given (a fisheye
// recording through the pipeline's undistortion step, drivers/camera/undistortion.h).
platform::Result<std::vector<std::vector<float>>> compute_descriptors(
    PlaceDescriber& describer, const drivers::recording::Recording& recording,
    const std::vector<EvalSample>& samples, const drivers::Undistorter* undistort = nullptr);

// A folder of real images with ground-truth loop pairs and no poses (tests/data/rtabmap_loop_samples):
// the images in the numeric order of their file names ("1.jpg", "2.jpg", ...), and a CSV with the
// header "query_image,matching_image" and one pair of file names per line.
struct ImageSet {
  std::string directory;
  std::vector<std::string> files;                           // in sequence order
  std::vector<std::pair<std::size_t, std::size_t>> pairs;  // (query, match) indices into files
};
// Errors name the CSV's line and what was expected (an unknown file, a malformed line, a pair
// whose match is not earlier than its query).
platform::Result<ImageSet> load_image_set(const std::string& directory, const std::string& pairs_csv);

// Causal relations over an image set, as a loop closer sees it: every image is a query against the
// images before it, except the `exclude_recent` just before; a listed pair is a (same-direction)
// positive, everything else a negative.
std::vector<std::vector<Relation>> image_set_ground_truth(const ImageSet& set, int exclude_recent);

struct CaseMetrics {
  EvalCase kind = EvalCase::kAll;
  int queries = 0;    // queries with at least one positive of this case
  int negatives = 0;  // queries without any positive (in the PR curve as negatives)
  double recall_at_1 = 0;
  double recall_at_5 = 0;
  double recall_at_10 = 0;
  double auc = 0;
  double recall_at_full_precision = 0;
  // Recall@1 of a database sample drawn at random: the mean over the case's queries of the share
  // of its candidates that are positives of the case. What R@1 must beat to mean anything.
  double chance_at_1 = 0;
  std::vector<PrPoint> curve;
};

// Brute-force nearest neighbours by squared Euclidean distance (excluded samples never retrieved),
// then the metrics of each case in kAllCases order. Queries whose every database sample is
// excluded are left out.
std::vector<CaseMetrics> evaluate(const std::vector<std::vector<float>>& query_descriptors,
                                  const std::vector<std::vector<float>>& database_descriptors,
                                  const std::vector<std::vector<Relation>>& relations);

}  // namespace retrace::tools::eval
