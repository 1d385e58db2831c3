#include "tools/mine/mining.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <unordered_map>

#include <fmt/format.h>
#include <nlohmann/json.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>

#include "drivers/camera/undistortion.h"
#include "platform/log.h"

namespace retrace::tools::mine {
namespace {

using drivers::recording::CameraCalibration;
using drivers::recording::Recording;
using platform::Pose;

constexpr double kDegToRad = M_PI / 180.0;
constexpr double kMaxStereoDepthM = 80.0;  // beyond this the disparity is too small to trust

// Viewing direction of a camera projected on the ground plane (world z is up).
Eigen::Vector2d ground_heading(const Pose& T_world_cam) {
  const Eigen::Vector3d forward = T_world_cam.q * Eigen::Vector3d::UnitZ();
  return Eigen::Vector2d(forward.x(), forward.y()).normalized();
}

cv::Mat to_gray(const cv::Mat& image) {
  if (image.channels() == 1) return image;
  cv::Mat gray;
  cv::cvtColor(image, gray, cv::COLOR_BGR2GRAY);
  return gray;
}

}  // namespace

double heading_difference(const Pose& a, const Pose& b) {
  const double dot = std::clamp(ground_heading(a).dot(ground_heading(b)), -1.0, 1.0);
  return std::acos(dot);
}

std::string_view to_string(Case c) { return c == Case::kForward ? "forward" : "backward"; }

platform::Status load_options(const platform::ConfigTable& table, MineOptions& o) {
  if (auto s = table.reject_unknown({"query_spacing_m", "triplets_per_query", "heading_tol_deg", "forward_min_m",
                                     "forward_max_m", "backward_min_m", "backward_max_m", "negative_min_m",
                                     "max_reprojection_px2", "min_tracked_points", "max_keypoints",
                                     "max_positives_per_case", "seed"});
      !s) {
    return s;
  }
  std::int64_t seed = static_cast<std::int64_t>(o.seed);
  for (auto status :
       {table.get("query_spacing_m", o.query_spacing_m), table.get("triplets_per_query", o.triplets_per_query),
        table.get("heading_tol_deg", o.heading_tol_deg), table.get("forward_min_m", o.forward_min_m),
        table.get("forward_max_m", o.forward_max_m), table.get("backward_min_m", o.backward_min_m),
        table.get("backward_max_m", o.backward_max_m), table.get("negative_min_m", o.negative_min_m),
        table.get("max_reprojection_px2", o.max_reprojection_px2),
        table.get("min_tracked_points", o.min_tracked_points), table.get("max_keypoints", o.max_keypoints),
        table.get("max_positives_per_case", o.max_positives_per_case), table.get("seed", seed)}) {
    if (!status) return status;
  }
  o.seed = static_cast<std::uint64_t>(seed);
  if (o.backward_min_m < 0 || o.backward_max_m <= o.backward_min_m) {
    return platform::make_error("{}: backward window: expected 0 <= backward_min_m < backward_max_m",
                                table.where("backward_max_m"));
  }
  if (o.forward_min_m < 0 || o.forward_max_m <= o.forward_min_m) {
    return platform::make_error("{}: forward window: expected 0 <= forward_min_m < forward_max_m",
                                table.where("forward_max_m"));
  }
  if (o.query_spacing_m <= 0 || o.triplets_per_query < 1) {
    return platform::make_error("{}: expected query_spacing_m > 0 and triplets_per_query >= 1", table.where());
  }
  return {};
}

std::string describe(const MineOptions& o) {
  return fmt::format(
      "mine: query_spacing_m={} triplets_per_query={} heading_tol_deg={} forward=[{}, {}] m backward=[{}, {}] m "
      "negative_min_m={} max_reprojection_px2={} min_tracked_points={} max_keypoints={} max_positives_per_case={} "
      "seed={}",
      o.query_spacing_m, o.triplets_per_query, o.heading_tol_deg, o.forward_min_m, o.forward_max_m,
      o.backward_min_m, o.backward_max_m, o.negative_min_m, o.max_reprojection_px2, o.min_tracked_points,
      o.max_keypoints, o.max_positives_per_case, o.seed);
}

platform::Result<std::vector<PoseSample>> collect_samples(const Recording& recording) {
  const auto& info = recording.info();
  if (!recording.has_groundtruth()) {
    return platform::make_error("{}: no groundtruth.tum: mining needs ground-truth poses", recording.directory());
  }
  if (info.stereo.empty()) {
    return platform::make_error("{}/recording.yaml: no stereo pair: forward validation needs one",
                                recording.directory());
  }
  const int left = recording.camera_index(info.stereo[0].left);
  const int right = recording.camera_index(info.stereo[0].right);
  const int truth = recording.camera_index(info.groundtruth_frame);
  if (left < 0 || right < 0 || truth < 0) {
    return platform::make_error("{}/recording.yaml: stereo pair or groundtruth frame names an unknown camera",
                                recording.directory());
  }
  // Ground truth may describe another camera of the rig: carry it to the left one.
  const Pose T_truth_left =
      info.cameras[truth].T_vehicle_cam.inverse() * info.cameras[left].T_vehicle_cam;

  std::unordered_map<platform::TimeNs, std::size_t> right_at;
  for (std::size_t i = 0; i < recording.frames().size(); ++i) {
    if (recording.frames()[i].camera == right) right_at[recording.frames()[i].t_ns] = i;
  }
  std::vector<PoseSample> samples;
  for (std::size_t i = 0; i < recording.frames().size(); ++i) {
    const auto& frame = recording.frames()[i];
    if (frame.camera != left) continue;
    auto r = right_at.find(frame.t_ns);
    auto pose = recording.groundtruth().at(frame.t_ns);
    if (r == right_at.end() || !pose.ok()) continue;  // no stereo partner or outside ground truth
    PoseSample sample;
    sample.frame = i;
    sample.right_frame = r->second;
    sample.t_ns = frame.t_ns;
    sample.T_world_cam = *pose * T_truth_left;
    sample.s_m = samples.empty() ? 0.0
                                 : samples.back().s_m + (sample.T_world_cam.t - samples.back().T_world_cam.t).norm();
    samples.push_back(sample);
  }
  if (samples.empty()) {
    return platform::make_error("{}: no left frame has a right partner and ground truth", recording.directory());
  }
  return samples;
}

std::string backward_rejection(const Pose& T_world_query, const Pose& T_world_candidate, double hfov_rad,
                               const MineOptions& options) {
  const double opposite = M_PI - heading_difference(T_world_query, T_world_candidate);
  if (opposite > options.heading_tol_deg * kDegToRad) return "backward: heading not opposite";
  const Eigen::Vector3d p_query = T_world_query.inverse() * T_world_candidate.t;
  if (p_query.z() < options.backward_min_m) return "backward: behind or closer than the window";
  if (p_query.z() > options.backward_max_m) return "backward: farther than the window";
  if (std::abs(std::atan2(p_query.x(), p_query.z())) > hfov_rad / 2) return "backward: outside the field of view";
  return "";
}

std::string closure_rejection(const Pose& T_world_query, const Pose& T_world_match, ClosureDirection direction,
                              double hfov_rad, const MineOptions& options, double radius_m) {
  auto forward = [&]() -> std::string {
    if ((T_world_query.t - T_world_match.t).norm() > radius_m) {
      return fmt::format("same: farther than {:.0f} m", radius_m);
    }
    if (heading_difference(T_world_query, T_world_match) > options.heading_tol_deg * kDegToRad) {
      return "same: heading not the same";
    }
    return "";
  };
  // Facing back at the same place (the eval's backward positive), or at one in view ahead within
  // the backward window (a training pair): both are true revisits from the other direction.
  auto backward = [&]() -> std::string {
    if (M_PI - heading_difference(T_world_query, T_world_match) > options.heading_tol_deg * kDegToRad) {
      return "opposite: heading not opposite";
    }
    if ((T_world_query.t - T_world_match.t).norm() <= radius_m) return "";
    return backward_rejection(T_world_query, T_world_match, hfov_rad, options);
  };
  switch (direction) {
    case ClosureDirection::kSame: return forward();
    case ClosureDirection::kOpposite: return backward();
    default: {
      const std::string same = forward();
      if (same.empty()) return "";
      const std::string opposite = backward();
      return opposite.empty() ? "" : same + "; " + opposite;
    }
  }
}

Validation validate_forward(const cv::Mat& query_left, const cv::Mat& query_right, const cv::Mat& positive_left,
                            const CameraCalibration& cal, double baseline_m, const Pose& T_query_positive,
                            const MineOptions& options) {
  Validation result;
  const cv::Mat ql = to_gray(query_left);
  const cv::Mat qr = to_gray(query_right);
  const cv::Mat pl = to_gray(positive_left);
  std::vector<cv::Point2f> corners;
  cv::goodFeaturesToTrack(ql, corners, options.max_keypoints, 0.01, 8.0);
  if (corners.empty()) {
    result.reason = "forward: no keypoints in the query";
    return result;
  }
  const cv::TermCriteria criteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 30, 0.01);
  const cv::Size window(21, 21);

