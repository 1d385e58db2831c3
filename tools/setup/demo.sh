#!/usr/bin/env bash
# Quick start, command 1: installs what Retrace needs, builds it, and runs the main job on the
# built-in default: a synthetic forest run with out-and-back passes (made once, then reused),
# replayed through the replay devices, printing a summary.
#   RETRACE_DEMO_DIR   where the generated run is kept (default: out/demo)
#   RETRACE_DEMO_SEED  world seed (default: 1)
set -euo pipefail
cd "$(dirname "$0")/../.."
bash tools/setup/install-deps.sh
bash tools/setup/build.sh release retrace

bin=build/release/tools/retrace/retrace
run_dir="${RETRACE_DEMO_DIR:-out/demo}"
seed="${RETRACE_DEMO_SEED:-1}"
if [ ! -f "$run_dir/recording.yaml" ]; then
  echo "demo: generating a synthetic forest run in $run_dir (seed $seed)"
  rm -rf "$run_dir"
  "$bin" synth --preset forest-small --seed "$seed" --out "$run_dir"
else
  echo "demo: reusing $run_dir (delete it to generate a new one)"
fi
"$bin" replay "$run_dir" --fast
