// Relative-pose errors of `retrace eval pose`; see pose_eval.h.
#include "tools/eval/pose_eval.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <limits>

#include <opencv2/imgcodecs.hpp>

#include "drivers/recording/recording.h"
#include "models/pose_scaling.h"
#include "pipeline/verification.h"
#include "tools/eval/eval_output.h"

namespace retrace::tools::eval {

PoseError pose_error(const platform::Pose& predicted, const platform::Pose& truth) {
  return {(predicted.t - truth.t).norm(), platform::rotation_angle(predicted.q, truth.q) * 180.0 / M_PI};
}

PoseErrorStats error_stats(std::span<const PoseError> errors) {
  std::vector<double> t;
  std::vector<double> r;
  for (const PoseError& e : errors) {
    t.push_back(e.translation_m);
    r.push_back(e.rotation_deg);
  }
  const MeanMedian ts = mean_median(std::move(t));
  const MeanMedian rs = mean_median(std::move(r));
  return {errors.size(), ts.mean, ts.median, rs.mean, rs.median};
}

std::pair<double, double> ground_extent(const platform::Trajectory& trajectory) {
  if (trajectory.empty()) return {0.0, 0.0};
  Eigen::Vector2d lo = Eigen::Vector2d::Constant(std::numeric_limits<double>::infinity());
  Eigen::Vector2d hi = -lo;
  for (const auto& s : trajectory.samples()) {
    lo = lo.cwiseMin(s.pose.t.head<2>());
    hi = hi.cwiseMax(s.pose.t.head<2>());
  }
  return {hi.x() - lo.x(), hi.y() - lo.y()};
}

platform::Result<SequenceIndex> index_sequences(const std::vector<train::Dataset>& datasets,
                                                const pipeline::GroundCheckOptions* ground) {
  SequenceIndex index;
  for (const train::Dataset& dataset : datasets) {
    std::vector<int> map;
    for (const std::string& path : dataset.recordings) {
      auto it = std::find_if(index.sequences.begin(), index.sequences.end(),
                             [&](const Sequence& s) { return s.recording == path; });
      if (it == index.sequences.end()) {
        auto recording = drivers::recording::Recording::open(path);
        if (!recording) {
          return platform::make_error("{}/manifest.json: recording {}: {}", dataset.directory, path,
                                      recording.message());
        }
        const auto [x, y] = ground_extent(recording->groundtruth());
        const auto& info = recording->info();
        const int camera = std::max(0, recording->camera_index(info.groundtruth_frame));
        const auto& cam = info.cameras[static_cast<std::size_t>(camera)];
        std::shared_ptr<const pipeline::GroundProjector> projector;
        if (ground != nullptr) {
          projector = std::make_shared<pipeline::GroundProjector>(
              pipeline::PinholeCamera{cam.fx, cam.fy, cam.cx, cam.cy, cam.distortion}, cam.T_vehicle_cam,
              cam.width, cam.height, *ground);
        }
        index.sequences.push_back({path, std::filesystem::path(path).filename().string(), x, y,
                                   models::up_in_camera(cam.T_vehicle_cam), std::move(projector),
                                   cam.T_vehicle_cam});
        it = std::prev(index.sequences.end());
      }
      map.push_back(static_cast<int>(it - index.sequences.begin()));
    }
    index.dataset_to_sequence.push_back(std::move(map));
  }
  return index;
}

platform::Result<std::vector<PairError>> evaluate_pairs(const models::ModelFile& model,
                                                        const models::EngineOptions& engine_options,
                                                        const train::Dataset& dataset,
                                                        const std::vector<int>& to_sequence, int every,
                                                        const std::vector<Sequence>& sequences,
                                                        const pipeline::GroundCheckOptions* ground) {
  if (every < 1) return platform::make_error("--every: expected >= 1, got {}", every);
  const auto& scaling = model.metadata().pose_scaling;
  if (!scaling) {
    return platform::make_error("{}: not a pose regressor (no pose_scaling in its metadata; network {})",
                                model.label(), model.network().name);
  }
  auto engine = models::make_engine(model, engine_options);
  if (!engine) return platform::make_error("{}: {}", model.label(), engine.message());
  train::ImageCache images(model.metadata().preprocessing);
  // One branch vector per image: an image is in many pairs, and the branch is the expensive part.
  std::map<train::ImageRef, std::vector<float>> branches;
  auto branch = [&](const train::ImageRef& ref) -> platform::Result<const std::vector<float>*> {
    if (auto it = branches.find(ref); it != branches.end()) return &it->second;
    auto input = images.get(dataset, ref);
    if (!input) return input.error();
    auto vector = (*engine)->branch_vector(**input);
    if (!vector) {
      return platform::make_error("{}: branch of {}/{}: {}", model.label(), dataset.recordings[ref.recording],
                                  ref.file, vector.message());
    }
    images = train::ImageCache(model.metadata().preprocessing);  // the branch is all that is needed again
    return &branches.emplace(ref, std::move(*vector)).first->second;
  };

  // Road-surface features per full-resolution image, for --ground.
  std::map<train::ImageRef, pipeline::GroundFeatures> ground_features;
  auto ground_of =
      [&](const train::ImageRef& ref,
          const pipeline::GroundProjector& projector) -> platform::Result<const pipeline::GroundFeatures*> {
    if (auto it = ground_features.find(ref); it != ground_features.end()) return &it->second;
    const std::string path = dataset.recordings[static_cast<std::size_t>(ref.recording)] + "/" + ref.file;
    const cv::Mat image = cv::imread(path, cv::IMREAD_GRAYSCALE);
    if (image.empty()) return platform::make_error("{}: cannot read the image", path);
    return &ground_features.emplace(ref, projector.extract(image)).first->second;
  };

  std::vector<PairError> out;
  for (std::size_t i = 0; i < dataset.pairs.size(); i += static_cast<std::size_t>(every)) {
    const train::DatasetPair& pair = dataset.pairs[i];
    auto a = branch(pair.query);
    if (!a) return a.error();
    auto b = branch(pair.positive);
    if (!b) return b.error();
    auto outputs = (*engine)->regress(**a, **b);
    if (!outputs) return platform::make_error("{}: pair {}: {}", model.label(), i, outputs.message());
    auto predicted = models::pose_from_outputs(*scaling, *outputs);
    if (!predicted) return platform::make_error("{}: pair {}: {}", model.label(), i, predicted.message());
    // Opposite views are published with the half-turn rotation (models::opposite_view_pose); what
    // is scored is what the pipeline publishes.
    const int sequence = to_sequence.at(static_cast<std::size_t>(pair.query.recording));
    if (pair.backward) {
      const Eigen::Vector3d up = static_cast<std::size_t>(sequence) < sequences.size()
                                     ? sequences[static_cast<std::size_t>(sequence)].up_cam
                                     : -Eigen::Vector3d::UnitY();
      predicted = models::opposite_view_pose(*predicted, up);
    }
    bool from_ground = false;
    const Sequence* seq = static_cast<std::size_t>(sequence) < sequences.size()
                              ? &sequences[static_cast<std::size_t>(sequence)]
                              : nullptr;
    if (ground != nullptr && pair.backward && seq != nullptr && seq->ground) {
      auto q = ground_of(pair.query, *seq->ground);
      if (!q) return q.error();
      auto p = ground_of(pair.positive, *seq->ground);
      if (!p) return p.error();
      // T_query_positive: the positive's vehicle pose in the query vehicle's frame, then cameras.
      const pipeline::GroundResult g = pipeline::register_ground(**p, **q, *ground);
      if (g.verified) {
        predicted = seq->T_vehicle_cam.inverse() * g.T_match_query_vehicle * seq->T_vehicle_cam;
        from_ground = true;
      }
    }
    out.push_back({sequence, pair.backward, pose_error(*predicted, pair.T_query_positive), from_ground});
  }
  return out;
}

std::vector<PoseTableRow> pose_table(std::span<const PairError> errors, std::size_t sequences) {
  std::vector<PoseTableRow> rows;
  for (int s = 0; s <= static_cast<int>(sequences); ++s) {
    const int sequence = s == static_cast<int>(sequences) ? -1 : s;
    for (const char* name : {"forward", "backward", "all"}) {
      const std::string_view c = name;
      std::vector<PoseError> selected;
      for (const PairError& e : errors) {
        if (sequence >= 0 && e.sequence != sequence) continue;
        if ((c == "forward" && e.backward) || (c == "backward" && !e.backward)) continue;
        selected.push_back(e.error);
      }
      rows.push_back({sequence, name, error_stats(selected)});
    }
  }
  return rows;
}

}  // namespace retrace::tools::eval
