#include "pipeline/stages.h"

#include <algorithm>
#include <cmath>

#include <fmt/format.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "models/preprocess.h"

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
// The heading of a pose between two vehicle frames (x forward, y left, z up): its yaw about z.
double planar_yaw(const platform::Pose& pose) {
  const Eigen::Matrix3d R = pose.rotation();
  return std::atan2(R(1, 0), R(0, 0));
}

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
  return {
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
  auto input = models::preprocess(image, place_preprocessing_);
  if (!input) return platform::make_error("keyframe {}: {}", job.ref.keyframe, input.message());
  auto descriptor = place_.encode(*input);
  if (!descriptor) return platform::make_error("keyframe {}: place model: {}", job.ref.keyframe, descriptor.message());
  out.descriptor = std::move(*descriptor);
  if (pose_ != nullptr) {
    // The regressor often shares the place model's input size; preprocess once then.
    const bool same_input = *pose_preprocessing_ == place_preprocessing_;
    auto pose_input = same_input ? std::move(input) : models::preprocess(image, *pose_preprocessing_);
    if (!pose_input) return platform::make_error("keyframe {}: {}", job.ref.keyframe, pose_input.message());
    auto branch = pose_->branch_vector(*pose_input);
    if (!branch) return platform::make_error("keyframe {}: pose model: {}", job.ref.keyframe, branch.message());
    out.branch = std::move(*branch);
  }
  out.thumbnail_jpeg = thumbnail(image);
  if (rig_ && verification_.enabled) {
    out.geometry = extract_geometry(image, job.partner, *rig_, verification_);
    out.geometry.ground = ground_features(job.ref.camera, image);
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
      sequence_(verification) {
  if (camera != nullptr) camera_ = *camera;
}

void MatchStage::preload(const KeyframeRef& ref, std::span<const std::int8_t> codes, float scale,
                         std::vector<float> branch, KeyframeGeometry geometry) {
  database_.add_quantized({ref.keyframe, ref.session, ref.s_m, ref.t_ns, ref.camera}, codes, scale);
  row_of_[key(ref.session, ref.keyframe, ref.camera)] = rows_.size();
  rows_.push_back({ref, to_half(branch), std::move(geometry)});
}

void MatchStage::add_row(const KeyframeRef& ref, std::span<const float> descriptor,
                         std::span<const float> branch, KeyframeGeometry geometry) {
  database_.add({ref.keyframe, ref.session, ref.s_m, ref.t_ns, ref.camera}, descriptor);
  row_of_[key(ref.session, ref.keyframe, ref.camera)] = rows_.size();
  rows_.push_back({ref, to_half(branch), std::move(geometry)});
}

const RigCamera* MatchStage::rig_camera(int camera) const {
  const auto found = std::ranges::find_if(rig_, [&](const RigCamera& c) { return c.camera == camera; });
  return found == rig_.end() ? nullptr : &*found;
}

const PinholeCamera* MatchStage::model_of(int camera) const {
  if (rig_.empty()) return camera_ ? &*camera_ : nullptr;  // one camera: every row is the keyframe camera's
  const RigCamera* c = rig_camera(camera);
  return c != nullptr ? &c->model : nullptr;
}

void MatchStage::preload(const KeyframeDatabase& loaded, std::vector<std::vector<float>> branches,
                         std::vector<KeyframeGeometry> geometry) {
  for (std::size_t row = 0; row < loaded.size(); ++row) {
    const auto& info = loaded.info(row);
    preload({info.id, info.t_ns, info.s_m, info.session, info.camera}, loaded.codes(row), loaded.scale(row),
            row < branches.size() ? std::move(branches[row]) : std::vector<float>{},
            row < geometry.size() ? std::move(geometry[row]) : KeyframeGeometry{});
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
    const Row& query = rows_[query_row->second];
    const Row& match = rows_[match_row->second];
    LoopClosureEvent event;
    event.query = query.ref;
    event.match = match.ref;
    event.score = c.score;
    event.direction = decision.direction;
    event.view =
        view_relation(decision.direction, rig_camera(query.ref.camera), rig_camera(match.ref.camera));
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
  const std::size_t index = sizeof(std::pair<const std::uint64_t, std::size_t>) + 2 * sizeof(void*);
  // The last keyframe's rows: one per view of a rig.
  std::size_t bytes = 0;
  const std::size_t views = std::min(rows_.size(), views_per_keyframe_);
  for (std::size_t i = rows_.size() - views; i < rows_.size(); ++i) {
    bytes += database_.bytes_per_row() + sizeof(Row) + rows_[i].branch.size() * sizeof(detail::Half) +
             rows_[i].geometry.bytes() + index;
  }
  return bytes;
}

MatchedKeyframe MatchStage::process(EncodedKeyframe keyframe) {
  keyframe.stamps.match_start = platform::now_ns();
  MatchedKeyframe out;
  out.ref = keyframe.ref;

  // The keyframe's views: the keyframe camera's, then the rig's other cameras'.
  struct View {
    int camera;
    std::span<const float> descriptor;
    const KeyframeGeometry* geometry;
  };
  if (keyframe.ref.odometry_yaw_rad) {
    // Dead reckoning between keyframes a couple of metres apart: the chord at the mean heading.
    const double yaw = *keyframe.ref.odometry_yaw_rad;
    Eigen::Vector2d xy = Eigen::Vector2d::Zero();
    if (last_dead_reckoned_) {
      const DeadReckoned& last = *last_dead_reckoned_;
      const double mid = last.yaw_rad + 0.5 * std::remainder(yaw - last.yaw_rad, 2 * M_PI);
      xy = last.xy + (keyframe.ref.s_m - last.s_m) * Eigen::Vector2d(std::cos(mid), std::sin(mid));
    }
    last_dead_reckoned_ = DeadReckoned{keyframe.ref.s_m, yaw, xy};
    odometry_xy_[keyframe.ref.keyframe] = xy;
  }
  std::vector<View> views{{keyframe.ref.camera, keyframe.descriptor, &keyframe.geometry}};
  for (const auto& v : keyframe.views) views.push_back({v.camera, v.descriptor, &v.geometry});
  views_per_keyframe_ = views.size();

  // Search before adding, so a keyframe never matches itself: every view against every view of the
  // database (a rear view now may find a front view then).
  struct ViewHit {
    std::size_t view;
    SearchHit hit;
  };
  std::vector<ViewHit> hits;
  out.database_ready = database_.size() >= static_cast<std::size_t>(options_.min_database);
  if (out.database_ready) {
    const SearchFilter filter{session_, keyframe.ref.s_m, options_.exclude_recent_m};
    for (std::size_t v = 0; v < views.size(); ++v) {
      for (const auto& hit :
           database_.search(views[v].descriptor, gating() ? verification_.candidates : 1, filter)) {
        hits.push_back({v, hit});
      }
    }
  }
  const double tau = confidence_.options().tau;
  std::erase_if(hits, [&](const ViewHit& h) { return h.hit.score() < tau; });
  // Best score first across the views; one view keeps the database's order.
  std::ranges::stable_sort(hits,
                           [](const ViewHit& a, const ViewHit& b) { return a.hit.score() > b.hit.score(); });

  auto candidate_of = [&](const ViewHit& h) {
    const auto& info = database_.info(h.hit.row);
    Candidate candidate;
    candidate.query = keyframe.ref.keyframe;
    candidate.query_s = keyframe.ref.s_m;
    candidate.match = info.id;
    candidate.match_session = info.session;
    candidate.match_s = info.s_m;
    candidate.score = h.hit.score();
    candidate.query_camera = views[h.view].camera;
    candidate.match_camera = info.camera;
    return candidate;
  };

  // Geometry first: the nearest keyframes, best score first, until one verifies.
  Check check;
  std::optional<Candidate> verified;
  Direction verified_direction = Direction::kSame;
  keyframe.stamps.verify_start = platform::now_ns();
  if (gating()) {
    for (const auto& h : hits) {
      const View& view = views[h.view];
      const Row& row = rows_[h.hit.row];
      auto result = verify_views(*view.geometry, view.camera, row.geometry, row.ref.camera);
      if (!result) continue;
      const RigCamera* q = rig_camera(view.camera);
      const RigCamera* m = rig_camera(row.ref.camera);
      std::optional<platform::Pose> pose_vehicle;
      if (result->verified && q != nullptr && m != nullptr) {
        pose_vehicle = m->T_vehicle_cam * result->T_match_query * q->T_vehicle_cam.inverse();
        KeyframeRef query_view = keyframe.ref;
        query_view.camera = view.camera;
        std::string conflict = odometry_disagrees(query_view, row.ref, *pose_vehicle);
        if (!conflict.empty()) {
          result->verified = false;
          result->reason = std::move(conflict);
        }
      }
      if (check.failure.empty() || result->verified) {
        check.verification = {"pnp", result->matches, result->inliers, 0, 0};
        check.failure = result->reason;
      }
      if (result->verified) {
        verified = candidate_of(h);
        check.pose = result->T_match_query;
        if (pose_vehicle) {
          check.pose_vehicle = pose_vehicle;
          // The query vehicle's forward axis in the match vehicle's frame: backwards is an opposite pass.
          verified_direction =
              (pose_vehicle->q * Eigen::Vector3d::UnitX()).x() < 0 ? Direction::kOpposite : Direction::kSame;
          last_verified_ = VerifiedClosure{keyframe.ref, row.ref, planar_yaw(*pose_vehicle)};
        }
        break;
      }
    }
  }
  // The road surface next, for the candidates PnP could not verify: two views facing opposite ways.
  if (gating() && !verified && verification_.ground.enabled) {
    // Loop tracking first: where the last verified closure and odometry put this query's match;
    // then the place model's nearest, up to ground.candidates checks in all (each costs milliseconds).
    const GroundCheckOptions& g = verification_.ground;
    std::vector<ViewHit> ground_hits;
    if (last_verified_ && g.track_window_m > 0 && out.database_ready) {
      const VerifiedClosure& last = *last_verified_;
      const double travelled = keyframe.ref.s_m - last.query.s_m;
      if (last.query.session == keyframe.ref.session && travelled >= 0 && travelled <= g.track_window_m) {
        // An opposite pass recedes along the matched session while the query advances.
        const bool receding = std::cos(last.yaw_rad) < 0;
        const double predicted = last.match.s_m + (receding ? -travelled : travelled);
        const double recent_from = keyframe.ref.s_m - options_.exclude_recent_m;
        std::vector<std::pair<double, std::size_t>> near;  // |s - predicted|, row
        for (std::size_t row = 0; row < database_.size(); ++row) {
          const auto& info = database_.info(row);
          if (info.session != last.match.session || std::abs(info.s_m - predicted) > g.track_tol_m) continue;
          if (info.session == session_ && info.s_m > recent_from) continue;
          near.emplace_back(std::abs(info.s_m - predicted), row);
        }
        std::ranges::sort(near);
        for (const auto& [offset, row] : near) {
          for (std::size_t v = 0; v < views.size(); ++v) {
            ground_hits.push_back({v, database_.score_row(views[v].descriptor, row)});
          }
        }
      }
    }
    for (const auto& h : hits) {
      const bool known = std::ranges::any_of(
          ground_hits, [&](const ViewHit& k) { return k.view == h.view && k.hit.row == h.hit.row; });
      if (!known) ground_hits.push_back(h);
    }
    int tried = 0;
    std::string ground_failure;  // the first check's reason, for the event when none verifies
    for (const auto& h : ground_hits) {
      const View& view = views[h.view];
      const Row& row = rows_[h.hit.row];
      if (tried >= g.candidates) break;
      auto ground = check_ground(keyframe.ref, *view.geometry, view.camera, row);
      if (!ground) continue;
      ++tried;
      std::optional<platform::Pose> pose_vehicle = ground->result.T_match_query_vehicle;
      if (ground->result.verified) {
        KeyframeRef query_view = keyframe.ref;
        query_view.camera = view.camera;
        std::string conflict = odometry_disagrees(query_view, row.ref, *pose_vehicle);
        if (!conflict.empty()) {
          ground->result.verified = false;
          ground->result.reason = std::move(conflict);
        }
      }
      if (!ground->result.verified && ground_failure.empty()) ground_failure = ground->result.reason;
      if (ground->result.verified) {
        verified = candidate_of(h);
        check.verification = {"ground", ground->result.matches, ground->result.inliers, 0, 0};
        check.failure.clear();
        check.pose = ground->T_match_query;
        check.pose_vehicle = pose_vehicle;
        check.pose_source = "ground";
        check.view = Direction::kOpposite;
        verified_direction =
            (pose_vehicle->q * Eigen::Vector3d::UnitX()).x() < 0 ? Direction::kOpposite : Direction::kSame;
        last_verified_ = VerifiedClosure{keyframe.ref, row.ref, planar_yaw(*pose_vehicle)};
        break;
      }
    }
    if (!verified && !ground_failure.empty()) {
      check.failure += (check.failure.empty() ? "road surface: " : "; road surface: ") + ground_failure;
    }
  }
  keyframe.stamps.verify_end = platform::now_ns();

  const std::size_t first_row = database_.size();
  add_row(keyframe.ref, keyframe.descriptor, keyframe.branch, std::move(keyframe.geometry));
  for (auto& v : keyframe.views) {
    KeyframeRef ref = keyframe.ref;
    ref.camera = v.camera;
    add_row(ref, v.descriptor, {}, std::move(v.geometry));
  }
  if (on_added_) {
    std::vector<AddedRow> added;
    for (std::size_t row = first_row; row < database_.size(); ++row) {
      added.push_back(
          {rows_[row].ref.camera, database_.codes(row), database_.scale(row), &rows_[row].geometry});
    }
    on_added_(keyframe, added);
  }

  std::vector<Decision> decisions;
  const auto primary_best = std::ranges::find_if(hits, [](const ViewHit& h) { return h.view == 0; });
  if (verified) {
    checks_[keyframe.ref.keyframe] = std::move(check);
    const Check& c = checks_[keyframe.ref.keyframe];
    decisions = confidence_.verified(*verified,
                                     fmt::format("verified: {} {} inliers", c.verification.inliers,
                                                 c.pose_source == "ground" ? "road-surface" : "PnP"),
                                     verified_direction);
  } else if (primary_best != hits.end()) {
    // Unverified, the keyframe camera's best hit goes to confidence sharing (as with one camera).
    const Candidate candidate = candidate_of(*primary_best);
    sequence_.remember(candidate);
    checks_[keyframe.ref.keyframe] = std::move(check);
    decisions = confidence_.judge(candidate);
  } else {
    decisions = confidence_.advance(keyframe.ref.s_m);
  }
  settle(decisions, out);
  out.stamps = keyframe.stamps;
  out.stamps.match_end = platform::now_ns();
  return out;
}

std::string MatchStage::odometry_disagrees(const KeyframeRef& query, const KeyframeRef& match,
                                           const platform::Pose& pose_vehicle) const {
  std::string conflict = odometry_conflict(query, match, pose_vehicle);
  return conflict.empty() ? heading_conflict(query, match, pose_vehicle) : conflict;
}

std::string MatchStage::odometry_conflict(const KeyframeRef& query, const KeyframeRef& match,
                                          const platform::Pose& pose_vehicle) const {
  if (verification_.odometry_window_m <= 0 || query.session != session_ || match.session != session_)
    return "";
  const double travelled = query.s_m - match.s_m;
  if (travelled < 0 || travelled > verification_.odometry_window_m || !match.odometry_yaw_rad) return "";
  const auto q = odometry_xy_.find(query.keyframe);
  const auto m = odometry_xy_.find(match.keyframe);
  if (q == odometry_xy_.end() || m == odometry_xy_.end()) return "";
  const Eigen::Vector2d predicted = Eigen::Rotation2Dd(-*match.odometry_yaw_rad) * (q->second - m->second);
  const double off = (pose_vehicle.t.head<2>() - predicted).norm();
  const double tolerance = verification_.odometry_tol_abs_m + verification_.odometry_tol_rel * travelled;
  if (off <= tolerance) return "";
  return fmt::format(
      "the pose puts the query vehicle {:.1f} m from where dead reckoning over {:.1f} m of travel puts it "
      "({:.1f} m from the match vehicle), more than odometry_tol_abs_m + odometry_tol_rel x travel = {:.1f} "
      "m",
      off, travelled, predicted.norm(), tolerance);
}

std::string MatchStage::heading_conflict(const KeyframeRef& query, const KeyframeRef& match,
                                         const platform::Pose& pose) const {
  if (!last_verified_ || verification_.consistency_yaw_deg <= 0) return "";
  const VerifiedClosure& last = *last_verified_;
  const double travelled = query.s_m - last.query.s_m;
  if (travelled > verification_.consistency_window_m || match.session != last.match.session) return "";
  if (!query.odometry_yaw_rad || !last.query.odometry_yaw_rad || !match.odometry_yaw_rad ||
      !last.match.odometry_yaw_rad) {
    return "";  // no yaw-rate signal, or a match from the map
  }
  // Both vehicles turned by what their odometry says since the last closure: its heading, carried over.
  const double predicted = last.yaw_rad + (*query.odometry_yaw_rad - *last.query.odometry_yaw_rad) -
                           (*match.odometry_yaw_rad - *last.match.odometry_yaw_rad);
  const double error_deg = std::abs(std::remainder(planar_yaw(pose) - predicted, 2 * M_PI)) * 180.0 / M_PI;
  if (error_deg <= verification_.consistency_yaw_deg) return "";
  return fmt::format(
      "the PnP pose's heading is {:.0f} deg off what the closure of keyframe {} to {} and odometry give "
      "({:.1f} m of travel since), more than consistency_yaw_deg {}",
      error_deg, last.query.keyframe, last.match.keyframe, travelled, verification_.consistency_yaw_deg);
}

std::optional<MatchStage::GroundCheck> MatchStage::check_ground(const KeyframeRef& query_ref,
                                                                const KeyframeGeometry& query,
                                                                int query_camera, const Row& match) const {
  if (query.ground.empty() || match.geometry.ground.empty()) return std::nullopt;
  const RigCamera* q = rig_camera(query_camera);
  const RigCamera* m = rig_camera(match.ref.camera);
  if (q == nullptr || m == nullptr) return std::nullopt;
  // Odometry knows, within a session, which way both vehicles faced: views it says face the same
  // way are PnP's, and skipping them keeps the check off most candidates (it costs milliseconds each).
  if (query_ref.odometry_yaw_rad && match.ref.odometry_yaw_rad && match.ref.session == query_ref.session) {
    auto axis_yaw = [](const RigCamera& c) {
      const Eigen::Vector3d axis = c.T_vehicle_cam.q * Eigen::Vector3d::UnitZ();
      return std::atan2(axis.y(), axis.x());
    };
    const double between =
        (*query_ref.odometry_yaw_rad + axis_yaw(*q)) - (*match.ref.odometry_yaw_rad + axis_yaw(*m));
    if (std::abs(std::remainder(between, 2 * M_PI)) < M_PI / 2) return std::nullopt;
  }
  GroundCheck out{register_ground(query.ground, match.geometry.ground, verification_.ground), {}};
  if (!out.result.verified) return out;
  out.T_match_query = m->T_vehicle_cam.inverse() * out.result.T_match_query_vehicle * q->T_vehicle_cam;
  // The query camera's axis in the match camera's frame: a same-facing pair is PnP's to verify.
  if ((out.T_match_query.q * Eigen::Vector3d::UnitZ()).z() > 0) {
    out.result.verified = false;
    out.result.reason = "the road surface matches, but the views face the same way (PnP's case)";
  }
  return out;
}

std::optional<VerificationResult> MatchStage::verify_views(const KeyframeGeometry& query, int query_camera,
                                                           const KeyframeGeometry& match,
                                                           int match_camera) const {
  if (query.empty() || match.empty()) return std::nullopt;
  // PnP needs 3-D points on one side: the match's stereo points, or else the query's (a monocular
  // view in the database against a stereo view now), the pose then inverted.
  const bool reverse =
      match.with_depth < verification_.min_inliers && query.with_depth >= verification_.min_inliers;
  const PinholeCamera* model = model_of(reverse ? match_camera : query_camera);
  if (model == nullptr) return std::nullopt;
  if (!reverse) return verify_pnp(query, match, *model, verification_);
  auto result = verify_pnp(match, query, *model, verification_);
  if (result.verified) result.T_match_query = result.T_match_query.inverse();
  return result;
}

MatchedKeyframe MatchStage::finish(const StageStamps& stamps) {
  MatchedKeyframe out;
  out.stamps = stamps;
  settle(confidence_.finish(), out);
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
