#include "pipeline/stages.h"

#include <algorithm>
#include <cmath>
#include <utility>
#include <string_view>

#include <fmt/format.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "models/preprocess.h"
#include "platform/log.h"

namespace retrace::pipeline {
namespace {

double span_ms(platform::TimeNs from, platform::TimeNs to) {
  return from > 0 && to >= from ? platform::ns_to_ms(to - from) : 0.0;
}

// The map keeps a thumbnail per keyframe so a person can look at what was matched; 160 px wide is
// enough to recognise a place and costs a few kB.
constexpr int kThumbnailWidth = 160;
constexpr int kThumbnailQuality = 80;

std::vector<std::uint8_t> thumbnail(const cv::Mat& image) {
  cv::Mat small;
  const double scale = static_cast<double>(kThumbnailWidth) / std::max(1, image.cols);
  cv::resize(image, small, cv::Size(), scale, scale, cv::INTER_AREA);
  std::vector<std::uint8_t> jpeg;
  cv::imencode(".jpg", small, jpeg, {cv::IMWRITE_JPEG_QUALITY, kThumbnailQuality});
  return jpeg;
}

std::vector<detail::Half> to_half(std::span<const float> values) { return {values.begin(), values.end()}; }

// Whether two views face the same way, from how the vehicle drove and where the two cameras point
// on it: the same camera (or two pointing the same way) faces as the vehicle drove; a rear view
// and a front view face the same way on an opposite pass. Unknown cameras: as the vehicle drove.
Direction view_relation(Direction vehicle, const RigCamera* query, const RigCamera* match) {
  if (vehicle == Direction::kUnknown || query == nullptr || match == nullptr) return vehicle;
  const Eigen::Vector3d axis_query = query->T_vehicle_cam.q * Eigen::Vector3d::UnitZ();
  const Eigen::Vector3d axis_match = match->T_vehicle_cam.q * Eigen::Vector3d::UnitZ();
  const bool cameras_agree = axis_query.dot(axis_match) > 0;
  return (vehicle == Direction::kSame) == cameras_agree ? Direction::kSame : Direction::kOpposite;
}
std::vector<float> to_float(const std::vector<detail::Half>& values) {
  return {values.begin(), values.end()};
}

}  // namespace

std::map<std::string, double> latency_breakdown(const StageStamps& s) {
  std::map<std::string, double> encode_steps;
  platform::TimeNs step_start = s.encode_start;
  // The structure's block matching runs beside the other steps: its own span, and after the
  // features the wait for it ("encode.structure_wait", what it added to the keyframe's encode).
  for (const auto& [name, end] : {std::pair{"encode.place", s.place_end}, std::pair{"encode.pose", s.pose_end},
                                  std::pair{"encode.thumbnail", s.thumbnail_end},
                                  std::pair{"encode.geometry", s.geometry_end},
                                  std::pair{"encode.structure_wait", s.structure_joined},
                                  std::pair{"encode.views", s.views_end}}) {
    if (end == 0) continue;
    encode_steps[name] = span_ms(step_start, end);
    step_start = end;
  }
  if (s.structure_end != 0) encode_steps["encode.structure"] = span_ms(s.structure_start, s.structure_end);
  std::map<std::string, double> out = {
      {"select", span_ms(s.capture, s.selected)},
      {"queue_encode", span_ms(s.selected, s.encode_start)},
      {"encode", span_ms(s.encode_start, s.encode_end)},
      {"queue_match", span_ms(s.encode_end, s.match_start)},
      {"match", span_ms(s.match_start, s.match_end)},
      {"verify", span_ms(s.verify_start, s.verify_end)},
      {"queue_regress", span_ms(s.match_end, s.regress_start)},
      {"regress", span_ms(s.regress_start, s.regress_end)},
      {"total", span_ms(s.capture, s.regress_end)},
  };
  out.merge(encode_steps);
  return out;
}

// --- Encode -----------------------------------------------------------------------------------

EncodeStage::EncodeStage(models::InferenceEngine& place, const models::Preprocessing& place_preprocessing,
                         models::InferenceEngine* pose, const models::Preprocessing* pose_preprocessing,
                         const StereoGeometry* rig, const VerificationOptions& verification)
    : place_(place), place_preprocessing_(place_preprocessing), pose_(pose), verification_(verification) {
  if (pose_preprocessing != nullptr) pose_preprocessing_ = *pose_preprocessing;
  if (rig != nullptr) rig_ = *rig;
}

platform::Result<EncodedKeyframe> EncodeStage::process(KeyframeJob job) {
  job.stamps.encode_start = platform::now_ns();
  EncodedKeyframe out;
  out.ref = job.ref;
  const cv::Mat image = job.frame.image();
  // What stands beside the road, from the stereo pair: the structure check's observations (the
  // match stage gathers them into the local landmark map). Block matching is the costliest step
  // after the CNN and needs nothing the others make, so it runs beside them on the stage's side
  // thread; the keyframe waits for it only after its features (docs/pipeline.md).
  LandmarkSet landmarks;
  const auto camera =
      std::ranges::find_if(rig_cameras_, [&](const RigCamera& r) { return r.camera == job.ref.camera; });
  const bool due = !structure_s_m_ || job.ref.s_m < *structure_s_m_ ||
                   job.ref.s_m - *structure_s_m_ >= verification_.structure.every_m;
  const bool structure_due = rig_ && verification_.enabled && verification_.structure.enabled && due &&
                             camera != rig_cameras_.end() && !job.partner.empty();
  auto extract = [&] {
    job.stamps.structure_start = platform::now_ns();
    landmarks = extract_structure(image, job.partner, *rig_, camera->T_vehicle_cam, verification_.structure);
    job.stamps.structure_end = platform::now_ns();
  };
  // Waits on every return, an early error's too: the task borrows the images and `job`.
  struct WaitOnExit {
    platform::SideThread* side;
    ~WaitOnExit() {
      if (side != nullptr) side->wait();
    }
  } wait_on_exit{nullptr};
  if (structure_due) {
    structure_s_m_ = job.ref.s_m;
    if (verification_.structure.beside) {
      if (!structure_thread_) structure_thread_ = std::make_unique<platform::SideThread>(side_thread_start_);
      structure_thread_->start(extract);
      wait_on_exit.side = structure_thread_.get();
    }
  }
  auto input = models::preprocess(image, place_preprocessing_);
  if (!input) return platform::make_error("keyframe {}: {}", job.ref.keyframe, input.message());
  auto descriptor = place_.encode(*input);
  if (!descriptor) return platform::make_error("keyframe {}: place model: {}", job.ref.keyframe, descriptor.message());
  out.descriptor = std::move(*descriptor);
  job.stamps.place_end = platform::now_ns();
  if (pose_ != nullptr) {
    // The regressor often shares the place model's input size; preprocess once then.
    const bool same_input = *pose_preprocessing_ == place_preprocessing_;
    auto pose_input = same_input ? std::move(input) : models::preprocess(image, *pose_preprocessing_);
    if (!pose_input) return platform::make_error("keyframe {}: {}", job.ref.keyframe, pose_input.message());
    auto branch = pose_->branch_vector(*pose_input);
    if (!branch) return platform::make_error("keyframe {}: pose model: {}", job.ref.keyframe, branch.message());
    out.branch = std::move(*branch);
    job.stamps.pose_end = platform::now_ns();
  }
  out.thumbnail_jpeg = thumbnail(image);
  job.stamps.thumbnail_end = platform::now_ns();
  if (rig_ && verification_.enabled) {
    out.geometry = extract_geometry(image, job.partner, *rig_, verification_);
    out.geometry.ground = ground_features(job.ref.camera, image);
    job.stamps.geometry_end = platform::now_ns();
  }
  if (structure_due) {
    if (wait_on_exit.side != nullptr) {
      std::exchange(wait_on_exit.side, nullptr)->wait();
    } else {
      extract();
    }
    out.geometry.structure = std::move(landmarks);
    job.stamps.structure_joined = platform::now_ns();
  }
  for (auto& view : job.views) {
    EncodedView encoded;
    encoded.camera = view.camera;
    auto view_input = models::preprocess(view.image, place_preprocessing_);
    if (!view_input)
      return platform::make_error("keyframe {} camera {}: {}", job.ref.keyframe, view.camera,
                                  view_input.message());
    auto view_descriptor = place_.encode(*view_input);
    if (!view_descriptor) {
      return platform::make_error("keyframe {} camera {}: place model: {}", job.ref.keyframe, view.camera,
                                  view_descriptor.message());
    }
    encoded.descriptor = std::move(*view_descriptor);
    // Monocular: depth comes from the view it is matched with, when that one has a stereo pair.
    if (rig_ && verification_.enabled) {
      encoded.geometry = extract_geometry(view.image, {}, StereoGeometry{}, verification_);
      encoded.geometry.ground = ground_features(view.camera, view.image);
    }
    view.image.release();
    out.views.push_back(std::move(encoded));
  }
  if (!job.views.empty()) job.stamps.views_end = platform::now_ns();
  job.frame = drivers::Frame{};  // back to the camera's pool before the next stage
  out.stamps = job.stamps;
  out.stamps.encode_end = platform::now_ns();
  return out;
}

GroundFeatures EncodeStage::ground_features(int camera, const cv::Mat& image) {
  if (!verification_.ground.enabled || image.empty()) return {};
  auto found = projectors_.find(camera);
  if (found == projectors_.end()) {
    const auto c = std::ranges::find_if(rig_cameras_, [&](const RigCamera& r) { return r.camera == camera; });
    std::optional<GroundProjector> projector;
    if (c != rig_cameras_.end())
      projector.emplace(c->model, c->T_vehicle_cam, image.cols, image.rows, verification_.ground);
    found = projectors_.emplace(camera, std::move(projector)).first;
  }
  return found->second ? found->second->extract(image) : GroundFeatures{};
}

// --- Match ------------------------------------------------------------------------------------

MatchStage::MatchStage(const MatchOptions& match, const ConfidenceOptions& confidence, int dimension,
                       std::uint32_t session, const VerificationOptions& verification,
                       const PinholeCamera* camera)
    : options_(match),
      session_(session),
      database_(dimension),
      confidence_(confidence),
      verification_(verification),
      pose_prior_(verification.prior),
      pnp_(verification),
      ground_(verification.ground),
      odometry_(verification, session),
      sequence_(verification),
      local_map_(verification.structure),
      evidence_(verification.evidence) {
  if (camera != nullptr) camera_ = *camera;
  rig_ = RigCameras(camera_, {});
}

void MatchStage::preload(const KeyframeRef& ref, std::span<const std::int8_t> codes, float scale,
                         std::vector<float> branch, KeyframeGeometry geometry,
                         std::optional<platform::PlanarPose> odometry) {
  database_.add_quantized({ref.keyframe, ref.session, ref.s_m, ref.t_ns, ref.camera}, codes, scale);
  if (ref.session != session_) has_earlier_sessions_ = true;
  row_of_[key(ref.session, ref.keyframe, ref.camera)] = rows_.size();
  rows_.push_back({ref, to_half(branch), std::move(geometry), odometry});
  row_index_.add(rows_.size() - 1, rows_.back());
}

void MatchStage::add_row(const KeyframeRef& ref, std::span<const float> descriptor,
                         std::span<const float> branch, KeyframeGeometry geometry,
                         std::optional<platform::PlanarPose> odometry) {
  database_.add({ref.keyframe, ref.session, ref.s_m, ref.t_ns, ref.camera}, descriptor);
  row_of_[key(ref.session, ref.keyframe, ref.camera)] = rows_.size();
  rows_.push_back({ref, to_half(branch), std::move(geometry), odometry});
  row_index_.add(rows_.size() - 1, rows_.back());
}

void MatchStage::preload(const KeyframeDatabase& loaded, std::vector<std::vector<float>> branches,
                         std::vector<KeyframeGeometry> geometry,
                         std::vector<std::optional<platform::PlanarPose>> odometry) {
  for (std::size_t row = 0; row < loaded.size(); ++row) {
    const auto& info = loaded.info(row);
    preload({info.id, info.t_ns, info.s_m, info.session, info.camera}, loaded.codes(row), loaded.scale(row),
            row < branches.size() ? std::move(branches[row]) : std::vector<float>{},
            row < geometry.size() ? std::move(geometry[row]) : KeyframeGeometry{},
            row < odometry.size() ? odometry[row] : std::nullopt);
  }
}

void MatchStage::settle(const std::vector<Decision>& decisions, MatchedKeyframe& out) {
  for (const auto& decision : decisions) {
    // A tentative candidate has no verdict yet; its one event comes when it is confirmed or expires.
    if (decision.verdict == Verdict::kTentative) continue;
    const auto& c = decision.candidate;
    const auto query_row = row_of_.find(key(session_, c.query, c.query_camera));
    const auto match_row = row_of_.find(key(c.match_session, c.match, c.match_camera));
    if (query_row == row_of_.end() || match_row == row_of_.end()) continue;  // cannot happen: both were added
    const DatabaseRow& query = rows_[query_row->second];
    const DatabaseRow& match = rows_[match_row->second];
    LoopClosureEvent event;
    event.query = query.ref;
    event.match = match.ref;
    event.score = c.score;
    event.direction = decision.direction;
    event.view = view_relation(decision.direction, rig_.camera(query.ref.camera), rig_.camera(match.ref.camera));
    event.accepted = decision.verdict == Verdict::kAccepted;
    event.reason = decision.reason;
    Check check;
    if (auto found = checks_.find(c.query); found != checks_.end()) {
      check = std::move(found->second);
      checks_.erase(found);
    }
    event.verification = check.verification;
    if (check.pose) {
      event.relative_pose = check.pose;
      event.relative_pose_vehicle = check.pose_vehicle;
      event.pose_source = check.pose_source;
      event.view = check.view;  // the geometry says which way the matched views face
    } else if (event.accepted && gating()) {
      // Confidence sharing accepted a candidate that geometry did not prove; which way the two views
      // face decides which check it still has to pass.
      if (event.view == Direction::kOpposite) {
        const auto run = sequence_.run_through(c);
        event.verification = {"sequence", 0, 0, run.length_m, run.matches};
        if (!sequence_.sufficient(run)) {
          event.accepted = false;
          event.reason = fmt::format(
              "opposite-direction candidate without a receding sequence: {} matches ({} keyframes) "
              "over {:.1f} m, need {} over {:.1f} m ({})",
              run.matches, run.distinct, run.length_m, verification_.sequence_min_matches,
              verification_.sequence_min_m, decision.reason);
        } else if (!verification_.accept_opposite) {
          event.accepted = false;
          event.reason = fmt::format(
              "opposite-direction closure held back: a receding sequence of {} matches over {:.1f} m "
              "backs it, but its translation would be the regressor's, which is not trustworthy yet "
              "(verification.opposite = \"reject\")",
              run.matches, run.length_m);
        }
      } else {
        event.accepted = false;
        event.reason =
            fmt::format("{} view but not verified geometrically: {} ({})", to_string(event.view),
                        check.failure.empty() ? "no features to check" : check.failure, decision.reason);
      }
      if (!event.accepted) confidence_.revoke(c);
    }
    out.closures.push_back(std::move(event));
    const auto& settled = out.closures.back();
    if (settled.accepted && !settled.relative_pose && !query.branch.empty() && !match.branch.empty()) {
      out.pose_inputs.emplace_back(std::make_pair(to_float(query.branch), to_float(match.branch)));
    } else {
      out.pose_inputs.emplace_back(std::nullopt);
    }
  }
}

std::size_t MatchStage::bytes_per_keyframe() const {
  // An unordered_map node: the key-value pair and the next pointer, plus its bucket slot.
  // And its entry in the row index (a cell of the grid holds many rows: their vectors' slack aside).
  const std::size_t index =
      sizeof(std::pair<const std::uint64_t, std::size_t>) + 2 * sizeof(void*) + sizeof(std::size_t);
  // The last keyframe's rows: one per view of a rig.
  std::size_t bytes = 0;
  const std::size_t views = std::min(rows_.size(), views_per_keyframe_);
  for (std::size_t i = rows_.size() - views; i < rows_.size(); ++i) {
    bytes += database_.bytes_per_row() + sizeof(DatabaseRow) + rows_[i].branch.size() * sizeof(detail::Half) +
             rows_[i].geometry.bytes() + index;
  }
  return bytes;
}

Candidate MatchStage::candidate_of(const Query& query, const ViewCandidate& h) const {
  const auto& info = database_.info(h.hit.row);
  Candidate candidate;
  candidate.query = query.keyframe.ref.keyframe;
  candidate.query_s = query.keyframe.ref.s_m;
  candidate.match = info.id;
  candidate.match_session = info.session;
  candidate.match_s = info.s_m;
  candidate.score = h.hit.score();
  candidate.query_camera = query.views[h.view].camera;
  candidate.match_camera = info.camera;
  return candidate;
}

std::string MatchStage::odometry_verdict(const Query& query, const ViewCandidate& hit,
                                         const platform::Pose& pose_vehicle) const {
  DatabaseRow query_view = query.row;
  query_view.ref.camera = query.views[hit.view].camera;
  return odometry_.disagreement(query_view, rows_[hit.hit.row], pose_vehicle);
}

void MatchStage::record_verified(const DatabaseRow& query, const DatabaseRow& match,
                                 const platform::Pose& pose_vehicle) {
  odometry_.record(query.ref, match.ref, pose_vehicle);
  pose_prior_.anchor(query, match, pose_vehicle);
}

std::optional<MatchStage::Verified> MatchStage::verify_pnp_candidates(const Query& query,
                                                                      std::span<const ViewCandidate> hits,
                                                                      Check& check) {
  for (const auto& h : hits) {
    const DatabaseRow& row = rows_[h.hit.row];
    auto result = pnp_.check(query.views[h.view], row, rig_);
    if (!result) continue;
    if (result->verified && result->T_match_query_vehicle) {
      std::string conflict = odometry_verdict(query, h, *result->T_match_query_vehicle);
      if (!conflict.empty()) {
        result->verified = false;
        result->reason = std::move(conflict);
      }
    }
    if (check.failure.empty() || result->verified) {
      check.verification = {"pnp", result->matches, result->inliers, 0, 0};
      check.failure = result->reason;
    }
    if (!result->verified) continue;
    Verified verified{candidate_of(query, h), Direction::kSame};
    check.pose = result->T_match_query;
    if (result->T_match_query_vehicle) {
      check.pose_vehicle = result->T_match_query_vehicle;
      verified.direction = vehicle_direction(*result->T_match_query_vehicle);
      record_verified(query.row, row, *result->T_match_query_vehicle);
    }
    return verified;
  }
  return std::nullopt;
}

std::optional<MatchStage::GroundVerified> MatchStage::verify_ground_candidates(
    const Query& query, std::span<const ViewCandidate> hits, std::span<const PriorCandidate> prior, Check& check) {
  // Loop tracking first: where the last verified closure and odometry put this query's match;
  // then the keyframes the pose prior names, then the place model's nearest, up to
  // ground.candidates checks in all (each costs milliseconds).
  const GroundCheckOptions& g = verification_.ground;
  std::vector<ViewCandidate> ground_hits;
  if (odometry_.last_verified() && database_.size() >= static_cast<std::size_t>(options_.min_database)) {
    ground_hits = tracked_candidates(*odometry_.last_verified(), query.keyframe.ref, database_, query.views,
                                     g.track_window_m, g.track_tol_m, options_.exclude_recent_m);
  }
  auto offer = [&](const ViewCandidate& h) {
    const bool known = std::ranges::any_of(
        ground_hits, [&](const ViewCandidate& k) { return k.view == h.view && k.hit.row == h.hit.row; });
    if (!known) ground_hits.push_back(h);
  };
  for (const auto& p : prior) offer({0, database_.score_row(query.views[0].descriptor, p.row)});
  for (const auto& h : hits) offer(h);
  int tried = 0;
  std::string ground_failure;  // the first check's reason, for the event when none verifies
  for (const auto& h : ground_hits) {
    const DatabaseRow& row = rows_[h.hit.row];
    if (tried >= g.candidates) break;
    auto ground = ground_.check(query.keyframe.ref, query.views[h.view], row, rig_);
    if (!ground) continue;
    ++tried;
    if (ground->verified) {
      std::string conflict = odometry_verdict(query, h, *ground->T_match_query_vehicle);
      if (!conflict.empty()) {
        ground->verified = false;
        ground->reason = std::move(conflict);
      }
    }
    if (!ground->verified && ground_failure.empty()) ground_failure = ground->reason;
    if (!ground->verified) continue;
    check.verification = {"ground", ground->matches, ground->inliers, 0, 0};
    check.failure.clear();
    check.pose = ground->T_match_query;
    check.pose_vehicle = ground->T_match_query_vehicle;
    check.pose_source = "ground";
    check.view = Direction::kOpposite;
    return GroundVerified{{candidate_of(query, h), vehicle_direction(*ground->T_match_query_vehicle)}, h.hit.row};
  }
  if (!ground_failure.empty()) {
    check.failure += (check.failure.empty() ? "road surface: " : "; road surface: ") + ground_failure;
  }
  return std::nullopt;
}

std::vector<MatchStage::Hypothesis> MatchStage::verify_structure(const Query& query,
                                                                std::span<const PriorCandidate> prior,
                                                                std::string& failure) const {
  std::vector<Hypothesis> verified;
  const RigCamera* qc = rig_.camera(query.views[0].camera);
  if (query.structure.empty() || qc == nullptr || !query.row.odometry) return verified;
  for (const PriorCandidate& p : prior) {
    const DatabaseRow& row = rows_[p.row];
    const RigCamera* mc = rig_.camera(row.ref.camera);
    if (mc == nullptr || !row.odometry) continue;
    const LandmarkSet match_map = structure_map(p.row);
    if (match_map.empty()) continue;
    StructureOptions options = verification_.structure;
    options.min_inliers = p.tight ? options.relaxed_min_inliers : window_min_inliers(options, p.radius_m, p.yaw_tol_rad);
    StructureResult result =
        register_structure(query.structure, match_map, StructurePrior{p.T_match_query, p.radius_m, p.yaw_tol_rad, p.tight},
                           options);
    const ViewCandidate hit{0, database_.score_row(query.views[0].descriptor, p.row)};
    trace_->trace("keyframe {} structure against {}:{} (window {:.1f} m{}, needs {}): {} inliers, second {}, {}",
                  query.keyframe.ref.keyframe, row.ref.session, row.ref.keyframe, p.radius_m, p.tight ? " tight" : "",
                  options.min_inliers, result.inliers, result.second_inliers,
                  result.verified ? std::string_view("verified") : std::string_view(result.reason));
    if (result.verified) {
      std::string conflict = odometry_verdict(query, hit, result.T_match_query_vehicle);
      if (!conflict.empty()) {
        result.verified = false;
        result.reason = std::move(conflict);
      }
    }
    if (!result.verified) {
      if (failure.empty()) failure = fmt::format("structure against keyframe {}: {}", row.ref.keyframe, result.reason);
      continue;
    }
    Hypothesis h;
    h.check.verification = {"structure", static_cast<int>(query.structure.landmarks.size()), result.inliers, 0, 0};
    h.check.pose_vehicle = result.T_match_query_vehicle;
    h.check.pose = mc->T_vehicle_cam.inverse() * result.T_match_query_vehicle * qc->T_vehicle_cam;
    h.check.pose_source = "structure";
    h.check.view = Direction::kOpposite;
    h.hypothesis.candidate = candidate_of(query, hit);
    h.hypothesis.source = "structure";
    h.hypothesis.query_odometry = *query.row.odometry;
    h.hypothesis.located = *row.odometry * platform::PlanarPose::from_pose(result.T_match_query_vehicle);
    verified.push_back(std::move(h));
  }
  // Most inliers first; of equals, the prior's better-placed candidate (the order they came in).
  std::ranges::stable_sort(verified, [](const Hypothesis& a, const Hypothesis& b) {
    return a.check.verification.inliers > b.check.verification.inliers;
  });
  return verified;
}

LandmarkSet MatchStage::structure_map(std::size_t row) const {
  const DatabaseRow& centre = rows_[row];
  if (!centre.odometry) return centre.geometry.structure;
  const double half = 0.5 * verification_.structure.accumulate_m;
  const platform::PlanarPose T_centre_odom = centre.odometry->inverse();
  std::vector<PlacedLandmarks> placed;
  auto near = [&](std::size_t i) {
    const DatabaseRow& r = rows_[i];
    return r.ref.session == centre.ref.session && std::abs(r.ref.s_m - centre.ref.s_m) <= half;
  };
  std::size_t first = row;
  while (first > 0 && near(first - 1)) --first;
  for (std::size_t i = first; i < rows_.size() && near(i); ++i) {
    const DatabaseRow& r = rows_[i];
    if (r.ref.camera != centre.ref.camera || !r.odometry || r.geometry.structure.empty()) continue;
    placed.push_back({T_centre_odom * *r.odometry, &r.geometry.structure});
  }
  return merge_landmarks(placed, verification_.structure);
}

void MatchStage::settle_opposite(std::vector<EvidenceVerdict> verdicts, MatchedKeyframe& out) {
  for (auto& v : verdicts) {
    const Candidate& c = v.hypothesis.candidate;
    Check check;
    if (auto found = held_checks_.find(c.query); found != held_checks_.end()) {
      check = std::move(found->second);
      held_checks_.erase(found);
    }
    const auto query_row = row_of_.find(key(session_, c.query, c.query_camera));
    const auto match_row = row_of_.find(key(c.match_session, c.match, c.match_camera));
    if (v.accepted && check.pose_vehicle && query_row != row_of_.end() && match_row != row_of_.end()) {
      record_verified(rows_[query_row->second], rows_[match_row->second], *check.pose_vehicle);
      checks_[c.query] = std::move(check);
      settle(confidence_.verified(c, v.reason, Direction::kOpposite), out);
      continue;
    }
    // A refused closure publishes no pose; what its check found stays in `verification`.
    check.pose.reset();
    check.pose_vehicle.reset();
    check.pose_source.clear();
    checks_[c.query] = std::move(check);
    settle({Decision{c, Verdict::kRejected, Direction::kOpposite, v.reason}}, out);
  }
}

std::optional<MatchStage::Verified> MatchStage::verify_prior_same(const Query& query,
                                                                  std::span<const ViewCandidate> tried,
                                                                  Check& check, bool earlier_sessions_only) {
  // The same-facing keyframes where dead reckoning puts the vehicle, whatever their descriptor
  // scores: PnP on each that the descriptor did not already offer. Where the prior is tight (an
  // accepted closure a few metres back anchors it), it is evidence of its own: a PnP pose with
  // fewer inliers than min_inliers is accepted when it lands inside the prior's window, which a
  // pose fitted to a look-alike does not (docs/verification.md, "The pose prior").
  const PosePriorOptions& o = verification_.prior;
  std::vector<std::pair<ViewCandidate, PriorCandidate>> candidates;
  for (const auto& p :
       pose_prior_.candidates(query.row, rows_, rig_, false, options_.exclude_recent_m, earlier_sessions_only,
                                   &row_index_)) {
    const bool known =
        std::ranges::any_of(tried, [&](const ViewCandidate& h) { return h.view == 0 && h.hit.row == p.row; });
    const bool relaxed = p.tight && o.relaxed_min_inliers < verification_.min_inliers;
    if (!known || relaxed)
      candidates.emplace_back(ViewCandidate{0, database_.score_row(query.views[0].descriptor, p.row)}, p);
  }
  for (const auto& [h, p] : candidates) {
    const DatabaseRow& row = rows_[h.hit.row];
    auto result = pnp_.check(query.views[h.view], row, rig_,
                             p.tight ? std::min(o.relaxed_min_inliers, verification_.min_inliers)
                                     : verification_.min_inliers);
    if (!result || !result->verified || !result->T_match_query_vehicle) continue;
    if (result->inliers < verification_.min_inliers) {
      const platform::PlanarPose measured = platform::PlanarPose::from_pose(*result->T_match_query_vehicle);
      const double off_m = (measured.translation() - p.T_match_query.translation()).norm();
      const double off_rad = std::abs(platform::wrap_angle(measured.yaw_rad - p.T_match_query.yaw_rad));
      if (off_m > p.radius_m || off_rad > p.yaw_tol_rad) continue;
    }
    if (!odometry_verdict(query, h, *result->T_match_query_vehicle).empty()) continue;
    check.verification = {"pnp", result->matches, result->inliers, 0, 0};
    check.failure.clear();
    check.pose_source = "pnp";
    check.view = Direction::kSame;
    check.pose = result->T_match_query;
    check.pose_vehicle = result->T_match_query_vehicle;
    record_verified(query.row, row, *result->T_match_query_vehicle);
    return Verified{candidate_of(query, h), vehicle_direction(*result->T_match_query_vehicle)};
  }
  return std::nullopt;
}

std::optional<MatchStage::Verified> MatchStage::verify_map_same(const Query& query, Check& check) {
  const SearchFilter filter{session_, query.keyframe.ref.s_m, options_.exclude_recent_m, true};
  const std::vector<ViewCandidate> hits =
      descriptor_candidates(database_, query.views, filter, verification_.candidates, confidence_.options().tau);
  if (auto verified = verify_pnp_candidates(query, hits, check)) return verified;
  return verify_prior_same(query, hits, check, true);
}

MatchedKeyframe MatchStage::process(EncodedKeyframe keyframe) {
  keyframe.stamps.match_start = platform::now_ns();
  MatchedKeyframe out;
  out.ref = keyframe.ref;

  std::optional<platform::PlanarPose> odometry;
  if (keyframe.ref.odometry_yaw_rad)
    odometry = dead_reckoning_.advance(keyframe.ref.s_m, *keyframe.ref.odometry_yaw_rad);
  std::vector<QueryView> views{{keyframe.ref.camera, keyframe.descriptor, &keyframe.geometry}};
  for (const auto& v : keyframe.views) views.push_back({v.camera, v.descriptor, &v.geometry});
  views_per_keyframe_ = views.size();
  Query query{keyframe, views, DatabaseRow{keyframe.ref, {}, {}, odometry}, {}};
  if (odometry && gating() && verification_.structure.enabled) {
    // The keyframe's own structure joins the local landmark map (the row and the map store keep its
    // own observations; a database keyframe's map is made from its neighbours when it is a candidate).
    local_map_.add(keyframe.ref.s_m, *odometry, keyframe.geometry.structure);
    query.structure = local_map_.snapshot();
  }

  // Search before adding, so a keyframe never matches itself: every view against every view of the
  // database (a rear view now may find a front view then).
  std::vector<ViewCandidate> hits;
  out.database_ready = database_.size() >= static_cast<std::size_t>(options_.min_database);
  if (out.database_ready) {
    const SearchFilter filter{session_, keyframe.ref.s_m, options_.exclude_recent_m};
    hits = descriptor_candidates(database_, views, filter, gating() ? verification_.candidates : 1,
                                 confidence_.options().tau);
  }

  // The verifiers, each over its candidates, until one proves a candidate: same-facing views by PnP
  // (the descriptor's nearest, then the pose prior's); then the opposite-facing keyframes the pose
  // prior names, by the structure beside the road and the road surface, whose hypotheses the
  // look-alike rule settles.
  Check check;
  std::optional<Verified> verified;
  std::optional<Hypothesis> opposite, second_opposite;
  keyframe.stamps.verify_start = platform::now_ns();
  if (gating()) verified = verify_pnp_candidates(query, hits, check);
  if (gating() && !verified && out.database_ready) verified = verify_prior_same(query, hits, check);
  // A keyframe that closed a loop within its session also looks for one to the map's earlier
  // sessions: relocalising against them is what the next shift needs (and what ties the two
  // sessions' frames for the pose prior), and a pose graph takes both.
  Check map_check;
  std::optional<Verified> map_verified;
  if (gating() && verified && verified->candidate.match_session == session_ && has_earlier_sessions_)
    map_verified = verify_map_same(query, map_check);
  // Opposite-facing keyframes are checked also when a same-facing one verified: a keyframe on a
  // third pass has a same- and an opposite-direction revisit, and a pose graph takes both.
  if (gating()) {
    const std::vector<PriorCandidate> prior =
        out.database_ready ? pose_prior_.candidates(query.row, rows_, rig_, true, options_.exclude_recent_m, false, &row_index_)
                           : std::vector<PriorCandidate>{};
    std::string structure_failure;
    trace_->trace("keyframe {}: {} opposite-facing candidates from the pose prior", keyframe.ref.keyframe, prior.size());
    if (verification_.structure.enabled) {
      // Of the candidates that verified, the one an accepted closure a few metres back agrees with
      // (a registration of a few inliers can land on a neighbouring keyframe's place), else the best.
      std::vector<Hypothesis> structure = verify_structure(query, prior, structure_failure);
      auto tracked = std::ranges::find_if(structure, [&](const Hypothesis& h) {
        return evidence_.tracking_agrees(keyframe.ref.s_m, h.hypothesis);
      });
      if (tracked == structure.end()) tracked = structure.begin();
      if (tracked != structure.end()) opposite = std::move(*tracked);
    }
    if (verification_.ground.enabled && !verified) {
      Check ground_check = check;
      if (auto g = verify_ground_candidates(query, hits, prior, ground_check)) {
        const DatabaseRow& row = rows_[g->row];
        if (query.row.odometry && row.odometry && row.ref.session == session_) {
          Hypothesis h{{g->verified.candidate, "ground", *query.row.odometry,
                        *row.odometry * platform::PlanarPose::from_pose(*ground_check.pose_vehicle)},
                       std::move(ground_check)};
          (opposite ? second_opposite : opposite) = std::move(h);
        } else {
          // Without dead reckoning on both sides no second check can agree: the road surface
          // alone decides, as before the look-alike rule (docs/verification.md).
          record_verified(query.row, row, *ground_check.pose_vehicle);
          check = std::move(ground_check);
          verified = g->verified;
        }
      } else {
        check = std::move(ground_check);
      }
    }
    if (!verified && !opposite && !structure_failure.empty()) {
      check.failure += (check.failure.empty() ? "" : "; ") + structure_failure;
    }
  }
  keyframe.stamps.verify_end = platform::now_ns();

  const std::size_t first_row = database_.size();
  add_row(keyframe.ref, keyframe.descriptor, keyframe.branch, std::move(keyframe.geometry), odometry);
  for (auto& v : keyframe.views) {
    KeyframeRef ref = keyframe.ref;
    ref.camera = v.camera;
    add_row(ref, v.descriptor, {}, std::move(v.geometry), odometry);
  }
  if (on_added_) {
    std::vector<AddedRow> added;
    for (std::size_t row = first_row; row < database_.size(); ++row) {
      added.push_back(
          {rows_[row].ref.camera, database_.codes(row), database_.scale(row), &rows_[row].geometry,
           rows_[row].odometry});
    }
    on_added_(keyframe, added);
  }

  // The look-alike rule: this keyframe's opposite hypothesis (held, or settled at once), and the
  // held ones of earlier keyframes it confirms, contradicts or lets lapse.
  std::vector<EvidenceVerdict> opposite_verdicts;
  if (opposite) {
    held_checks_[keyframe.ref.keyframe] = opposite->check;
    opposite_verdicts = evidence_.offer(
        keyframe.ref.s_m, std::move(opposite->hypothesis),
        second_opposite ? std::optional<OppositeHypothesis>(std::move(second_opposite->hypothesis))
                        : std::nullopt);
  } else if (gating()) {
    opposite_verdicts = evidence_.offer(keyframe.ref.s_m, std::nullopt);
  }

  std::vector<Decision> decisions;
  const auto primary_best = std::ranges::find_if(hits, [](const ViewCandidate& h) { return h.view == 0; });
  if (verified) {
    checks_[keyframe.ref.keyframe] = std::move(check);
    const Check& c = checks_[keyframe.ref.keyframe];
    decisions = confidence_.verified(verified->candidate,
                                     fmt::format("verified: {} {} inliers", c.verification.inliers,
                                                 c.pose_source == "ground" ? "road-surface" : "PnP"),
                                     verified->direction);
  } else if (opposite) {
    // This keyframe's verdict is the look-alike rule's; its descriptor hit is not judged again.
    decisions = confidence_.advance(keyframe.ref.s_m);
  } else if (primary_best != hits.end()) {
    // Unverified, the keyframe camera's best hit goes to confidence sharing (as with one camera).
    const Candidate candidate = candidate_of(query, *primary_best);
    sequence_.remember(candidate);
    checks_[keyframe.ref.keyframe] = std::move(check);
    decisions = confidence_.judge(candidate);
  } else {
    decisions = confidence_.advance(keyframe.ref.s_m);
  }
  settle(decisions, out);
  if (map_verified) {
    checks_[keyframe.ref.keyframe] = std::move(map_check);
    const Check& c = checks_[keyframe.ref.keyframe];
    settle(confidence_.verified(map_verified->candidate, fmt::format("verified: {} PnP inliers", c.verification.inliers),
                                map_verified->direction),
           out);
  }
  settle_opposite(std::move(opposite_verdicts), out);
  out.stamps = keyframe.stamps;
  out.stamps.match_end = platform::now_ns();
  return out;
}

MatchedKeyframe MatchStage::finish(const StageStamps& stamps) {
  MatchedKeyframe out;
  out.stamps = stamps;
  settle(confidence_.finish(), out);
  settle_opposite(evidence_.finish(), out);
  return out;
}

// --- Regress ----------------------------------------------------------------------------------

RegressStage::RegressStage(models::InferenceEngine* pose, std::optional<models::PoseScaling> scaling,
                           const Eigen::Vector3d& up_cam)
    : pose_(pose), scaling_(std::move(scaling)), up_cam_(up_cam) {}

std::vector<platform::Error> RegressStage::process(MatchedKeyframe& keyframe) {
  keyframe.stamps.regress_start = platform::now_ns();
  std::vector<platform::Error> errors;
  for (std::size_t i = 0; i < keyframe.closures.size(); ++i) {
    auto& closure = keyframe.closures[i];
    // A verified closure already carries its PnP pose (pose_inputs holds nothing for it).
    if (!closure.accepted || closure.relative_pose || pose_ == nullptr || !scaling_ ||
        !keyframe.pose_inputs[i]) {
      continue;
    }
    const auto& [query_branch, match_branch] = *keyframe.pose_inputs[i];
    // The regressor is trained on (query, positive) -> T_query_positive (docs/mining.md); the
    // event carries the match's view of the query, T_match_query.
    auto outputs = pose_->regress(query_branch, match_branch);
    if (!outputs) {
      errors.push_back(outputs.error());
      continue;
    }
    auto pose = models::pose_from_outputs(*scaling_, *outputs);
    if (!pose) {
      errors.push_back(pose.error());
      continue;
    }
    closure.relative_pose =
        (closure.direction == Direction::kOpposite ? models::opposite_view_pose(*pose, up_cam_) : *pose)
            .inverse();
    closure.pose_source = "regressor";
  }
  keyframe.stamps.regress_end = platform::now_ns();
  return errors;
}

}  // namespace retrace::pipeline
