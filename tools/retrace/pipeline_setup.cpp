#include "tools/retrace/pipeline_setup.h"

#include <cstdio>
#include <iterator>
#include <map>

#include <fmt/format.h>

#include "platform/log.h"

namespace retrace::tools {
void add_pipeline_flags(CLI::App& command, PipelineFlags& flags, bool models) {
  command.add_option("--config", flags.config, "Pipeline config (TOML, docs/configuration.md)");
  if (models) {
    command.add_option("--model", flags.model, "Place-recognition model file (overrides [models] place)");
    command.add_option("--pose-model", flags.pose_model, "Pose regressor model file (overrides [models] pose)");
    command.add_option("--engine", flags.engine, "Inference engine kind (overrides [models] engine)");
  }
  command.add_option("--events", flags.events, "Append events as JSON lines to this file (overrides [events] file)");
  command.add_option("--map", flags.map, "SQLite map file: relocalise against earlier sessions, store this one");
  command.add_option("--trace", flags.trace, "Write a Chrome trace-event JSON file (opens in Perfetto)");
}

platform::Result<pipeline::PipelineOptions> pipeline_options(const PipelineFlags& flags,
                                                             const std::string& session_name) {
  pipeline::PipelineOptions options;
  if (!flags.config.empty()) {
    auto loaded = pipeline::load_pipeline_config(flags.config);
    if (!loaded) return loaded.error();
    options = std::move(*loaded);
  }
  // Flags override the config file.
  if (!flags.model.empty()) options.models.place = flags.model;
  if (!flags.pose_model.empty()) options.models.pose = flags.pose_model;
  if (!flags.engine.empty()) options.models.engine.kind = flags.engine;
  if (!flags.events.empty()) options.events.file = flags.events;
  if (!flags.map.empty()) options.map = flags.map;
  if (options.session_name.empty()) options.session_name = session_name;
  return options;
}

platform::Result<std::unique_ptr<pipeline::Pipeline>> create_pipeline(const pipeline::PipelineOptions& options,
                                                                       const std::string& logger) {
  auto log = platform::logger(logger);
  log->info("{}", pipeline::describe(options));
  auto created = pipeline::Pipeline::create(options);
  if (!created) return created.error();
  log->info("engines: {}", (*created)->describe_engines());
  return created;
}

std::string format_run_summary(const pipeline::RunSummary& s, double wall_s, const TruthFunction& truth,
                               const std::vector<std::string>& truth_rules) {
  std::string out;
  auto line = std::back_inserter(out);
  fmt::format_to(line, "frames: {} ({} unreadable, {} without odometry)\n", s.frames, s.frame_errors,
                 s.odometry_unavailable);
  if (s.device_gaps > 0) fmt::format_to(line, "camera gaps: {} (see the \"device\" events)\n", s.device_gaps);
  for (const auto& c : s.rig_cameras) {
    fmt::format_to(line,
                   "camera {} ({}), read alongside: {} unreadable, {} dropped, missing from {} keyframes\n",
                   c.camera, c.name, c.frame_errors, c.camera_dropped, c.keyframes_without);
  }
  fmt::format_to(line, "travelled distance: {:.1f} m\n", s.distance_m);
  if (!s.engines.empty()) fmt::format_to(line, "engines: {}\n", s.engines);
  fmt::format_to(line, "keyframes: {} ({} from earlier sessions in the map, {} failed to encode)\n",
                 s.keyframes, s.preloaded_keyframes, s.encode_errors);
  struct Count {
    std::uint64_t accepted = 0, rejected = 0, accepted_true = 0, checked = 0;
    std::uint64_t with_pose = 0, pose_ok = 0, labelled = 0, label_ok = 0;  // of the checked accepted ones
  };
  std::map<std::string, Count> by_direction;
  for (const auto& c : s.closures) {
    auto& count = by_direction[std::string(pipeline::to_string(c.direction))];
    (c.accepted ? count.accepted : count.rejected)++;
    const auto check = truth ? truth(c) : TruthCheck{};
    if (c.accepted && check.known) {
      ++count.checked;
      if (check.agrees) ++count.accepted_true;
      if (check.has_pose) ++count.with_pose;
      if (check.pose_ok) ++count.pose_ok;
      if (check.direction_labelled) ++count.labelled;
      if (check.direction_label_ok) ++count.label_ok;
    }
  }
  out += "loop closures (candidates above tau, after verification and neighbour confidence sharing):\n";
  if (truth) {
    for (const auto& rule : truth_rules) fmt::format_to(line, "  {}\n", rule);
  }
  for (const auto& [direction, count] : by_direction) {
    fmt::format_to(line, "  {:<9} accepted {}, rejected {}", direction, count.accepted, count.rejected);
    if (count.checked > 0) {
      // "agree with ground truth" is the view-overlap rule (scripts read it); the pose rule is what
      // a pose graph would get.
      fmt::format_to(line,
                     "; {} of {} accepted agree with ground truth (view-overlap rule), {} by the pose rule "
                     "({} with a pose); direction label right for {} of {}",
                     count.accepted_true, count.checked, count.pose_ok, count.with_pose, count.label_ok,
                     count.labelled);
    }
    out += "\n";
  }
  if (by_direction.empty() && s.closures_accepted + s.closures_rejected > 0) {
    // A live run keeps counts only (RunInputs::keep_records); the events have each closure.
    fmt::format_to(line, "  accepted {}, rejected {} (per direction: see the loop_closure events)\n",
                   s.closures_accepted, s.closures_rejected);
  } else if (by_direction.empty()) {
    out += "  none\n";
  }
  fmt::format_to(line, "deadline misses: {}, dropped: {}, camera dropped: {}, sink failures: {}\n",
                 s.deadline_misses, s.dropped, s.camera_dropped, s.sink_failures);
  if (s.map_failures > 0 || s.events_written_late > 0 || s.lost_anything()) {
    fmt::format_to(line,
                   "writes that failed: map {} failed writes, {} items written late, {} LOST; events file {} "
                   "lines written late, {} LOST\n",
                   s.map_failures, s.map_written_late, s.map_lost, s.events_written_late, s.events_lost);
  }
  for (const auto& q : s.queues) {
    fmt::format_to(line, "queue {}: capacity {}, policy {}, high water {}, dropped {}\n", q.name, q.capacity,
                   platform::to_string(q.policy), q.high_water, q.dropped);
  }
  fmt::format_to(line, "latency per keyframe:\n{}", platform::format_table(s.latency));
  fmt::format_to(line, "ran for {:.1f} s\n", wall_s);
  return out;
}

int lost_exit_code(const pipeline::RunSummary& s, std::string_view command) {
  if (!s.lost_anything()) return 0;
  std::fflush(stdout);  // the summary first, then why the status is not 0
  fmt::print(stderr, "{}: the run went on, but {} map items and {} event lines were lost (exit status {})\n",
             command, s.map_lost, s.events_lost, kExitLost);
  return kExitLost;
}

void print_run_summary(const pipeline::RunSummary& summary, double wall_s, const TruthFunction& truth,
                       const std::vector<std::string>& truth_rules) {
  fmt::print("{}", format_run_summary(summary, wall_s, truth, truth_rules));
}

}  // namespace retrace::tools