  // Triangulate from the rectified pair: same row, disparity along x.
  std::vector<cv::Point2f> in_right;
  std::vector<unsigned char> ok_right;
  std::vector<float> err;
  cv::calcOpticalFlowPyrLK(ql, qr, corners, in_right, ok_right, err, window, 3, criteria);
  std::vector<cv::Point2f> anchors;
  std::vector<Eigen::Vector3d> points;
  for (std::size_t i = 0; i < corners.size(); ++i) {
    if (!ok_right[i] || std::abs(in_right[i].y - corners[i].y) > 1.0f) continue;
    const double disparity = corners[i].x - in_right[i].x;
    if (disparity <= 0.5) continue;
    const double z = cal.fx * baseline_m / disparity;
    if (z > kMaxStereoDepthM) continue;
    points.emplace_back((corners[i].x - cal.cx) / cal.fx * z, (corners[i].y - cal.cy) / cal.fy * z, z);
    anchors.push_back(corners[i]);
  }
  if (static_cast<int>(points.size()) < options.min_tracked_points) {
    result.reason = "forward: too few keypoints triangulated in the query";
    return result;
  }

  // Track into the positive, keeping tracks that survive a forward-backward check.
  std::vector<cv::Point2f> tracked;
  std::vector<cv::Point2f> back;
  std::vector<unsigned char> ok_fwd;
  std::vector<unsigned char> ok_back;
  cv::calcOpticalFlowPyrLK(ql, pl, anchors, tracked, ok_fwd, err, window, 4, criteria);
  cv::calcOpticalFlowPyrLK(pl, ql, tracked, back, ok_back, err, window, 4, criteria);
  const Pose T_positive_query = T_query_positive.inverse();
  std::vector<double> errors;
  for (std::size_t i = 0; i < anchors.size(); ++i) {
    if (!ok_fwd[i] || !ok_back[i]) continue;
    const cv::Point2f round_trip = back[i] - anchors[i];
    if (round_trip.dot(round_trip) > 1.0f) continue;
    if (tracked[i].x < 0 || tracked[i].y < 0 || tracked[i].x >= pl.cols || tracked[i].y >= pl.rows) continue;
    const Eigen::Vector3d p = T_positive_query * points[i];
    if (p.z() <= 0.1) continue;
    const double u = cal.fx * p.x() / p.z() + cal.cx;
    const double v = cal.fy * p.y() / p.z() + cal.cy;
    errors.push_back((u - tracked[i].x) * (u - tracked[i].x) + (v - tracked[i].y) * (v - tracked[i].y));
  }
  result.tracked = static_cast<int>(errors.size());
  if (result.tracked < options.min_tracked_points) {
    result.reason = "forward: too few points tracked into the positive";
    return result;
  }
  // The median, not the mean: a few tracks that slid along a branch would otherwise decide alone.
  std::nth_element(errors.begin(), errors.begin() + errors.size() / 2, errors.end());
  result.median_error_px2 = errors[errors.size() / 2];
  if (result.median_error_px2 > options.max_reprojection_px2) {
    result.reason = "forward: reprojection error above threshold";
    return result;
  }
  result.accepted = true;
  return result;
}

