#!/usr/bin/env bash
# Quick start, command 1: installs what Retrace needs, builds it, and runs the main job on the
# built-in default: a synthetic forest run driven out, back and out again (made once, then reused),
# replayed through the live pipeline (replay camera and CAN devices, keyframes by odometry, the
# bundled place and pose models, neighbour confidence sharing) as fast as possible. Prints the loop
# closures found per direction, checked against ground truth, and the latency table; writes the
# events and a picture of the trajectory with accepted and rejected loop closures.
#   RETRACE_DEMO_DIR   where the generated run is kept (default: out/demo)
#   RETRACE_DEMO_WORLD world file (default: config/worlds/forest-small-twice.toml: forest-small's
#                      road driven three times, so it has same- and opposite-direction revisits)
#   RETRACE_DEMO_SEED  world seed (default: 1; the bundled models were trained on forest-small
#                      seeds 101-105 and forest-run seed 201)
set -euo pipefail
cd "$(dirname "$0")/../.."
bash tools/setup/install-deps.sh
bash tools/setup/build.sh release retrace

bin=build/release/tools/retrace/retrace
run_dir="${RETRACE_DEMO_DIR:-out/demo}"
seed="${RETRACE_DEMO_SEED:-1}"
world="${RETRACE_DEMO_WORLD:-config/worlds/forest-small-twice.toml}"
if [ ! -f "$run_dir/recording.yaml" ]; then
  echo "demo: generating a synthetic forest run in $run_dir ($world, seed $seed)"
  rm -rf "$run_dir"
  "$bin" --log-level warn synth --world "$world" --seed "$seed" --out "$run_dir"
else
  echo "demo: reusing $run_dir (delete it to generate a new one)"
fi
rm -f "$run_dir.events.jsonl"
"$bin" replay "$run_dir" --config config/replay.toml --fast \
  --events "$run_dir.events.jsonl" --trace "$run_dir.trace.json"
# Scores the events against ground truth (precision and recall per direction by the pose rule and
# the view-overlap rule, docs/evaluation.md) and draws the trajectory with the loop closures.
"$bin" --log-level warn eval loop "$run_dir.events.jsonl" "$run_dir" --out "$run_dir.loop"
echo "demo: events in $run_dir.events.jsonl, trace in $run_dir.trace.json (open in ui.perfetto.dev),"
echo "      loop-closure outcomes and the trajectory picture in $run_dir.loop/ (loop.png)"
