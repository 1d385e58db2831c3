// `retrace eval pose --model FILE... --dataset DIR...`: relative-pose errors of pose regressors on
// mined pairs, per sequence and direction, as the paper's Tables 1-2 (docs/evaluation.md). Prints
// the tables, writes DIR/pose_eval.{json,csv} and draws DIR/pose_errors.png.
#include <filesystem>
#include <memory>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "pipeline/pipeline_config.h"
#include "platform/log.h"
#include "tools/eval/eval_commands.h"
#include "tools/eval/eval_output.h"
#include "tools/eval/pose_eval.h"

namespace retrace::tools {

void add_eval_pose_command(CLI::App& eval_app, int& exit_code) {
  struct Args {
    std::vector<std::string> models;
    std::vector<std::string> datasets;
    int every = 1;
    models::EngineOptions engine;
    std::string out = "pose_eval";
    bool plot = true;
    bool ground = false;
    std::string config;
  };
  auto args = std::make_shared<Args>();
  auto* cmd = eval_app.add_subcommand(
      "pose", "Pose regression: translation and rotation errors per sequence and direction (paper Tables 1-2)");
  cmd->add_option("--model", args->models, "Pose-regressor model files")->required();
  cmd->add_option("--dataset", args->datasets, "Datasets written by `retrace mine` (pairs.csv: ground truth)")
      ->required();
  cmd->add_option("--every", args->every, "Use every Nth pair of each dataset")->capture_default_str();
  cmd->add_option("--engine", args->engine.kind, "Inference engine kind")->capture_default_str();
  cmd->add_option("--threads", args->engine.threads, "Engine threads (0: all cores)")->capture_default_str();
  cmd->add_option("--out", args->out, "Output folder")->capture_default_str();
  cmd->add_flag("!--no-plot", args->plot, "Do not draw pose_errors.png");
  cmd->add_flag(
      "--ground", args->ground,
      "Score opposite-view pairs as the pipeline publishes them: the road-surface check's pose where it "
      "verifies the pair, the regressor's elsewhere (docs/verification.md)");
  cmd->add_option(
      "--config", args->config,
      "Pipeline config whose [verification.ground] table sets the road-surface check (default: built-in)");
  cmd->callback([args, &exit_code] {
    auto log = platform::logger("eval");
    auto fail = [&](const std::string& message) {
      log->error("{}", message);
      exit_code = 1;
    };
    if (args->every < 1) return fail(fmt::format("--every: expected >= 1, got {}", args->every));
    std::vector<train::Dataset> datasets;
    for (const std::string& dir : args->datasets) {
      auto dataset = train::read_dataset(dir);
      if (!dataset) return fail(dataset.message());
      datasets.push_back(std::move(*dataset));
    }
    pipeline::GroundCheckOptions ground_options;
    if (!args->config.empty()) {
      auto config = pipeline::load_pipeline_config(args->config);
      if (!config) return fail(config.message());
      ground_options = config->verification.ground;
    }
    ground_options.enabled = args->ground;  // --ground decides, whatever the config's `enabled`
    const pipeline::GroundCheckOptions* ground = args->ground ? &ground_options : nullptr;
    if (ground != nullptr) fmt::print("eval pose: {}\n", pipeline::describe(ground_options));
    auto index = eval::index_sequences(datasets, ground);
    if (!index) return fail(index.message());
    const auto& sequences = index->sequences;
    fmt::print(
        "eval pose: every {}th pair; translation error = |t_pred - t_true| (m), rotation error = angle between "
        "q_pred and q_true (deg); Combined pools every pair of every sequence\n",
        args->every);

    std::vector<std::string> labels;
    nlohmann::json j;
    std::string csv =
        "model,sequence,case,samples,extent_x_m,extent_y_m,mean_translation_m,median_translation_m,"
        "mean_rotation_deg,median_rotation_deg\n";
    std::vector<std::vector<eval::PoseTableRow>> tables;
    for (const std::string& path : args->models) {
      auto model = models::ModelFile::open(path);
      if (!model) return fail(model.message());
      std::vector<eval::PairError> errors;
      for (std::size_t d = 0; d < datasets.size(); ++d) {
        auto e = eval::evaluate_pairs(*model, args->engine, datasets[d], index->dataset_to_sequence[d],
                                      args->every, index->sequences, ground);
        if (!e) return fail(e.message());
        errors.insert(errors.end(), e->begin(), e->end());
      }
      const std::string label = std::filesystem::path(path).stem().string();
      labels.push_back(label);
      if (ground != nullptr) {
        // How often the check carried a backward pair, and how good each source's poses are.
        std::vector<eval::PoseError> by_ground;
        std::vector<eval::PoseError> by_regressor;
        for (const auto& e : errors) {
          if (e.backward) (e.ground ? by_ground : by_regressor).push_back(e.error);
        }
        const auto g = eval::error_stats(by_ground);
        const auto r = eval::error_stats(by_regressor);
        fmt::print(
            "{}: road-surface check verified {} of {} backward pairs: {:.2f}m, {:.2f}° ({:.2f}m, {:.2f}°); "
            "the "
            "regressor's {}: {:.2f}m, {:.2f}° ({:.2f}m, {:.2f}°)\n",
            label, g.samples, g.samples + r.samples, g.mean_translation_m, g.mean_rotation_deg,
            g.median_translation_m, g.median_rotation_deg, r.samples, r.mean_translation_m,
            r.mean_rotation_deg, r.median_translation_m, r.median_rotation_deg);
      }
      tables.push_back(eval::pose_table(errors, sequences.size()));
      nlohmann::json m = {{"model", path}, {"label", label}, {"rows", nlohmann::json::array()}};
      for (const eval::PoseTableRow& r : tables.back()) {
        const std::string name = r.sequence < 0 ? "Combined" : sequences[static_cast<std::size_t>(r.sequence)].name;
        const auto& s = r.stats;
        m["rows"].push_back({{"sequence", name},
                             {"case", r.case_name},
                             {"samples", s.samples},
                             {"mean_translation_m", s.mean_translation_m},
                             {"median_translation_m", s.median_translation_m},
                             {"mean_rotation_deg", s.mean_rotation_deg},
                             {"median_rotation_deg", s.median_rotation_deg}});
        double ex = 0;
        double ey = 0;
        if (r.sequence >= 0) {
          ex = sequences[static_cast<std::size_t>(r.sequence)].extent_x_m;
          ey = sequences[static_cast<std::size_t>(r.sequence)].extent_y_m;
        }
        csv += fmt::format("{},{},{},{},{:.1f},{:.1f},{:.6f},{:.6f},{:.6f},{:.6f}\n", label, name, r.case_name,
                           s.samples, ex, ey, s.mean_translation_m, s.median_translation_m, s.mean_rotation_deg,
                           s.median_rotation_deg);
      }
      // Every pair's errors, for the distribution figure: [sequence, backward, translation_m, rotation_deg].
      m["pair_errors"] = nlohmann::json::array();
      for (const auto& e : errors) {
        m["pair_errors"].push_back(
            {e.sequence, e.backward, e.error.translation_m, e.error.rotation_deg, e.ground});
      }
      j["models"].push_back(std::move(m));
    }

    // The paper's layout: one row per sequence and Combined; test samples, spatial extent, then
    // "mean m, mean deg (median m, median deg)" per model. One table per case.
    for (std::size_t c = 0; c < 3; ++c) {
      fmt::print("\n{} pairs:\n{:<24} {:>8} {:>16}", tables.front()[c].case_name, "sequence", "samples", "extent (m)");
      for (const auto& label : labels) fmt::print("  {:>36}", label);
      fmt::print("\n");
      for (std::size_t r = c; r < tables.front().size(); r += 3) {
        const auto& row = tables.front()[r];
        const bool combined = row.sequence < 0;
        const auto* seq = combined ? nullptr : &sequences[static_cast<std::size_t>(row.sequence)];
        fmt::print("{:<24} {:>8} {:>16}", combined ? "Combined" : seq->name, row.stats.samples,
                   combined ? std::string("-") : fmt::format("{:.0f} x {:.0f}", seq->extent_x_m, seq->extent_y_m));
        for (const auto& table : tables) {
          const auto& s = table[r].stats;
          fmt::print("  {:>36}", fmt::format("{:.2f}m, {:.2f}° ({:.2f}m, {:.2f}°)", s.mean_translation_m,
                                             s.mean_rotation_deg, s.median_translation_m, s.median_rotation_deg));
        }
        fmt::print("\n");
      }
    }
    fmt::print("(mean, with the median in brackets)\n");

    j["command"] = [&] {
      std::vector<std::string> words = {"retrace", "eval", "pose"};
      for (const auto& m : args->models) words.insert(words.end(), {"--model", m});
      for (const auto& d : args->datasets) words.insert(words.end(), {"--dataset", d});
      words.insert(words.end(), {"--every", std::to_string(args->every), "--engine", args->engine.kind, "--threads",
                                 std::to_string(args->engine.threads), "--out", args->out});
      return eval::command_line(words);
    }();
    j["options"] = {{"every", args->every}, {"engine", args->engine.kind}};
    j["datasets"] = args->datasets;
    j["sequences"] = nlohmann::json::array();
    for (const auto& s : sequences) {
      j["sequences"].push_back({{"name", s.name}, {"recording", s.recording}, {"extent_m", {s.extent_x_m, s.extent_y_m}}});
    }
    for (auto status : {eval::make_output_folder(args->out), eval::write_json_file(args->out + "/pose_eval.json", j),
                        eval::write_text_file(args->out + "/pose_eval.csv", csv)}) {
      if (!status) return fail(status.message());
    }
    fmt::print("results: {0}/pose_eval.json, {0}/pose_eval.csv\n", args->out);
    if (args->plot &&
        eval::draw_plot("plot_pose_errors.py", {args->out + "/pose_eval.json", args->out + "/pose_errors.png"})) {
      fmt::print("error distributions: {}/pose_errors.png\n", args->out);
    }
  });
}

}  // namespace retrace::tools