platform::Result<Dataset> mine(const Recording& recording, const MineOptions& options) {
  auto collected = collect_samples(recording);
  if (!collected) return collected.error();
  Dataset dataset;
  dataset.samples = std::move(*collected);
  const auto& samples = dataset.samples;
  const auto& info = recording.info();
  const CameraCalibration& cal = info.cameras[recording.camera_index(info.stereo[0].left)];
  if (drivers::is_fisheye(cal)) {
    return platform::make_error(
        "{}: camera '{}' is a fisheye (distortion_model 'equidistant'): the forward case's stereo check "
        "needs a pinhole pair (docs/mining.md)",
        recording.directory(), cal.name);
  }
  const double baseline = info.stereo[0].baseline_m;
  const double hfov = drivers::horizontal_fov_rad(cal);
  std::mt19937_64 rng(options.seed);

  double next_query_s = 0;
  for (std::size_t q = 0; q < samples.size(); ++q) {
    if (samples[q].s_m < next_query_s) continue;
    next_query_s = samples[q].s_m + options.query_spacing_m;
    dataset.queries.push_back(q);
    const Pose& T_wq = samples[q].T_world_cam;
    const Pose T_qw = T_wq.inverse();

    std::vector<std::size_t> forward;
    std::vector<std::size_t> backward;
    std::vector<std::size_t> negatives;
    for (std::size_t j = 0; j < samples.size(); ++j) {
      if (j == q) continue;
      const double distance = (samples[j].T_world_cam.t - T_wq.t).norm();
      if (distance >= options.negative_min_m) {
        negatives.push_back(j);
        continue;
      }
      if (distance > std::max(options.forward_max_m, options.backward_max_m) * 1.5) continue;
      const double heading = heading_difference(T_wq, samples[j].T_world_cam);
      const double ahead = (T_qw * samples[j].T_world_cam.t).z();
      if (heading <= options.heading_tol_deg * kDegToRad) {
        if (distance >= options.forward_min_m && distance <= options.forward_max_m && ahead > 0) {
          forward.push_back(j);
        }
        continue;
      }
      const std::string reason = backward_rejection(T_wq, samples[j].T_world_cam, hfov, options);
      if (reason.empty()) {
        backward.push_back(j);
      } else {
        ++dataset.rejected[reason];
      }
    }

    // Spread the positives over the window rather than taking the nearest few.
    auto spread = [&](std::vector<std::size_t>& list) {
      if (static_cast<int>(list.size()) <= options.max_positives_per_case) return;
      std::vector<std::size_t> chosen;
      const double step = static_cast<double>(list.size()) / options.max_positives_per_case;
      for (int k = 0; k < options.max_positives_per_case; ++k) chosen.push_back(list[static_cast<std::size_t>(k * step)]);
      list = std::move(chosen);
    };
    spread(forward);
    spread(backward);

    std::vector<std::size_t> accepted_pairs[2];
    if (!forward.empty()) {
      auto ql = recording.load_image(recording.frames()[samples[q].frame]);
      auto qr = recording.load_image(recording.frames()[samples[q].right_frame]);
      if (!ql || !qr) return (!ql ? ql : qr).error();
      for (std::size_t j : forward) {
        auto pl = recording.load_image(recording.frames()[samples[j].frame]);
        if (!pl) return pl.error();
        const Pose T_qp = T_qw * samples[j].T_world_cam;
        const Validation v = validate_forward(*ql, *qr, *pl, cal, baseline, T_qp, options);
        platform::logger("mine")->debug("query {} positive {}: {} points, mean error {:.2f} px² {}", q, j, v.tracked,
                                        v.median_error_px2, v.accepted ? "accepted" : v.reason);
        if (!v.accepted) {
          ++dataset.rejected[v.reason];
          continue;
        }
        accepted_pairs[0].push_back(dataset.pairs.size());
        dataset.pairs.push_back({Case::kForward, q, j, T_qp, v.median_error_px2, v.tracked});
      }
    }
    for (std::size_t j : backward) {
      accepted_pairs[1].push_back(dataset.pairs.size());
      dataset.pairs.push_back({Case::kBackward, q, j, T_qw * samples[j].T_world_cam, -1, 0});
    }
    if (negatives.empty()) continue;
    std::uniform_int_distribution<std::size_t> pick(0, negatives.size() - 1);
    for (const auto& pairs : accepted_pairs) {
      if (pairs.empty()) continue;
      for (int k = 0; k < options.triplets_per_query; ++k) {
        dataset.triplets.push_back({pairs[static_cast<std::size_t>(k) % pairs.size()], negatives[pick(rng)]});
      }
    }
  }
  return dataset;
}

