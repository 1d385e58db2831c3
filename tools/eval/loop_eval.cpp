// Event-log parsing and loop-closure scoring of `retrace eval loop`; see loop_eval.h.
#include "tools/eval/loop_eval.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <tuple>
#include <utility>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "platform/text.h"

namespace retrace::tools::eval {

namespace {

using nlohmann::json;
using platform::make_error;

// "<source>:<line>: field '<name>': expected <what>"
platform::Error field_error(const std::string& source, int line, std::string_view name, std::string_view what) {
  return make_error("{}:{}: field '{}': expected {}", source, line, name, what);
}

platform::Result<double> number(const json& object, const char* name, const std::string& source, int line) {
  if (!object.contains(name) || !object[name].is_number()) return field_error(source, line, name, "a number");
  return object[name].get<double>();
}

platform::Result<pipeline::KeyframeRef> keyframe_ref(const json& object, const std::string& prefix,
                                                     const std::string& source, int line) {
  const json* o = prefix.empty() ? &object : nullptr;
  if (!prefix.empty()) {
    if (!object.contains(prefix) || !object[prefix].is_object()) return field_error(source, line, prefix, "an object");
    o = &object[prefix];
  }
  const std::string dot = prefix.empty() ? "" : prefix + ".";
  pipeline::KeyframeRef ref;
  for (const char* name : {"keyframe", "t_ns"}) {
    if (!o->contains(name) || !(*o)[name].is_number_integer() || (*o)[name].get<std::int64_t>() < 0) {
      return field_error(source, line, dot + name, "an integer >= 0");
    }
  }
  ref.keyframe = (*o)["keyframe"].get<std::uint64_t>();
  ref.t_ns = (*o)["t_ns"].get<platform::TimeNs>();
  if (o->contains("s_m")) {
    if (!(*o)["s_m"].is_number()) return field_error(source, line, dot + "s_m", "a number");
    ref.s_m = (*o)["s_m"].get<double>();
  }
  if (o->contains("session")) {
    if (!(*o)["session"].is_number_unsigned()) return field_error(source, line, dot + "session", "an integer >= 0");
    ref.session = (*o)["session"].get<std::uint32_t>();
  }
  if (o->contains("camera")) {  // optional (docs/events.md); older logs lack it
    const json& c = (*o)["camera"];
    if (!c.is_number_unsigned() || c.get<std::uint64_t>() > 15) {
      return field_error(source, line, dot + "camera", "a camera index 0..15");
    }
    ref.camera = c.get<int>();
  }
  return ref;
}

// A pose field ("relative_pose", "relative_pose_vehicle"): {"t": [3 numbers], "q": [w, x, y, z]}.
platform::Result<platform::Pose> pose_field(const json& value, const std::string& field,
                                            const std::string& source, int line) {
  auto numbers = [&](const char* name, std::size_t n) -> platform::Result<std::vector<double>> {
    if (!value.contains(name) || !value[name].is_array() || value[name].size() != n) {
      return field_error(source, line, field + "." + name, fmt::format("{} numbers", n));
    }
    std::vector<double> out;
    for (const json& x : value[name]) {
      if (!x.is_number()) return field_error(source, line, field + "." + name, fmt::format("{} numbers", n));
      out.push_back(x.get<double>());
    }
    return out;
  };
  if (!value.is_object()) return field_error(source, line, field, "an object or null");
  auto t = numbers("t", 3);
  if (!t) return t.error();
  auto q = numbers("q", 4);
  if (!q) return q.error();
  const Eigen::Quaterniond quaternion((*q)[0], (*q)[1], (*q)[2], (*q)[3]);  // w, x, y, z
  if (!(quaternion.norm() > 1e-9)) return field_error(source, line, field + ".q", "a non-zero quaternion");
  platform::Pose pose;
  pose.t = Eigen::Vector3d((*t)[0], (*t)[1], (*t)[2]);
  pose.q = quaternion.normalized();
  return pose;
}

platform::Result<pipeline::Direction> direction_field(const json& j, const char* name,
                                                      const std::string& source, int line) {
  const std::string value = j.contains(name) && j[name].is_string() ? j[name].get<std::string>() : "";
  if (value == "same") return pipeline::Direction::kSame;
  if (value == "opposite") return pipeline::Direction::kOpposite;
  if (value == "unknown") return pipeline::Direction::kUnknown;
  return field_error(source, line, name, "\"same\", \"opposite\" or \"unknown\"");
}

platform::Result<pipeline::LoopClosureEvent> loop_closure(const json& j, const std::string& source, int line,
                                                          pipeline::Direction& view_direction) {
  pipeline::LoopClosureEvent e;
  auto query = keyframe_ref(j, "query", source, line);
  if (!query) return query.error();
  auto match = keyframe_ref(j, "match", source, line);
  if (!match) return match.error();
  e.query = *query;
  e.match = *match;
  auto score = number(j, "score", source, line);
  if (!score) return score.error();
  e.score = *score;
  auto direction = direction_field(j, "direction", source, line);
  if (!direction) return direction.error();
  e.direction = *direction;
  view_direction = pipeline::Direction::kUnknown;
  if (j.contains("view_direction")) {  // optional (docs/events.md); older logs lack it
    auto view = direction_field(j, "view_direction", source, line);
    if (!view) return view.error();
    view_direction = *view;
    e.view = *view;
  }
  if (!j.contains("accepted") || !j["accepted"].is_boolean()) return field_error(source, line, "accepted", "true or false");
  e.accepted = j["accepted"].get<bool>();
  if (j.contains("reason") && j["reason"].is_string()) e.reason = j["reason"].get<std::string>();
  if (j.contains("relative_pose") && !j["relative_pose"].is_null()) {
    auto pose = pose_field(j["relative_pose"], "relative_pose", source, line);
    if (!pose) return pose.error();
    e.relative_pose = *pose;
  }
  if (j.contains("relative_pose_vehicle") &&
      !j["relative_pose_vehicle"].is_null()) {  // optional: a calibrated rig
    auto pose = pose_field(j["relative_pose_vehicle"], "relative_pose_vehicle", source, line);
    if (!pose) return pose.error();
    e.relative_pose_vehicle = *pose;
  }
  if (j.contains("pose_source")) {  // optional (docs/events.md); older logs lack it
    const json& p = j["pose_source"];
    const std::string value = p.is_string() ? p.get<std::string>() : "?";
    if (value != "pnp" && value != "essential" && value != "ground" && value != "structure" &&
        value != "regressor" && value != "none") {
      return field_error(source, line, "pose_source",
                         "\"pnp\", \"essential\", \"ground\", \"structure\", \"regressor\" or \"none\"");
    }
    e.pose_source = value == "none" ? "" : value;  // "" is "none" in memory (pipeline/events.h)
  }
  return e;
}

// Keyframes are told apart by session and time (ids restart per session), their views by camera.
using KeyframeKey = std::pair<std::uint32_t, platform::TimeNs>;
KeyframeKey key(const pipeline::KeyframeRef& k) { return {k.session, k.t_ns}; }
using ViewKey = std::tuple<std::uint32_t, platform::TimeNs, int>;
ViewKey view_key(const pipeline::KeyframeRef& k) { return {k.session, k.t_ns, k.camera}; }

}  // namespace

platform::Result<EventLog> parse_event_log(std::string_view text, const std::string& source) {
  EventLog log;
  platform::LineReader lines(text);
  std::string_view line;
  while (lines.next(line)) {
    if (platform::trim(line).empty()) continue;
    const int n = static_cast<int>(lines.line_number());
    const json j = json::parse(line, nullptr, /*allow_exceptions=*/false);
    if (j.is_discarded() || !j.is_object()) return make_error("{}:{}: not a JSON object", source, n);
    if (!j.contains("type") || !j["type"].is_string()) return field_error(source, n, "type", "a string");
    const std::string type = j["type"].get<std::string>();
    if (type == "keyframe") {
      auto ref = keyframe_ref(j, "", source, n);
      if (!ref) return ref.error();
      log.keyframes.push_back(*ref);
      std::vector<int> views;
      if (j.contains("views")) {  // optional (docs/events.md): the rig's other cameras
        const json& v = j["views"];
        bool ok = v.is_array();
        for (std::size_t i = 0; ok && i < v.size(); ++i) {
          ok = v[i].is_number_unsigned() && v[i].get<std::uint64_t>() <= 15;
          if (ok) views.push_back(v[i].get<int>());
        }
        if (!ok) return field_error(source, n, "views", "an array of camera indices 0..15");
      }
      log.keyframe_views.push_back(std::move(views));
    } else if (type == "loop_closure") {
      pipeline::Direction view_direction = pipeline::Direction::kUnknown;
      auto e = loop_closure(j, source, n, view_direction);
      if (!e) return e.error();
      log.loop_closures.push_back(std::move(*e));
      log.loop_closure_lines.push_back(n);
      log.view_directions.push_back(view_direction);
    }
  }
  return log;
}

platform::Result<Replay> open_replay(const std::string& events_path, const std::string& recording_path) {
  auto recording = drivers::recording::Recording::open(recording_path);
  if (!recording) return recording.error();
  if (!recording->has_groundtruth()) return make_error("{}: no groundtruth.tum to score against", recording_path);
  auto text = platform::read_file(events_path);
  if (!text) return make_error("{}: cannot open", events_path);
  auto events = parse_event_log(*text, events_path);
  if (!events) return events.error();
  return Replay{std::move(*recording), std::move(*events)};
}

std::string describe(const LoopEvalOptions& o) {
  return fmt::format(
      "eval loop: a candidate is valid by the {}; accepted closures are also scored by the {}; recall counts "
      "the query keyframes with a valid match among keyframes at least {} s earlier",
      describe_view_overlap_rule(o.truth), describe_pose_rule(o.truth), o.min_separation_s);
}

std::string_view to_string(Outcome outcome) {
  switch (outcome) {
    case Outcome::kNoMatch:
      return "no_match";
    case Outcome::kSingleValid:
      return "single_valid";
    case Outcome::kMultipleValid:
      return "multiple_valid";
    case Outcome::kValidWithFalsePositives:
      return "valid_with_false_positives";
    case Outcome::kInvalid:
      return "invalid";
  }
  return "?";
}

Outcome classify(int valid, int invalid) {
  if (valid == 0) return invalid == 0 ? Outcome::kNoMatch : Outcome::kInvalid;
  if (invalid > 0) return Outcome::kValidWithFalsePositives;
  return valid == 1 ? Outcome::kSingleValid : Outcome::kMultipleValid;
}

platform::Result<LoopEvaluation> evaluate_loops(const EventLog& log, const platform::Trajectory& truth,
                                                double hfov_rad, const LoopEvalOptions& options,
                                                std::span<const platform::Pose> T_gt_cam) {
  if (truth.empty()) return make_error("no ground truth to score against");
  auto pose_at = [&](const pipeline::KeyframeRef& k, std::string_view what) -> platform::Result<platform::Pose> {
    auto pose = truth.at(k.t_ns);
    if (!pose) {
      return make_error("{} keyframe {} (t_ns {}): outside the ground truth: {}", what, k.keyframe, k.t_ns,
                        pose.message());
    }
    auto view = view_pose(*pose, k.camera, T_gt_cam);
    if (!view) {
      return make_error("{} keyframe {}: camera {} is not in the recording (it has {})", what, k.keyframe,
                        k.camera, T_gt_cam.size());
    }
    return *view;
  };

  // Every view of a keyframe the log knows of, by key, with its ground-truth camera pose.
  std::map<ViewKey, std::pair<pipeline::KeyframeRef, platform::Pose>> keyframes;
  auto add_keyframe = [&](const pipeline::KeyframeRef& k, std::string_view what) -> platform::Status {
    if (keyframes.count(view_key(k)) != 0) return {};
    auto pose = pose_at(k, what);
    if (!pose) return pose.error();
    keyframes.emplace(view_key(k), std::make_pair(k, *pose));
    return {};
  };
  for (std::size_t i = 0; i < log.keyframes.size(); ++i) {
    if (auto s = add_keyframe(log.keyframes[i], "keyframe event"); !s) return s.error();
    if (i >= log.keyframe_views.size()) continue;
    for (int camera : log.keyframe_views[i]) {
      pipeline::KeyframeRef view = log.keyframes[i];
      view.camera = camera;
      if (auto s = add_keyframe(view, "keyframe event's view"); !s) return s.error();
    }
  }
  std::vector<KeyframeKey> query_keys;
  for (const auto& [k, value] : keyframes) query_keys.push_back(key(value.first));
  for (const auto& e : log.loop_closures) {
    if (auto s = add_keyframe(e.query, "query"); !s) return s.error();
    if (auto s = add_keyframe(e.match, "match"); !s) return s.error();
    if (log.keyframes.empty()) query_keys.push_back(key(e.query));
  }
  std::sort(query_keys.begin(), query_keys.end(),
            [](const KeyframeKey& a, const KeyframeKey& b) { return std::tie(a.second, a.first) < std::tie(b.second, b.first); });
  query_keys.erase(std::unique(query_keys.begin(), query_keys.end()), query_keys.end());

  LoopEvaluation out;
  out.before.stage = "before";
  out.after.stage = "after";
  for (std::size_t i = 0; i < log.loop_closures.size(); ++i) {
    const auto& e = log.loop_closures[i];
    const platform::Pose& q = keyframes.at(view_key(e.query)).second;
    const platform::Pose& m = keyframes.at(view_key(e.match)).second;
    const pipeline::Direction view =
        i < log.view_directions.size() ? log.view_directions[i] : pipeline::Direction::kUnknown;
    ScoredCandidate c;
    c.truth = judge_closure(e, q, m, hfov_rad, options.truth, view);
    c.distance_m = c.truth.distance_m;
    c.heading_deg = c.truth.heading_deg;
    const pipeline::Direction label = direction_label(e, view);
    c.opposite = label == pipeline::Direction::kUnknown ? c.truth.truth_opposite
                                                        : label == pipeline::Direction::kOpposite;
    c.valid = c.truth.view_overlap_ok;
    out.candidates.push_back(c);
  }

  // Per query: counts of valid/invalid candidates per stage and direction, and accepted pose-correct ones.
  struct Counts {
    int valid[2][2] = {{0, 0}, {0, 0}};    // [stage][opposite]
    int invalid[2][2] = {{0, 0}, {0, 0}};
    int pose_ok[2] = {0, 0};  // accepted, [opposite]
  };
  std::map<KeyframeKey, Counts> counts;
  StageScore* stages[2] = {&out.before, &out.after};
  AcceptedLevel* levels[2] = {&out.accepted_same, &out.accepted_opposite};
  std::vector<double> translation_errors[3];  // [same, opposite, all]
  std::vector<double> rotation_errors[3];
  for (std::size_t i = 0; i < log.loop_closures.size(); ++i) {
    const auto& e = log.loop_closures[i];
    const ScoredCandidate& c = out.candidates[i];
    Counts& n = counts[key(e.query)];
    for (int stage = 0; stage < 2; ++stage) {
      if (stage == 1 && !e.accepted) continue;
      (c.valid ? n.valid : n.invalid)[stage][c.opposite ? 1 : 0] += 1;
      DirectionScore& d = c.opposite ? stages[stage]->opposite : stages[stage]->same;
      for (DirectionScore* s : {&d, &stages[stage]->all}) {
        s->candidates += 1;
        s->valid += c.valid ? 1 : 0;
      }
    }
    if (!e.accepted) continue;
    n.pose_ok[c.opposite ? 1 : 0] += c.truth.pose_ok ? 1 : 0;
    for (AcceptedLevel* level : {levels[c.opposite ? 1 : 0], &out.accepted_all}) {
      level->accepted += 1;
      level->overlap_correct += c.valid ? 1 : 0;
      level->pose_correct += c.truth.pose_ok ? 1 : 0;
      level->with_pose += c.truth.has_pose ? 1 : 0;
      level->labelled += c.truth.direction_labelled ? 1 : 0;
      level->label_ok += c.truth.direction_label_ok ? 1 : 0;
    }
    if (c.valid && c.truth.has_pose) {
      for (int d : {c.opposite ? 1 : 0, 2}) {
        translation_errors[d].push_back(c.truth.translation_error_m);
        rotation_errors[d].push_back(c.truth.rotation_error_deg);
      }
    }
  }

  const double separation_ns = options.min_separation_s * 1e9;
  int chance_queries = 0;
  for (const KeyframeKey& k : query_keys) {
    // The keyframe's views (one for one camera); a revisit of any of them by any earlier view counts.
    QueryResult r;
    bool first = true;
    int earlier = 0, overlapping_same = 0, overlapping_opposite = 0;
    for (auto it = keyframes.lower_bound({k.first, k.second, 0});
         it != keyframes.end() && key(it->second.first) == k; ++it) {
      const auto& [ref, pose] = it->second;
      if (first) {
        r.keyframe = ref;
        r.position = pose.t;
        first = false;
      }
      for (const auto& [other_key, other] : keyframes) {
        if (static_cast<double>(other.first.t_ns) > static_cast<double>(ref.t_ns) - separation_ns) continue;
        ++earlier;
        switch (view_overlap(pose, other.second, hfov_rad, options.truth)) {
          case ViewOverlap::kSame:
            r.true_same = true;
            ++overlapping_same;
            break;
          case ViewOverlap::kOpposite:
            r.true_opposite = true;
            ++overlapping_opposite;
            break;
          case ViewOverlap::kNone:
            break;
        }
      }
    }
    if (earlier > 0) {
      chance_queries += 1;
      out.chance_same += static_cast<double>(overlapping_same) / earlier;
      out.chance_opposite += static_cast<double>(overlapping_opposite) / earlier;
    }
    const Counts n = counts.count(k) != 0 ? counts.at(k) : Counts{};
    const bool truths[2] = {r.true_same, r.true_opposite};
    for (int stage = 0; stage < 2; ++stage) {
      const int valid = n.valid[stage][0] + n.valid[stage][1];
      const int invalid = n.invalid[stage][0] + n.invalid[stage][1];
      const Outcome o = classify(valid, invalid);
      (stage == 0 ? r.before : r.after) = o;
      stages[stage]->outcomes[static_cast<std::size_t>(o)] += 1;
      DirectionScore* scores[2] = {&stages[stage]->same, &stages[stage]->opposite};
      for (int dir = 0; dir < 2; ++dir) {
        if (!truths[dir]) continue;
        scores[dir]->queries_with_truth += 1;
        scores[dir]->queries_found += n.valid[stage][dir] > 0 ? 1 : 0;
      }
      if (r.true_same || r.true_opposite) {
        stages[stage]->all.queries_with_truth += 1;
        stages[stage]->all.queries_found += valid > 0 ? 1 : 0;
      }
    }
    for (int dir = 0; dir < 2; ++dir) {
      if (!truths[dir]) continue;
      levels[dir]->queries_with_truth += 1;
      levels[dir]->queries_found_overlap += n.valid[1][dir] > 0 ? 1 : 0;
      levels[dir]->queries_found_pose += n.pose_ok[dir] > 0 ? 1 : 0;
    }
    if (r.true_same || r.true_opposite) {
      out.accepted_all.queries_with_truth += 1;
      out.accepted_all.queries_found_overlap += n.valid[1][0] + n.valid[1][1] > 0 ? 1 : 0;
      out.accepted_all.queries_found_pose += n.pose_ok[0] + n.pose_ok[1] > 0 ? 1 : 0;
    }
    out.queries.push_back(r);
  }
  if (chance_queries > 0) {
    out.chance_same /= chance_queries;
    out.chance_opposite /= chance_queries;
  }
  auto ratio = [](int a, int b) { return b > 0 ? static_cast<double>(a) / b : 0.0; };
  for (StageScore* stage : stages) {
    for (DirectionScore* s : {&stage->same, &stage->opposite, &stage->all}) {
      s->precision = ratio(s->valid, s->candidates);
      s->recall = ratio(s->queries_found, s->queries_with_truth);
    }
  }
  auto median = [](std::vector<double> v) {
    if (v.empty()) return 0.0;
    std::sort(v.begin(), v.end());
    const std::size_t h = v.size() / 2;
    return v.size() % 2 == 1 ? v[h] : 0.5 * (v[h - 1] + v[h]);
  };
  AcceptedLevel* all_levels[3] = {&out.accepted_same, &out.accepted_opposite, &out.accepted_all};
  for (int d = 0; d < 3; ++d) {
    AcceptedLevel& l = *all_levels[d];
    l.overlap_precision = ratio(l.overlap_correct, l.accepted);
    l.overlap_recall = ratio(l.queries_found_overlap, l.queries_with_truth);
    l.pose_precision = ratio(l.pose_correct, l.accepted);
    l.pose_recall = ratio(l.queries_found_pose, l.queries_with_truth);
    l.error_samples = static_cast<int>(translation_errors[d].size());
    l.median_translation_error_m = median(translation_errors[d]);
    l.median_rotation_error_deg = median(rotation_errors[d]);
  }
  return out;
}

}  // namespace retrace::tools::eval
