// What `retrace replay` and `retrace run` share around the pipeline: the config file with the
// flags that override it, creating the pipeline (logging every option and the engines, as the
// conventions ask), and the summary printed at the end. Keeping one copy means a replay on the
// bench runs exactly what the vehicle runs.
#pragma once

#include <functional>
#include <memory>
#include <optional>
#include <string>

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

// Whether a loop closure agrees with ground truth (replay of a recording that has it).
struct TruthCheck {
  bool known = false;
  bool agrees = false;
};
using TruthFunction = std::function<TruthCheck(const pipeline::LoopClosureEvent&)>;

// Frames, distance, keyframes, loop closures per direction (checked against ground truth when
// `truth` is set), misses and drops, queues, the latency table.
void print_run_summary(const pipeline::RunSummary& summary, double wall_s, const TruthFunction& truth = {});

}  // namespace retrace::tools
