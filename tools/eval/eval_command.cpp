// `retrace eval place --db RECORDING --query RECORDING --model FILE...`: place-recognition
// evaluation (paper IV-A and its PR figure). Prints a table, writes DIR/place_eval.{json,csv} and
// draws DIR/pr.png with tools/plots/plot_pr.py.
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "platform/log.h"
#include "tools/eval/eval_commands.h"
#include "tools/eval/eval_output.h"
#include "tools/eval/place_eval.h"
#include "tools/retrace/commands.h"
#include "tools/retrace/script_path.h"

namespace retrace::tools {

namespace {

struct ModelResult {
  std::string path;
  std::string label;
  std::vector<eval::CaseMetrics> cases;
};

platform::Status write_outputs(const std::string& out, const eval::PlaceEvalOptions& options,
                               bool same_recording, const std::string& db, const std::string& query,
                               std::size_t n_db, std::size_t n_query,
                               const std::vector<ModelResult>& results, const std::string& command) {
  std::error_code ec;
  std::filesystem::create_directories(out, ec);
  if (ec) return platform::make_error("{}: cannot create folder: {}", out, ec.message());

  nlohmann::json j;
  j["command"] = command;  // `retrace report` shows it
  j["database"] = {{"recording", db}, {"samples", n_db}};
  j["query"] = {{"recording", query}, {"samples", n_query}};
  j["options"] = {{"positive_radius_m", options.positive_radius_m},
                  {"heading_tol_deg", options.heading_tol_deg},
                  {"every", options.every},
                  {"same_recording", same_recording},
                  {"same_recording_exclusion_s", same_recording ? options.same_recording_exclusion_s : 0.0}};
  j["models"] = nlohmann::json::array();
  std::string csv =
      "model,case,queries,negatives,recall_at_1,recall_at_5,recall_at_10,auc,recall_at_100_precision\n";
  for (const ModelResult& r : results) {
    nlohmann::json m = {{"model", r.path}, {"label", r.label}, {"cases", nlohmann::json::array()}};
    for (const eval::CaseMetrics& c : r.cases) {
      nlohmann::json curve = nlohmann::json::array();
      for (const eval::PrPoint& p : c.curve) curve.push_back({p.recall, p.precision, p.threshold});
      m["cases"].push_back({{"case", eval::to_string(c.kind)},
                            {"queries", c.queries},
                            {"negatives", c.negatives},
                            {"recall_at_1", c.recall_at_1},
                            {"recall_at_5", c.recall_at_5},
                            {"recall_at_10", c.recall_at_10},
                            {"auc", c.auc},
                            {"recall_at_100_precision", c.recall_at_full_precision},
                            {"pr_curve_recall_precision_threshold", curve}});
      csv += fmt::format("{},{},{},{},{:.6f},{:.6f},{:.6f},{:.6f},{:.6f}\n", r.path, eval::to_string(c.kind),
                         c.queries, c.negatives, c.recall_at_1, c.recall_at_5, c.recall_at_10, c.auc,
                         c.recall_at_full_precision);
    }
    j["models"].push_back(std::move(m));
  }
  const std::string json_path = out + "/place_eval.json";
  const std::string csv_path = out + "/place_eval.csv";
  {
    std::ofstream f(json_path);
    f << j.dump(2) << "\n";
    if (!f) return platform::make_error("{}: write failed", json_path);
  }
  {
    std::ofstream f(csv_path);
    f << csv;
    if (!f) return platform::make_error("{}: write failed", csv_path);
  }
  return {};
}

}  // namespace

void add_eval_command(CLI::App& app, int& exit_code) {
  struct Args {
    std::string db;
    std::string query;
    std::vector<std::string> models;
    std::string out = "place_eval";
    bool plot = true;
    eval::PlaceEvalOptions options;
  };
  auto args = std::make_shared<Args>();
  auto* eval_cmd = app.add_subcommand("eval", "Evaluate models on recordings with ground truth");
  eval_cmd->require_subcommand(1);
  add_eval_pose_command(*eval_cmd, exit_code);
  add_eval_loop_command(*eval_cmd, exit_code);
  add_eval_drift_command(*eval_cmd, exit_code);
  auto* cmd =
      eval_cmd->add_subcommand("place", "Place recognition: recall@K and PR curves, forward/backward/all");
  cmd->add_option("--db", args->db, "Database recording (with groundtruth.tum)")->required();
  cmd->add_option("--query", args->query, "Query recording (may be the database recording)")->required();
  cmd->add_option("--model", args->models, "Model files (netvlad, fc or fcnorm)")->required();
  cmd->add_option("--positive-radius-m", args->options.positive_radius_m,
                  "A database frame within this camera distance of the query is a positive")
      ->capture_default_str();
  cmd->add_option("--heading-tol-deg", args->options.heading_tol_deg,
                  "Positives face within this of the same (forward) or opposite (backward) direction; "
                  "90 keeps every frame in the radius")
      ->capture_default_str();
  cmd->add_option("--every", args->options.every, "Use every Nth left frame of each recording")
      ->capture_default_str();
  cmd->add_option("--out", args->out, "Output folder")->capture_default_str();
  cmd->add_flag("!--no-plot", args->plot, "Do not draw pr.png");
  cmd->callback([args, &exit_code] {
    auto log = platform::logger("eval");
    auto fail = [&](const std::string& message) {
      log->error("{}", message);
      exit_code = 1;
    };
    const eval::PlaceEvalOptions& options = args->options;
    if (options.positive_radius_m <= 0)
      return fail(fmt::format("--positive-radius-m: expected > 0, got {}", options.positive_radius_m));
    if (options.heading_tol_deg < 0 || options.heading_tol_deg > 90) {
      return fail(fmt::format("--heading-tol-deg: expected 0..90, got {}", options.heading_tol_deg));
    }
    if (options.every < 1) return fail(fmt::format("--every: expected >= 1, got {}", options.every));
    auto db = drivers::recording::Recording::open(args->db);
    if (!db) return fail(db.message());
    std::error_code ec;
    const bool same_recording = std::filesystem::equivalent(args->db, args->query, ec);
    std::optional<drivers::recording::Recording> query_storage;
    if (!same_recording) {
      auto q = drivers::recording::Recording::open(args->query);
      if (!q) return fail(q.message());
      query_storage = std::move(*q);
    }
    const drivers::recording::Recording& query = same_recording ? *db : *query_storage;
    fmt::print("{}\n", eval::describe(options, same_recording));

    auto db_samples = eval::select_samples(*db, options.every);
    if (!db_samples) return fail(db_samples.message());
    auto query_samples = eval::select_samples(query, options.every);
    if (!query_samples) return fail(query_samples.message());
    const auto relations = eval::ground_truth(*query_samples, *db_samples, same_recording, options);
    int forward_queries = 0;
    int backward_queries = 0;
    for (const auto& rel : relations) {
      forward_queries += std::find(rel.begin(), rel.end(), eval::Relation::kForward) != rel.end() ? 1 : 0;
      backward_queries += std::find(rel.begin(), rel.end(), eval::Relation::kBackward) != rel.end() ? 1 : 0;
    }
    fmt::print("database {} samples, {} queries: {} with a forward positive, {} with a backward positive\n",
               db_samples->size(), query_samples->size(), forward_queries, backward_queries);

    std::vector<ModelResult> results;
    for (const std::string& path : args->models) {
      auto model = models::ModelFile::open(path);
      if (!model) return fail(model.message());
      auto db_descriptors = eval::compute_descriptors(*model, *db, *db_samples);
      if (!db_descriptors) return fail(db_descriptors.message());
      auto query_descriptors = same_recording ? db_descriptors  // the same frames: encode them once
                                              : eval::compute_descriptors(*model, query, *query_samples);
      if (!query_descriptors) return fail(query_descriptors.message());
      results.push_back({path, std::filesystem::path(path).stem().string(),
                         eval::evaluate(*query_descriptors, *db_descriptors, relations)});
    }

    fmt::print("{:<28} {:<9} {:>7} {:>5} {:>6} {:>6} {:>6} {:>6} {:>8}\n", "model", "case", "queries", "neg",
               "R@1", "R@5", "R@10", "AUC", "R@P=1");
    for (const ModelResult& r : results) {
      for (const eval::CaseMetrics& c : r.cases) {
        fmt::print("{:<28} {:<9} {:>7} {:>5} {:>6.3f} {:>6.3f} {:>6.3f} {:>6.3f} {:>8.3f}\n", r.label,
                   eval::to_string(c.kind), c.queries, c.negatives, c.recall_at_1, c.recall_at_5,
                   c.recall_at_10, c.auc, c.recall_at_full_precision);
      }
    }
    if (auto status = write_outputs(args->out, options, same_recording, args->db, args->query,
                                    db_samples->size(), query_samples->size(), results, [&] {
                                      std::vector<std::string> words = {"retrace", "eval", "place", "--db", args->db,
                                                                        "--query", args->query};
                                      for (const auto& m : args->models) words.insert(words.end(), {"--model", m});
                                      words.insert(words.end(),
                                                   {"--positive-radius-m", fmt::format("{}", options.positive_radius_m),
                                                    "--heading-tol-deg", fmt::format("{}", options.heading_tol_deg),
                                                    "--every", std::to_string(options.every), "--out", args->out});
                                      return eval::command_line(words);
                                    }());
        !status) {
      return fail(status.message());
    }
    fmt::print("results: {0}/place_eval.json, {0}/place_eval.csv\n", args->out);
    if (args->plot) {
      const std::string command = fmt::format("'{}' '{}' '{}/place_eval.json' '{}/pr.png'", plot_python(),
                                              script_path("plot_pr.py"), args->out, args->out);
      if (std::system(command.c_str()) != 0) {
        log->warn("could not draw {}/pr.png (needs python3-matplotlib): {}", args->out, command);
      } else {
        fmt::print("PR figure: {}/pr.png\n", args->out);
      }
    }
  });
}

}  // namespace retrace::tools