namespace {

nlohmann::json options_json(const MineOptions& o) {
  return {{"query_spacing_m", o.query_spacing_m},   {"triplets_per_query", o.triplets_per_query},
          {"heading_tol_deg", o.heading_tol_deg},   {"forward_min_m", o.forward_min_m},
          {"forward_max_m", o.forward_max_m},       {"backward_min_m", o.backward_min_m},
          {"backward_max_m", o.backward_max_m},     {"negative_min_m", o.negative_min_m},
          {"max_reprojection_px2", o.max_reprojection_px2}, {"min_tracked_points", o.min_tracked_points},
          {"max_keypoints", o.max_keypoints},       {"max_positives_per_case", o.max_positives_per_case},
          {"seed", o.seed}};
}

// The figure's data: the whole trajectory, one query, its positives, negatives and the rejected
// poses around it.
nlohmann::json selection_json(const Recording& recording, const Dataset& dataset, const MineOptions& options) {
  std::map<std::size_t, int> backward_count;
  for (const Pair& p : dataset.pairs) backward_count[p.query] += p.kind == Case::kBackward;
  std::size_t query = dataset.queries.empty() ? 0 : dataset.queries[dataset.queries.size() / 2];
  int best = -1;
  for (const auto& [q, n] : backward_count) {
    if (n > best) {
      best = n;
      query = q;
    }
  }
  nlohmann::json out;
  nlohmann::json trajectory = nlohmann::json::array();
  for (const PoseSample& s : dataset.samples) trajectory.push_back({s.T_world_cam.t.x(), s.T_world_cam.t.y()});
  out["trajectory"] = trajectory;
  auto pose2d = [&](std::size_t i) {
    const Pose& p = dataset.samples[i].T_world_cam;
    const Eigen::Vector2d h = ground_heading(p);
    return nlohmann::json{{"x", p.t.x()}, {"y", p.t.y()}, {"hx", h.x()}, {"hy", h.y()}, {"sample", i}};
  };
  if (dataset.samples.empty()) return out;
  out["query"] = pose2d(query);
  out["forward_positives"] = nlohmann::json::array();
  out["backward_positives"] = nlohmann::json::array();
  out["negatives"] = nlohmann::json::array();
  out["rejected"] = nlohmann::json::array();
  for (const Pair& p : dataset.pairs) {
    if (p.query != query) continue;
    out[p.kind == Case::kForward ? "forward_positives" : "backward_positives"].push_back(pose2d(p.positive));
  }
  for (const Triplet& t : dataset.triplets) {
    if (dataset.pairs[t.pair].query == query) out["negatives"].push_back(pose2d(t.negative));
  }
  const auto& info = recording.info();
  const double hfov = drivers::horizontal_fov_rad(info.cameras[recording.camera_index(info.stereo[0].left)]);
  const Pose& T_wq = dataset.samples[query].T_world_cam;
  for (std::size_t j = 0; j < dataset.samples.size(); ++j) {
    const double d = (dataset.samples[j].T_world_cam.t - T_wq.t).norm();
    if (j == query || d > options.backward_max_m * 1.5) continue;
    if (heading_difference(T_wq, dataset.samples[j].T_world_cam) <= options.heading_tol_deg * kDegToRad) continue;
    const std::string reason = backward_rejection(T_wq, dataset.samples[j].T_world_cam, hfov, options);
    if (!reason.empty()) {
      auto entry = pose2d(j);
      entry["reason"] = reason;
      out["rejected"].push_back(entry);
    }
  }
  out["window_m"] = {options.backward_min_m, options.backward_max_m};
  out["hfov_deg"] = hfov / kDegToRad;
  return out;
}

}  // namespace

