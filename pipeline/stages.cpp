#include "pipeline/stages.h"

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

std::vector<Half> to_half(std::span<const float> values) { return {values.begin(), values.end()}; }
std::vector<float> to_float(const std::vector<Half>& values) { return {values.begin(), values.end()}; }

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
  if (rig_ && verification_.enabled)
    out.geometry = extract_geometry(image, job.partner, *rig_, verification_);
  job.frame = drivers::Frame{};  // back to the camera's pool before the next stage
  out.stamps = job.stamps;
  out.stamps.encode_end = platform::now_ns();
  return out;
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
  database_.add_quantised({ref.keyframe, ref.session, ref.s_m, ref.t_ns}, codes, scale);
  row_of_[key(ref.session, ref.keyframe)] = rows_.size();
  rows_.push_back({ref, to_half(branch), std::move(geometry)});
}

void MatchStage::preload(const KeyframeDatabase& loaded, std::vector<std::vector<float>> branches,
                         std::vector<KeyframeGeometry> geometry) {
  for (std::size_t row = 0; row < loaded.size(); ++row) {
    const auto& info = loaded.info(row);
    preload({info.id, info.t_ns, info.s_m, info.session}, loaded.codes(row), loaded.scale(row),
            row < branches.size() ? std::move(branches[row]) : std::vector<float>{},
            row < geometry.size() ? std::move(geometry[row]) : KeyframeGeometry{});
  }
}

void MatchStage::settle(const std::vector<Decision>& decisions, MatchedKeyframe& out) {
  for (const auto& decision : decisions) {
    // A tentative candidate has no verdict yet; its one event comes when it is confirmed or expires.
    if (decision.verdict == Verdict::kTentative) continue;
    const auto& c = decision.candidate;
    const auto query_row = row_of_.find(key(session_, c.query));
    const auto match_row = row_of_.find(key(c.match_session, c.match));
    if (query_row == row_of_.end() || match_row == row_of_.end()) continue;  // cannot happen: both were added
    const Row& query = rows_[query_row->second];
    const Row& match = rows_[match_row->second];
    LoopClosureEvent event;
    event.query = query.ref;
    event.match = match.ref;
    event.score = c.score;
    event.direction = decision.direction;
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
      event.pose_source = "pnp";
    } else if (event.accepted && gating()) {
      // Confidence sharing accepted a candidate that geometry did not prove; its direction decides
      // which check it still has to pass.
      if (decision.direction == Direction::kOpposite) {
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
            fmt::format("{} direction but not verified geometrically: {} ({})", to_string(decision.direction),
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
  const std::size_t branch = rows_.empty() ? 0 : rows_.back().branch.size() * sizeof(Half);
  // An unordered_map node: the key-value pair and the next pointer, plus its bucket slot.
  const std::size_t index = sizeof(std::pair<const std::uint64_t, std::size_t>) + 2 * sizeof(void*);
  const std::size_t geometry = rows_.empty() ? 0 : rows_.back().geometry.bytes();
  return database_.bytes_per_row() + sizeof(Row) + branch + geometry + index;
}

MatchedKeyframe MatchStage::process(EncodedKeyframe keyframe) {
  keyframe.stamps.match_start = platform::now_ns();
  MatchedKeyframe out;
  out.ref = keyframe.ref;

  // Search before adding, so a keyframe never matches itself.
  std::vector<SearchHit> hits;
  out.database_ready = database_.size() >= static_cast<std::size_t>(options_.min_database);
  if (out.database_ready) {
    const SearchFilter filter{session_, keyframe.ref.s_m, options_.exclude_recent_m};
    hits = database_.search(keyframe.descriptor, gating() ? verification_.candidates : 1, filter);
  }
  const double tau = confidence_.options().tau;
  std::erase_if(hits, [&](const SearchHit& hit) { return hit.score() < tau; });

  auto candidate_of = [&](const SearchHit& hit) {
    const auto& info = database_.info(hit.row);
    Candidate candidate;
    candidate.query = keyframe.ref.keyframe;
    candidate.query_s = keyframe.ref.s_m;
    candidate.match = info.id;
    candidate.match_session = info.session;
    candidate.match_s = info.s_m;
    candidate.score = hit.score();
    return candidate;
  };

  // Geometry first: the nearest keyframes, best score first, until one verifies.
  Check check;
  std::optional<Candidate> verified;
  keyframe.stamps.verify_start = platform::now_ns();
  if (gating() && !keyframe.geometry.empty()) {
    for (const auto& hit : hits) {
      const KeyframeGeometry& geometry = rows_[hit.row].geometry;
      if (geometry.empty()) continue;
      auto result = verify_pnp(keyframe.geometry, geometry, *camera_, verification_);
      if (check.failure.empty() || result.verified) {
        check.verification = {"pnp", result.matches, result.inliers, 0, 0};
        check.failure = result.reason;
      }
      if (result.verified) {
        verified = candidate_of(hit);
        check.pose = result.T_match_query;
        break;
      }
    }
  }
  keyframe.stamps.verify_end = platform::now_ns();

  database_.add({keyframe.ref.keyframe, keyframe.ref.session, keyframe.ref.s_m, keyframe.ref.t_ns},
                keyframe.descriptor);
  row_of_[key(keyframe.ref.session, keyframe.ref.keyframe)] = rows_.size();
  rows_.push_back({keyframe.ref, to_half(keyframe.branch), std::move(keyframe.geometry)});
  if (on_added_) {
    const std::size_t row = database_.size() - 1;
    on_added_(keyframe, database_.codes(row), database_.scale(row));
  }

  std::vector<Decision> decisions;
  if (verified) {
    checks_[keyframe.ref.keyframe] = std::move(check);
    decisions = confidence_.verified(
        *verified,
        fmt::format("verified: {} PnP inliers", checks_[keyframe.ref.keyframe].verification.inliers));
  } else if (!hits.empty()) {
    const Candidate candidate = candidate_of(hits.front());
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

std::vector<std::string> RegressStage::process(MatchedKeyframe& keyframe) {
  keyframe.stamps.regress_start = platform::now_ns();
  std::vector<std::string> errors;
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
      errors.push_back(outputs.message());
      continue;
    }
    auto pose = models::pose_from_outputs(*scaling_, *outputs);
    if (!pose) {
      errors.push_back(pose.message());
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
