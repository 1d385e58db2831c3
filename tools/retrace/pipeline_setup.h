// What `retrace replay` and `retrace run` share around the pipeline: the config file with the
// flags that override it, creating the pipeline (logging every option and the engines, as the
// conventions ask), and the summary printed at the end. Keeping one copy means a replay on the
// bench runs exactly what the vehicle runs.
#pragma once

#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>

#include "pipeline/pipeline.h"
#include "platform/result.h"

namespace retrace::tools {

struct PipelineFlags {
  std::string config;
  std::string model;
  std::string pose_model;
  std::string engine;
  std::string events;
  std::string map;
  std::string trace;
};

// --model, --pose-model, --engine (when `models`), --events, --map and --trace on a subcommand.
void add_pipeline_flags(CLI::App& command, PipelineFlags& flags, bool models);

// The config (when given) with the flags applied; `session_name` fills an unset one.
platform::Result<pipeline::PipelineOptions> pipeline_options(const PipelineFlags& flags,
                                                             const std::string& session_name);

// Creates the pipeline and logs its options and engines under `logger`.
platform::Result<std::unique_ptr<pipeline::Pipeline>> create_pipeline(const pipeline::PipelineOptions& options,
                                                                       const std::string& logger);

// A loop closure against ground truth (replay of a recording that has it), by the rules of
// tools/eval/closure_truth.h.
struct TruthCheck {
  bool known = false;
  bool agrees = false;              // the view-overlap rule: the right place, in the labelled direction
  bool has_pose = false;            // the closure carries a relative_pose
  bool pose_ok = false;             // the pose rule: that pose is right within its tolerance
  bool direction_labelled = false;  // labelled same or opposite
  bool direction_label_ok = false;  // ... as ground truth has it
};
using TruthFunction = std::function<TruthCheck(const pipeline::LoopClosureEvent&)>;

// Frames, distance, keyframes, loop closures per direction (checked against ground truth when
// `truth` is set; `truth_rules` are printed above them, one a line, to say what "agree" means),
// misses and drops, queues, the latency table: the text `retrace replay` and `retrace run` print at
// the end (scripts read its lines).
std::string format_run_summary(const pipeline::RunSummary& summary, double wall_s,
                               const TruthFunction& truth = {},
                               const std::vector<std::string>& truth_rules = {});
// format_run_summary() on stdout.
void print_run_summary(const pipeline::RunSummary& summary, double wall_s, const TruthFunction& truth = {},
                       const std::vector<std::string>& truth_rules = {});

// The exit status of a run that ended: 0, or kExitLost (3) when a writer lost anything it should
// have kept (RunSummary::lost_anything; docs/deployment.md, "A full or failing disk"), said on stderr
// by `command`.
inline constexpr int kExitLost = 3;
int lost_exit_code(const pipeline::RunSummary& summary, std::string_view command);

}  // namespace retrace::tools