platform::Status write_dataset(const std::string& directory, const std::vector<MinedRecording>& mined,
                               const MineOptions& options, const std::string& command_line) {
  std::error_code ec;
  std::filesystem::create_directories(directory, ec);
  if (ec) return platform::make_error("{}: cannot create dataset folder: {}", directory, ec.message());
  std::ofstream pairs_csv(directory + "/pairs.csv");
  std::ofstream triplets_csv(directory + "/triplets.csv");
  if (!pairs_csv || !triplets_csv) return platform::make_error("{}: cannot write dataset files", directory);
  pairs_csv << "pair,recording,case,query_file,positive_file,query_t_ns,positive_t_ns,tx,ty,tz,qw,qx,qy,qz,"
               "reprojection_px2,tracked_points\n";
  triplets_csv << "pair,negative_file,negative_t_ns\n";

  nlohmann::json manifest;
  manifest["format"] = "retrace-dataset";
  manifest["version"] = 1;
  manifest["created_by"] = command_line;
  manifest["options"] = options_json(options);
  manifest["recordings"] = nlohmann::json::array();
  std::map<std::string, int> rejected;
  int forward_pairs = 0;
  int backward_pairs = 0;
  std::size_t pair_base = 0;
  std::size_t triplets = 0;
  std::size_t queries = 0;
  for (std::size_t r = 0; r < mined.size(); ++r) {
    const Recording& recording = *mined[r].recording;
    const Dataset& d = mined[r].dataset;
    const auto& frames = recording.frames();
    manifest["recordings"].push_back(
        {{"path", std::filesystem::absolute(recording.directory()).string()}, {"name", recording.info().name}});
    for (std::size_t i = 0; i < d.pairs.size(); ++i) {
      const Pair& p = d.pairs[i];
      (p.kind == Case::kForward ? forward_pairs : backward_pairs)++;
      const Pose& T = p.T_query_positive;
      pairs_csv << fmt::format("{},{},{},{},{},{},{},{:.6f},{:.6f},{:.6f},{:.8f},{:.8f},{:.8f},{:.8f},{:.4f},{}\n",
                               pair_base + i, r, to_string(p.kind), frames[d.samples[p.query].frame].file,
                               frames[d.samples[p.positive].frame].file, d.samples[p.query].t_ns,
                               d.samples[p.positive].t_ns, T.t.x(), T.t.y(), T.t.z(), T.q.w(), T.q.x(), T.q.y(),
                               T.q.z(), p.reprojection_px2, p.tracked_points);
    }
    for (const Triplet& t : d.triplets) {
      triplets_csv << fmt::format("{},{},{}\n", pair_base + t.pair, frames[d.samples[t.negative].frame].file,
                                  d.samples[t.negative].t_ns);
    }
    pair_base += d.pairs.size();
    triplets += d.triplets.size();
    queries += d.queries.size();
    for (const auto& [reason, n] : d.rejected) rejected[reason] += n;
  }
  manifest["counts"] = {{"queries", queries},
                        {"pairs_forward", forward_pairs},
                        {"pairs_backward", backward_pairs},
                        {"triplets", triplets}};
  manifest["rejected"] = rejected;
  std::ofstream(directory + "/manifest.json") << manifest.dump(2) << "\n";
  if (!mined.empty()) {
    std::ofstream(directory + "/selection.json")
        << selection_json(*mined[0].recording, mined[0].dataset, options).dump() << "\n";
  }
  if (!pairs_csv || !triplets_csv) return platform::make_error("{}: write failed (disk full?)", directory);
  return {};
}

platform::Status mine_recordings(const std::vector<std::string>& directories, const MineOptions& options,
                                 const std::string& out, const std::string& command_line,
                                 const std::function<void(const drivers::recording::Recording&, const Dataset&)>&
                                     on_mined) {
  // All opened first, so a bad folder is reported before minutes of mining.
  std::vector<drivers::recording::Recording> recordings;
  for (const auto& dir : directories) {
    auto recording = drivers::recording::Recording::open(dir);
    if (!recording) return recording.error();
    recordings.push_back(std::move(*recording));
  }
  std::vector<MinedRecording> mined;
  for (const auto& recording : recordings) {
    auto dataset = mine(recording, options);
    if (!dataset) return dataset.error();
    if (on_mined) on_mined(recording, *dataset);
    mined.push_back({&recording, std::move(*dataset)});
  }
  return write_dataset(out, mined, options, command_line);
}

}  // namespace retrace::tools::mine
