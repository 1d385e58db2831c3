// `retrace eval loop EVENTS.jsonl RECORDING`: scores a replay's loop-closure events against ground
// truth (docs/evaluation.md). Prints the tables, writes DIR/loop_eval.{json,csv}, DIR/loop_outcomes.csv
// and draws DIR/loop.png (keyframes coloured by outcome) with tools/plots/plot_loop.py.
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
  cmd->add_option("--radius-m", args->options.radius_m,
                  "A match is valid within this ground-truth camera distance of the query")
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
    if (!(options.radius_m > 0)) return fail(fmt::format("--radius-m: expected > 0, got {}", options.radius_m));
    if (!(options.min_separation_s >= 0)) {
      return fail(fmt::format("--min-separation-s: expected >= 0, got {}", options.min_separation_s));
    }
    auto replay = eval::open_replay(args->events, args->recording);
    if (!replay) return fail(replay.message());
    const drivers::recording::Recording* recording = &replay->recording;
    const eval::EventLog* events = &replay->events;
    fmt::print("{}\n", eval::describe(options));
    auto result = eval::evaluate_loops(*events, recording->groundtruth(), options);
    if (!result) return fail(fmt::format("{}: {}", args->events, result.message()));
    fmt::print("{} loop-closure events, {} keyframe events, {} query keyframes\n", events->loop_closures.size(),
               events->keyframes.size(), result->queries.size());

    const std::string command =
        eval::command_line({"retrace", "eval", "loop", args->events, args->recording, "--radius-m",
                            fmt::format("{}", options.radius_m), "--min-separation-s",
                            fmt::format("{}", options.min_separation_s), "--out", args->out});
    nlohmann::json j;
    j["command"] = command;
    j["events"] = args->events;
    j["recording"] = args->recording;
    j["options"] = {{"radius_m", options.radius_m}, {"min_separation_s", options.min_separation_s}};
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
      j["candidates"].push_back({{"line", events->loop_closure_lines[i]},
                                 {"query_t_ns", e.query.t_ns},
                                 {"match_t_ns", e.match.t_ns},
                                 {"query_xy", {q->t.x(), q->t.y()}},
                                 {"match_xy", {m->t.x(), m->t.y()}},
                                 {"score", e.score},
                                 {"direction", c.opposite ? "opposite" : "same"},
                                 {"accepted", e.accepted},
                                 {"valid", c.valid},
                                 {"distance_m", c.distance_m},
                                 {"heading_deg", c.heading_deg}});
    }
    j["ground_truth_xy"] = ground_truth_path(recording->groundtruth());
    for (auto status : {eval::make_output_folder(args->out), eval::write_json_file(args->out + "/loop_eval.json", j),
                        eval::write_text_file(args->out + "/loop_eval.csv", csv),
                        eval::write_text_file(args->out + "/loop_outcomes.csv", outcomes_csv)}) {
      if (!status) return fail(status.message());
    }
    fmt::print("results: {0}/loop_eval.json, {0}/loop_eval.csv, {0}/loop_outcomes.csv\n", args->out);
    if (args->plot && eval::draw_plot("plot_loop.py", {args->out + "/loop_eval.json", args->out + "/loop.png"})) {
      fmt::print("trajectory figure: {}/loop.png\n", args->out);
    }
  });
}

}  // namespace retrace::tools
