// `retrace eval place --db RECORDING --query RECORDING --model FILE...`: place-recognition
// evaluation (paper IV-A and its PR figure). Prints a table, writes DIR/place_eval.{json,csv} and
// draws DIR/pr.png with tools/plots/plot_pr.py.
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <memory>
#include <optional>

#include <fmt/format.h>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "drivers/camera/undistortion.h"
#include "platform/log.h"
#include "tools/eval/eval_commands.h"
#include "tools/eval/eval_output.h"
#include "tools/eval/place_eval.h"
#include "tools/mine/mining.h"
#include "tools/retrace/commands.h"
#include "tools/retrace/script_path.h"

namespace retrace::tools {

namespace {

struct ModelResult {
  std::string path;
  std::string label;
  std::vector<eval::CaseMetrics> cases;
};

struct DescriptorSets {
  std::vector<std::vector<float>> db;
  std::vector<std::vector<float>> query;
};

// What was evaluated: two recordings (db, query), or an image folder (db) and its pairs (query).
struct Inputs {
  std::string db;
  std::string query;
  bool same_recording = false;
  bool image_folder = false;
  int exclude_recent = 0;  // image folders only
};

platform::Status write_outputs(const std::string& out, const eval::PlaceEvalOptions& options, const Inputs& inputs,
                               std::size_t n_db, std::size_t n_query, const std::vector<ModelResult>& results,
                               const std::string& command) {
  const bool same_recording = inputs.same_recording;
  std::error_code ec;
  std::filesystem::create_directories(out, ec);
  if (ec) return platform::make_error("{}: cannot create folder: {}", out, ec.message());

  nlohmann::json j;
  j["command"] = command;  // `retrace report` shows it
  if (inputs.image_folder) {
    j["database"] = {{"images", inputs.db}, {"samples", n_db}};
    j["query"] = {{"images", inputs.db}, {"pairs", inputs.query}, {"samples", n_query}};
    j["options"] = {{"exclude_recent", inputs.exclude_recent}};
  } else {
    j["database"] = {{"recording", inputs.db}, {"samples", n_db}};
    j["query"] = {{"recording", inputs.query}, {"samples", n_query}};
    j["options"] = {{"positive_radius_m", options.positive_radius_m},
                    {"heading_tol_deg", options.heading_tol_deg},
                    {"every", options.every},
                    {"same_recording", same_recording},
                    {"same_recording_exclusion_s", same_recording ? options.same_recording_exclusion_s : 0.0},
                    {"query_hfov_deg", options.hfov_rad * 180.0 / M_PI}};
    j["rule"] = eval::describe_view_overlap_rule(eval::view_overlap_options(options), options.hfov_rad > 0);
  }
  j["models"] = nlohmann::json::array();
  std::string csv =
      "model,case,queries,negatives,recall_at_1,recall_at_5,recall_at_10,auc,recall_at_100_precision,chance_"
      "at_1\n";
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
                            {"chance_at_1", c.chance_at_1},
                            {"pr_curve_recall_precision_threshold", curve}});
      csv += fmt::format("{},{},{},{},{:.6f},{:.6f},{:.6f},{:.6f},{:.6f},{:.6f}\n", r.path,
                         eval::to_string(c.kind), c.queries, c.negatives, c.recall_at_1, c.recall_at_5,
                         c.recall_at_10, c.auc, c.recall_at_full_precision, c.chance_at_1);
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
    std::string images;
    std::string pairs;
    int exclude_recent = 10;
    std::vector<std::string> models;
    std::string engine = "auto";
    std::string out = "place_eval";
    bool plot = true;
    eval::PlaceEvalOptions options;
    drivers::UndistortOptions lens;
  };
  auto args = std::make_shared<Args>();
  auto* eval_cmd = app.add_subcommand("eval", "Evaluate models on recordings with ground truth");
  eval_cmd->require_subcommand(1);
  add_eval_pose_command(*eval_cmd, exit_code);
  add_eval_loop_command(*eval_cmd, exit_code);
  add_eval_drift_command(*eval_cmd, exit_code);
  auto* cmd = eval_cmd->add_subcommand(
      "place",
      "Place recognition: recall@K and PR curves, forward/backward/all; on recordings with ground truth "
      "(--db, --query) or on a folder of images with ground-truth pairs (--images, --pairs)");
  auto* db_option = cmd->add_option("--db", args->db, "Database recording (with groundtruth.tum)");
  auto* query_option = cmd->add_option("--query", args->query, "Query recording (may be the database recording)");
  auto* images_option =
      cmd->add_option("--images", args->images, "Folder of images named 1.jpg, 2.jpg, ... in sequence order");
  auto* pairs_option = cmd->add_option("--pairs", args->pairs, "CSV of ground-truth pairs: query_image,matching_image");
  db_option->needs(query_option);
  query_option->needs(db_option);
  images_option->needs(pairs_option);
  pairs_option->needs(images_option);
  db_option->excludes(images_option);
  query_option->excludes(images_option);
  cmd->add_option("--exclude-recent", args->exclude_recent,
                  "With --images: each image is a query against the earlier images except this many just before it")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  cmd->add_option("--model", args->models, "Model files (netvlad, fc, fcnorm or orb_vlad)")->required();
  cmd->add_option("--engine", args->engine, "Engine for network models (auto, reference, ...)")->capture_default_str();
  cmd->add_option("--positive-radius-m", args->options.positive_radius_m,
                  "A database frame within this camera distance of the query is a positive")
      ->capture_default_str();
  cmd->add_option("--heading-tol-deg", args->options.heading_tol_deg,
                  "Positives face within this of the same (forward) or opposite (backward) direction; "
                  "90 keeps every frame in the radius")
      ->capture_default_str();
  cmd->add_option("--every", args->options.every, "Use every Nth left frame of each recording")
      ->capture_default_str();
  cmd->add_option(
         "--undistort", args->lens.mode,
         "Fisheye recordings: 'pinhole' remaps each image to a pinhole of --undistort-hfov-deg, as the "
         "pipeline's [lens] step does; 'none' gives the models the fisheye image")
      ->capture_default_str()
      ->check(CLI::IsMember({"pinhole", "none"}));
  cmd->add_option("--undistort-hfov-deg", args->lens.hfov_deg, "The pinhole's horizontal field of view")
      ->capture_default_str()
      ->check(CLI::Range(drivers::kMinPinholeHfovDeg, drivers::kMaxPinholeHfovDeg));
  cmd->add_option("--out", args->out, "Output folder")->capture_default_str();
  cmd->add_flag("!--no-plot", args->plot, "Do not draw pr.png");
  cmd->callback([args, &exit_code] {
    auto log = platform::logger("eval");
    auto fail = [&](const std::string& message) {
      log->error("{}", message);
      exit_code = 1;
    };
    const eval::PlaceEvalOptions& options = args->options;
    if (args->db.empty() && args->images.empty()) return fail("give --db and --query, or --images and --pairs");
    if (options.positive_radius_m <= 0)
      return fail(fmt::format("--positive-radius-m: expected > 0, got {}", options.positive_radius_m));
    if (options.heading_tol_deg < 0 || options.heading_tol_deg > 90) {
      return fail(fmt::format("--heading-tol-deg: expected 0..90, got {}", options.heading_tol_deg));
    }
    if (options.every < 1) return fail(fmt::format("--every: expected >= 1, got {}", options.every));

    // Each mode yields the relations and a way to describe its database and query images.
    std::vector<std::vector<eval::Relation>> relations;
    std::function<platform::Result<DescriptorSets>(eval::PlaceDescriber&)> describe_all;
    std::size_t n_db = 0;
    std::size_t n_query = 0;
    bool same_images = true;
    std::vector<std::string> command = {"retrace", "eval", "place"};
    std::optional<drivers::recording::Recording> db_recording;
    std::optional<drivers::recording::Recording> query_recording;
    std::vector<eval::EvalSample> db_samples;
    std::vector<eval::EvalSample> query_samples;
    std::optional<drivers::Undistorter> db_undistorter, query_undistorter;
    std::optional<eval::ImageSet> image_set;
    if (!args->images.empty()) {
      auto set = eval::load_image_set(args->images, args->pairs);
      if (!set) return fail(set.message());
      image_set = std::move(*set);
      relations = eval::image_set_ground_truth(*image_set, args->exclude_recent);
      n_db = n_query = image_set->files.size();
      std::size_t excluded_pairs = 0;
      for (const auto& [q, d] : image_set->pairs) excluded_pairs += relations[q][d] == eval::Relation::kExcluded ? 1 : 0;
      fmt::print("{} images, {} ground-truth pairs; each image a query against the earlier ones except the {} "
                 "just before{}\n",
                 n_db, image_set->pairs.size(), args->exclude_recent,
                 excluded_pairs > 0 ? fmt::format(" ({} pairs fall in that window and are not scored)", excluded_pairs)
                                    : std::string());
      describe_all = [&](eval::PlaceDescriber& describer) -> platform::Result<DescriptorSets> {
        DescriptorSets sets;
        for (const std::string& file : image_set->files) {
          const std::string path = image_set->directory + "/" + file;
          cv::Mat image = cv::imread(path, cv::IMREAD_COLOR);
          if (image.empty()) return platform::make_error("{}: cannot read the image", path);
          auto d = describer.describe(image);
          if (!d) return platform::make_error("{}: {}", path, d.message());
          sets.db.push_back(std::move(*d));
        }
        sets.query = sets.db;
        return sets;
      };
      command.insert(command.end(), {"--images", args->images, "--pairs", args->pairs, "--exclude-recent",
                                     std::to_string(args->exclude_recent)});
    } else {
      auto db = drivers::recording::Recording::open(args->db);
      if (!db) return fail(db.message());
      db_recording = std::move(*db);
      std::error_code ec;
      same_images = std::filesystem::equivalent(args->db, args->query, ec);
      if (!same_images) {
        auto q = drivers::recording::Recording::open(args->query);
        if (!q) return fail(q.message());
        query_recording = std::move(*q);
      }
      const drivers::recording::Recording& query = same_images ? *db_recording : *query_recording;
      // The samples are left-camera views (tools/mine's collect_samples()): the backward window of
      // the view-overlap rule lies in that camera's field of view.
      const auto& info = query.info();
      const int left = info.stereo.empty() ? -1 : query.camera_index(info.stereo[0].left);
      if (left < 0)
        return fail(fmt::format("{}/recording.yaml: field 'stereo': expected a stereo pair", args->query));
      args->options.hfov_rad = drivers::horizontal_fov_rad(info.cameras[static_cast<std::size_t>(left)]);
      fmt::print("{}\n", eval::describe(options, same_images));
      auto dbs = eval::select_samples(*db_recording, options.every);
      if (!dbs) return fail(dbs.message());
      auto qs = eval::select_samples(query, options.every);
      if (!qs) return fail(qs.message());
      db_samples = std::move(*dbs);
      query_samples = std::move(*qs);
      // The models see what the pipeline would give them: a fisheye left camera through [lens].
      auto undistorter_of = [&](const drivers::recording::Recording& r)
          -> platform::Result<std::optional<drivers::Undistorter>> {
        const auto& cameras = r.info().cameras;
        const int index = r.info().stereo.empty() ? -1 : r.camera_index(r.info().stereo[0].left);
        if (index < 0 || !drivers::is_fisheye(cameras[static_cast<std::size_t>(index)]) ||
            args->lens.mode == "none") {
          return std::optional<drivers::Undistorter>{};
        }
        auto u = drivers::Undistorter::create(cameras[static_cast<std::size_t>(index)], args->lens);
        if (!u) return u.error();
        fmt::print("{}: fisheye camera '{}' undistorted to a {:.0f}-degree pinhole (--undistort)\n",
                   r.directory(), u->pinhole().name, args->lens.hfov_deg);
        return std::optional<drivers::Undistorter>(std::move(*u));
      };
      auto db_lens = undistorter_of(*db_recording);
      if (!db_lens) return fail(db_lens.message());
      db_undistorter = std::move(*db_lens);
      if (!same_images) {
        auto query_lens = undistorter_of(*query_recording);
        if (!query_lens) return fail(query_lens.message());
        query_undistorter = std::move(*query_lens);
      }
      relations = eval::ground_truth(query_samples, db_samples, same_images, options);
      n_db = db_samples.size();
      n_query = query_samples.size();
      int forward_queries = 0;
      int backward_queries = 0;
      for (const auto& rel : relations) {
        forward_queries += std::find(rel.begin(), rel.end(), eval::Relation::kForward) != rel.end() ? 1 : 0;
        backward_queries += std::find(rel.begin(), rel.end(), eval::Relation::kBackward) != rel.end() ? 1 : 0;
      }
      fmt::print("database {} samples, {} queries: {} with a forward positive, {} with a backward positive\n", n_db,
                 n_query, forward_queries, backward_queries);
      describe_all = [&](eval::PlaceDescriber& describer) -> platform::Result<DescriptorSets> {
        DescriptorSets sets;
        auto d = eval::compute_descriptors(describer, *db_recording, db_samples,
                                           db_undistorter ? &*db_undistorter : nullptr);
        if (!d) return d.error();
        sets.db = std::move(*d);
        if (same_images) {
          sets.query = sets.db;  // the same frames: encode them once
        } else {
          auto q = eval::compute_descriptors(describer, *query_recording, query_samples,
                                             query_undistorter ? &*query_undistorter : nullptr);
          if (!q) return q.error();
          sets.query = std::move(*q);
        }
        return sets;
      };
      command.insert(command.end(), {"--db", args->db, "--query", args->query, "--positive-radius-m",
                                     fmt::format("{}", options.positive_radius_m), "--heading-tol-deg",
                                     fmt::format("{}", options.heading_tol_deg), "--every",
                                     std::to_string(options.every)});
      if (db_undistorter || query_undistorter) {
        command.insert(command.end(), {"--undistort", args->lens.mode, "--undistort-hfov-deg",
                                       fmt::format("{}", args->lens.hfov_deg)});
      } else if (args->lens.mode == "none") {
        command.insert(command.end(), {"--undistort", "none"});
      }
    }

    std::vector<ModelResult> results;
    for (const std::string& path : args->models) {
      auto describer = eval::PlaceDescriber::open(path, args->engine);
      if (!describer) return fail(describer.message());
      auto sets = describe_all(*describer);
      if (!sets) return fail(sets.message());
      results.push_back({path, std::filesystem::path(path).stem().string(),
                         eval::evaluate(sets->query, sets->db, relations)});
    }

    fmt::print("{:<28} {:<9} {:>7} {:>5} {:>6} {:>6} {:>6} {:>6} {:>8} {:>8}\n", "model", "case", "queries",
               "neg", "R@1", "R@5", "R@10", "AUC", "R@P=1", "chance@1");
    for (const ModelResult& r : results) {
      for (const eval::CaseMetrics& c : r.cases) {
        fmt::print("{:<28} {:<9} {:>7} {:>5} {:>6.3f} {:>6.3f} {:>6.3f} {:>6.3f} {:>8.3f} {:>8.3f}\n",
                   r.label, eval::to_string(c.kind), c.queries, c.negatives, c.recall_at_1, c.recall_at_5,
                   c.recall_at_10, c.auc, c.recall_at_full_precision, c.chance_at_1);
      }
    }
    for (const auto& m : args->models) command.insert(command.end(), {"--model", m});
    if (args->engine != "auto") command.insert(command.end(), {"--engine", args->engine});
    command.insert(command.end(), {"--out", args->out});
    const Inputs inputs = image_set ? Inputs{args->images, args->pairs, false, true, args->exclude_recent}
                                    : Inputs{args->db, args->query, same_images, false, 0};
    if (auto status = write_outputs(args->out, options, inputs, n_db, n_query, results, eval::command_line(command));
        !status) {
      return fail(status.message());
    }
    fmt::print("results: {0}/place_eval.json, {0}/place_eval.csv\n", args->out);
    if (args->plot) {
      const std::string plot = fmt::format("'{}' '{}' '{}/place_eval.json' '{}/pr.png'", plot_python(),
                                           script_path("plot_pr.py"), args->out, args->out);
      if (std::system(plot.c_str()) != 0) {
        log->warn("could not draw {}/pr.png (needs python3-matplotlib): {}", args->out, plot);
      } else {
        fmt::print("PR figure: {}/pr.png\n", args->out);
      }
    }
  });
}

}  // namespace retrace::tools
