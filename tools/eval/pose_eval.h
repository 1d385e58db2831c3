// `retrace eval pose` without the command line: the relative-pose errors of a pose regressor on the
// pairs of `retrace mine` datasets, per sequence (recording) and direction, in the layout of the
// paper's Tables 1-2. Definitions in docs/evaluation.md.
#pragma once

#include <cstddef>
#include <map>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "models/engine.h"
#include "models/model_file.h"
#include "pipeline/ground_check.h"
#include "platform/geometry.h"
#include "platform/result.h"
#include "tools/train/dataset.h"

namespace retrace::tools::eval {

struct PoseError {
  double translation_m = 0;  // |t_predicted - t_true|
  double rotation_deg = 0;   // angle of the rotation between q_predicted and q_true, [0, 180]
};
PoseError pose_error(const platform::Pose& predicted, const platform::Pose& truth);

// One evaluated pair. `sequence` indexes the evaluation's sequence list.
struct PairError {
  int sequence = 0;
  bool backward = false;
  PoseError error;
  bool ground = false;  // the published pose is the road-surface check's (--ground), not the regressor's
};

struct PoseErrorStats {
  std::size_t samples = 0;
  double mean_translation_m = 0;
  double median_translation_m = 0;
  double mean_rotation_deg = 0;
  double median_rotation_deg = 0;
};
PoseErrorStats error_stats(std::span<const PoseError> errors);

// A sequence: one recording, with the ground-plane extent of its ground truth (the paper's
// "spatial extent": the bounding box of the area it was recorded in).
struct Sequence {
  std::string recording;  // absolute path, as the dataset manifest names it
  std::string name;       // its folder name, for tables
  double extent_x_m = 0;
  double extent_y_m = 0;
  // The vehicle's up axis in the recording camera's coordinates: the axis of the half turn that
  // opposite-view poses are published with (models::opposite_view_pose).
  Eigen::Vector3d up_cam = -Eigen::Vector3d::UnitY();
  // The recording camera's bird's-eye view, for the road-surface check (null: not asked for).
  std::shared_ptr<const pipeline::GroundProjector> ground;
  platform::Pose T_vehicle_cam;
};
// Bounding box (x by y, metres) of the camera positions of a trajectory; 0 x 0 if empty.
std::pair<double, double> ground_extent(const platform::Trajectory& trajectory);

// The sequences of several datasets, each recording once (two datasets mined from one recording
// share it), and per dataset the map from its recording index to the sequence index.
struct SequenceIndex {
  std::vector<Sequence> sequences;
  std::vector<std::vector<int>> dataset_to_sequence;
};
// With `ground`, each sequence gets its camera's bird's-eye view for the road-surface check.
platform::Result<SequenceIndex> index_sequences(const std::vector<train::Dataset>& datasets,
                                                const pipeline::GroundCheckOptions* ground = nullptr);

// Runs the pose regressor on every `every`-th pair of `dataset` (images through the model's
// preprocessing, one branch vector per image, regress(query, positive) = T_query_positive,
// restored with the model's PoseScaling) and compares with the pairs' ground truth. With `ground`
// (and the sequences' projectors), an opposite-view pair that the road-surface check verifies is
// scored by the check's pose instead, as the pipeline publishes it (docs/verification.md).
platform::Result<std::vector<PairError>> evaluate_pairs(const models::ModelFile& model,
                                                        const models::EngineOptions& engine,
                                                        const train::Dataset& dataset,
                                                        const std::vector<int>& to_sequence, int every,
                                                        const std::vector<Sequence>& sequences = {},
                                                        const pipeline::GroundCheckOptions* ground = nullptr);

// One row of the table: a sequence (or -1: all sequences pooled, "Combined") and a case.
struct PoseTableRow {
  int sequence = -1;
  std::string case_name;  // "forward", "backward", "all"
  PoseErrorStats stats;
};
// Rows in order: every sequence then Combined, each with forward, backward and all.
std::vector<PoseTableRow> pose_table(std::span<const PairError> errors, std::size_t sequences);

}  // namespace retrace::tools::eval
