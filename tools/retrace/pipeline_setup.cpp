#include "tools/retrace/pipeline_setup.h"

#include <cstdio>
#include <map>

#include "platform/log.h"

namespace retrace::tools {
namespace {

unsigned long long u(std::uint64_t value) { return static_cast<unsigned long long>(value); }

}  // namespace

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

void print_run_summary(const pipeline::RunSummary& s, double wall_s, const TruthFunction& truth,
                       const std::vector<std::string>& truth_rules) {
  std::printf("frames: %llu (%llu unreadable, %llu without odometry)\n", u(s.frames), u(s.frame_errors),
              u(s.odometry_unavailable));
  if (s.device_gaps > 0) std::printf("camera gaps: %llu (see the \"device\" events)\n", u(s.device_gaps));
  for (const auto& c : s.rig_cameras) {
    std::printf(
        "camera %d (%s), read alongside: %llu unreadable, %llu dropped, missing from %llu keyframes\n",
        c.camera, c.name.c_str(), u(c.frame_errors), u(c.camera_dropped), u(c.keyframes_without));
  }
  std::printf("travelled distance: %.1f m\n", s.distance_m);
  std::printf("keyframes: %llu (%llu from earlier sessions in the map, %llu failed to encode)\n", u(s.keyframes),
              u(s.preloaded_keyframes), u(s.encode_errors));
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
  std::printf("loop closures (candidates above tau, after verification and neighbour confidence sharing):\n");
  if (truth) {
    for (const auto& rule : truth_rules) std::printf("  %s\n", rule.c_str());
  }
  for (const auto& [direction, count] : by_direction) {
    std::printf("  %-9s accepted %llu, rejected %llu", direction.c_str(), u(count.accepted), u(count.rejected));
    if (count.checked > 0) {
      // "agree with ground truth" is the view-overlap rule (scripts read it); the pose rule is what
      // a pose graph would get.
      std::printf(
          "; %llu of %llu accepted agree with ground truth (view-overlap rule), %llu by the pose rule "
          "(%llu with a pose); direction label right for %llu of %llu",
          u(count.accepted_true), u(count.checked), u(count.pose_ok), u(count.with_pose), u(count.label_ok),
          u(count.labelled));
    }
    std::printf("\n");
  }
  if (by_direction.empty() && s.closures_accepted + s.closures_rejected > 0) {
    // A live run keeps counts only (RunInputs::keep_records); the events have each closure.
    std::printf("  accepted %llu, rejected %llu (per direction: see the loop_closure events)\n",
                u(s.closures_accepted), u(s.closures_rejected));
  } else if (by_direction.empty()) {
    std::printf("  none\n");
  }
  std::printf("deadline misses: %llu, dropped: %llu, camera dropped: %llu, sink failures: %llu\n",
              u(s.deadline_misses), u(s.dropped), u(s.camera_dropped),
              u(s.sink_failures));
  for (const auto& line : s.queue_report) std::printf("queue %s\n", line.c_str());
  std::printf("latency per keyframe:\n%s", platform::format_table(s.latency).c_str());
  std::printf("ran for %.1f s\n", wall_s);
}

}  // namespace retrace::tools
