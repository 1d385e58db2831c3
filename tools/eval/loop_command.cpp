// `retrace eval loop EVENTS.jsonl RECORDING`: scores a replay's loop-closure events against ground
// truth (docs/evaluation.md). Prints the tables, writes DIR/loop_eval.{json,csv}, DIR/loop_outcomes.csv
// and DIR/loop_levels.csv (accepted closures by the view-overlap and the pose rule of
// tools/eval/closure_truth.h), and draws DIR/loop.png (keyframes coloured by outcome) with
// tools/plots/plot_loop.py.
#include <cmath>
#include <memory>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "drivers/recording/recording.h"
#include "platform/log.h"
#include "platform/text.h"
#include "tools/eval/eval_commands.h"
#include "tools/eval/eval_output.h"
#include "tools/eval/loop_eval.h"

namespace retrace::tools {

namespace {

nlohmann::json to_json(const eval::DirectionScore& s) {
  return {{"candidates", s.candidates},          {"valid", s.valid},
          {"precision", s.precision},            {"queries_with_true_match", s.queries_with_truth},
          {"queries_found", s.queries_found},    {"recall", s.recall}};
}

nlohmann::json to_json(const eval::AcceptedLevel& l) {
  auto or_null = [&](double v) { return l.error_samples > 0 ? nlohmann::json(v) : nlohmann::json(nullptr); };
  return {{"accepted", l.accepted},
          {"queries_with_true_match", l.queries_with_truth},
          {"view_overlap",
           {{"correct", l.overlap_correct},
            {"precision", l.overlap_precision},
            {"queries_found", l.queries_found_overlap},
            {"recall", l.overlap_recall}}},
          {"pose",
           {{"with_pose", l.with_pose},
            {"correct", l.pose_correct},
            {"precision", l.pose_precision},
            {"queries_found", l.queries_found_pose},
            {"recall", l.pose_recall}}},
          {"direction_label", {{"labelled", l.labelled}, {"agrees", l.label_ok}}},
          {"errors_of_overlap_correct",
           {{"samples", l.error_samples},
            {"median_translation_m", or_null(l.median_translation_error_m)},
            {"median_rotation_deg", or_null(l.median_rotation_error_deg)}}}};
}

// The ground-truth path for the figure, at most ~2000 points.
nlohmann::json ground_truth_path(const platform::Trajectory& truth) {
  nlohmann::json path = nlohmann::json::array();
  const std::size_t stride = std::max<std::size_t>(1, truth.size() / 2000);
  for (std::size_t i = 0; i < truth.size(); i += stride) {
    path.push_back({truth.samples()[i].pose.t.x(), truth.samples()[i].pose.t.y()});
  }
  return path;
}

}  // namespace

void add_eval_loop_command(CLI::App& eval_app, int& exit_code) {
  struct Args {
    std::string events;
    std::string recording;
    std::string out = "loop_eval";
    bool plot = true;
    eval::LoopEvalOptions options;
  };
  auto args = std::make_shared<Args>();
  auto* cmd = eval_app.add_subcommand(
      "loop", "Loop closures of a replay's events against ground truth: outcome per keyframe, precision/recall");
  cmd->add_option("events", args->events, "Events file (JSON lines, docs/events.md)")->required();
  cmd->add_option("recording", args->recording, "The replayed recording (with groundtruth.tum)")->required();
  eval::ClosureTruthOptions& flags = args->options.truth;
  cmd->add_option(
         "--radius-m", flags.radius_m,
         "View-overlap rule: a same-place revisit within this ground-truth camera distance of the query")
      ->capture_default_str();
  cmd->add_option("--pose-translation-m", flags.translation_m,
                  "Pose rule: largest translation error of a correct relative_pose")
      ->capture_default_str();
  cmd->add_option("--pose-rotation-deg", flags.rotation_deg, "Pose rule: largest rotation error")
      ->capture_default_str();
  cmd->add_option("--regressed-translation-m", flags.opposite_translation_m,
                  "Pose rule for regressed poses (pose_source \"regressor\"): largest translation error")
      ->capture_default_str();
  cmd->add_option("--regressed-rotation-deg", flags.opposite_rotation_deg,
                  "Pose rule for regressed poses: largest rotation error")
      ->capture_default_str();
  cmd->add_option("--min-separation-s", args->options.min_separation_s,
                  "Earlier keyframes closer in time than this are the same pass, not true matches for recall")
      ->capture_default_str();
  cmd->add_option("--out", args->out, "Output folder")->capture_default_str();
  cmd->add_flag("!--no-plot", args->plot, "Do not draw loop.png");
  cmd->callback([args, &exit_code] {
    auto log = platform::logger("eval");
    auto fail = [&](const std::string& message) {
      log->error("{}", message);
      exit_code = 1;
    };
    const eval::LoopEvalOptions& options = args->options;
    const eval::ClosureTruthOptions& rules = options.truth;
    for (const auto& [name, value] :
         {std::pair{"--radius-m", rules.radius_m}, std::pair{"--pose-translation-m", rules.translation_m},
          std::pair{"--pose-rotation-deg", rules.rotation_deg},
          std::pair{"--regressed-translation-m", rules.opposite_translation_m},
          std::pair{"--regressed-rotation-deg", rules.opposite_rotation_deg}}) {
      if (!(value > 0)) return fail(fmt::format("{}: expected > 0, got {}", name, value));
    }
    if (!(options.min_separation_s >= 0)) {
      return fail(fmt::format("--min-separation-s: expected >= 0, got {}", options.min_separation_s));
    }
    auto replay = eval::open_replay(args->events, args->recording);
    if (!replay) return fail(replay.message());
    const drivers::recording::Recording* recording = &replay->recording;
    const eval::EventLog* events = &replay->events;
    auto hfov = eval::groundtruth_hfov(recording->info());
    if (!hfov) return fail(fmt::format("{}/{}", args->recording, hfov.message()));
    fmt::print("{}\n", eval::describe(options));
    fmt::print("{}\n{}\n", eval::describe_view_overlap_rule(rules), eval::describe_pose_rule(rules));
    auto rig = eval::cameras_in_groundtruth_frame(recording->info());
    if (!rig) return fail(fmt::format("{}/{}", args->recording, rig.message()));
    auto result = eval::evaluate_loops(*events, recording->groundtruth(), *hfov, options, *rig);
    if (!result) return fail(fmt::format("{}: {}", args->events, result.message()));
    fmt::print("{} loop-closure events, {} keyframe events, {} query keyframes\n", events->loop_closures.size(),
               events->keyframes.size(), result->queries.size());

    const std::string command = eval::command_line(
        {"retrace", "eval", "loop", args->events, args->recording, "--radius-m",
         fmt::format("{}", rules.radius_m), "--min-separation-s", fmt::format("{}", options.min_separation_s),
         "--pose-translation-m", fmt::format("{}", rules.translation_m), "--pose-rotation-deg",
         fmt::format("{}", rules.rotation_deg), "--regressed-translation-m",
         fmt::format("{}", rules.opposite_translation_m), "--regressed-rotation-deg",
         fmt::format("{}", rules.opposite_rotation_deg), "--out", args->out});
    nlohmann::json j;
    j["command"] = command;
    j["events"] = args->events;
    j["recording"] = args->recording;
    j["options"] = {{"radius_m", rules.radius_m},
                    {"min_separation_s", options.min_separation_s},
                    {"heading_tol_deg", rules.view.heading_tol_deg},
                    {"backward_window_m", {rules.view.backward_min_m, rules.view.backward_max_m}},
                    {"groundtruth_hfov_deg", *hfov * 180.0 / M_PI},
                    {"pose_translation_m", rules.translation_m},
                    {"pose_rotation_deg", rules.rotation_deg},
                    {"regressed_translation_m", rules.opposite_translation_m},
                    {"regressed_rotation_deg", rules.opposite_rotation_deg}};
    j["rules"] = {{"view_overlap", eval::describe_view_overlap_rule(rules)},
                  {"pose", eval::describe_pose_rule(rules)}};
    j["counts"] = {{"loop_closures", events->loop_closures.size()},
                   {"keyframe_events", events->keyframes.size()},
                   {"query_keyframes", result->queries.size()}};
    std::string csv = "stage,direction,candidates,valid,precision,queries_with_true_match,queries_found,recall\n";
    std::string outcomes_csv = "stage,outcome,query_keyframes\n";
    fmt::print("{:<7} {:<9} {:>10} {:>6} {:>9} {:>12} {:>6} {:>7}\n", "stage", "direction", "candidates", "valid",
               "precision", "with truth", "found", "recall");
    for (const eval::StageScore* stage : {&result->before, &result->after}) {
      nlohmann::json s = {{"stage", stage->stage}};
      for (const auto& [name, score] : {std::pair{"same", &stage->same}, std::pair{"opposite", &stage->opposite},
                                        std::pair{"all", &stage->all}}) {
        s[name] = to_json(*score);
        csv += fmt::format("{},{},{},{},{:.6f},{},{},{:.6f}\n", stage->stage, name, score->candidates, score->valid,
                           score->precision, score->queries_with_truth, score->queries_found, score->recall);
        fmt::print("{:<7} {:<9} {:>10} {:>6} {:>9.3f} {:>12} {:>6} {:>7.3f}\n", stage->stage, name,
                   score->candidates, score->valid, score->precision, score->queries_with_truth,
                   score->queries_found, score->recall);
      }
      for (eval::Outcome o : eval::kAllOutcomes) {
        const int n = stage->outcomes[static_cast<std::size_t>(o)];
        s["outcomes"][std::string(eval::to_string(o))] = n;
        outcomes_csv += fmt::format("{},{},{}\n", stage->stage, eval::to_string(o), n);
      }
      j["stages"].push_back(std::move(s));
    }
    fmt::print("outcomes per query keyframe (before / after confidence sharing):\n");
    for (eval::Outcome o : eval::kAllOutcomes) {
      fmt::print("  {:<28} {:>5} / {:>5}\n", eval::to_string(o), result->before.outcomes[static_cast<std::size_t>(o)],
                 result->after.outcomes[static_cast<std::size_t>(o)]);
    }

    // Accepted closures at both levels (closure_truth.h).
    std::string levels_csv =
        "direction,accepted,queries_with_true_match,overlap_correct,overlap_precision,overlap_recall,"
        "with_pose,pose_correct,pose_precision,pose_recall,labelled,label_agrees,error_samples,"
        "median_translation_error_m,median_rotation_error_deg\n";
    fmt::print("accepted closures by the view-overlap rule and by the pose rule:\n");
    fmt::print("{:<9} {:>8} {:>10} | {:>7} {:>9} {:>6} | {:>7} {:>9} {:>6} | {:>9} | {:>8} {:>8}\n",
               "direction", "accepted", "with truth", "overlap", "precision", "recall", "pose ok",
               "precision", "recall", "label ok", "med. m", "med. deg");
    for (const auto& [name, level] :
         {std::pair{"same", &result->accepted_same}, std::pair{"opposite", &result->accepted_opposite},
          std::pair{"all", &result->accepted_all}}) {
      const eval::AcceptedLevel& l = *level;
      j["accepted"][name] = to_json(l);
      const std::string t = l.error_samples > 0 ? fmt::format("{:.3f}", l.median_translation_error_m) : "";
      const std::string r = l.error_samples > 0 ? fmt::format("{:.3f}", l.median_rotation_error_deg) : "";
      levels_csv += fmt::format("{},{},{},{},{:.6f},{:.6f},{},{},{:.6f},{:.6f},{},{},{},{},{}\n", name,
                                l.accepted, l.queries_with_truth, l.overlap_correct, l.overlap_precision,
                                l.overlap_recall, l.with_pose, l.pose_correct, l.pose_precision,
                                l.pose_recall, l.labelled, l.label_ok, l.error_samples, t, r);
      fmt::print(
          "{:<9} {:>8} {:>10} | {:>7} {:>9.3f} {:>6.3f} | {:>7} {:>9.3f} {:>6.3f} | {:>4}/{:<4} | {:>8} "
          "{:>8}\n",
          name, l.accepted, l.queries_with_truth, l.overlap_correct, l.overlap_precision, l.overlap_recall,
          l.pose_correct, l.pose_precision, l.pose_recall, l.label_ok, l.labelled, t.empty() ? "-" : t,
          r.empty() ? "-" : r);
    }
    fmt::print("(med.: median pose error of the accepted closures correct by the view-overlap rule)\n");
    fmt::print(
        "chance: an earlier view drawn at random overlaps a query view: same {:.3f}, opposite {:.3f}\n",
        result->chance_same, result->chance_opposite);
    j["chance"] = {{"same", result->chance_same}, {"opposite", result->chance_opposite}};

    j["keyframes"] = nlohmann::json::array();
    for (const eval::QueryResult& q : result->queries) {
      j["keyframes"].push_back({{"keyframe", q.keyframe.keyframe},
                                {"t_ns", q.keyframe.t_ns},
                                {"x", q.position.x()},
                                {"y", q.position.y()},
                                {"true_same", q.true_same},
                                {"true_opposite", q.true_opposite},
                                {"before", eval::to_string(q.before)},
                                {"after", eval::to_string(q.after)}});
    }
    j["candidates"] = nlohmann::json::array();
    for (std::size_t i = 0; i < result->candidates.size(); ++i) {
      const auto& e = events->loop_closures[i];
      const auto& c = result->candidates[i];
      const auto q = recording->groundtruth().at(e.query.t_ns);
      const auto m = recording->groundtruth().at(e.match.t_ns);
      j["candidates"].push_back(
          {{"line", events->loop_closure_lines[i]},
           {"query_t_ns", e.query.t_ns},
           {"match_t_ns", e.match.t_ns},
           {"query_xy", {q->t.x(), q->t.y()}},
           {"match_xy", {m->t.x(), m->t.y()}},
           {"score", e.score},
           {"direction", c.opposite ? "opposite" : "same"},
           {"accepted", e.accepted},
           {"valid", c.valid},
           {"distance_m", c.distance_m},
           {"heading_deg", c.heading_deg},
           {"view_overlap_ok", c.truth.view_overlap_ok},
           {"view_overlap_reason", c.truth.view_overlap_reason},
           {"truth_direction", c.truth.truth_opposite ? "opposite" : "same"},
           {"direction_label_ok", c.truth.direction_label_ok},
           {"pose_source", eval::effective_pose_source(e)},
           {"pose_ok", c.truth.pose_ok},
           {"regressor_tolerance", c.truth.regressor_tolerance},
           {"translation_error_m",
            c.truth.has_pose ? nlohmann::json(c.truth.translation_error_m) : nlohmann::json(nullptr)},
           {"rotation_error_deg",
            c.truth.has_pose ? nlohmann::json(c.truth.rotation_error_deg) : nlohmann::json(nullptr)}});
    }
    j["ground_truth_xy"] = ground_truth_path(recording->groundtruth());
    for (auto status :
         {eval::make_output_folder(args->out), eval::write_json_file(args->out + "/loop_eval.json", j),
          eval::write_text_file(args->out + "/loop_eval.csv", csv),
          eval::write_text_file(args->out + "/loop_outcomes.csv", outcomes_csv),
          eval::write_text_file(args->out + "/loop_levels.csv", levels_csv)}) {
      if (!status) return fail(status.message());
    }
    fmt::print("results: {0}/loop_eval.json, {0}/loop_eval.csv, {0}/loop_outcomes.csv, {0}/loop_levels.csv\n",
               args->out);
    if (args->plot && eval::draw_plot("plot_loop.py", {args->out + "/loop_eval.json", args->out + "/loop.png"})) {
      fmt::print("trajectory figure: {}/loop.png\n", args->out);
    }
  });
}

}  // namespace retrace::tools
