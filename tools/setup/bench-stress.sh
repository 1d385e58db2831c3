#!/usr/bin/env bash
# The stress benchmark of issue 5: full-size VGG16-NetVLAD (netvlad:vgg16) and VGG16 pose
# regressor (pose_regressor:vgg16) with random weights, quantized to int8 on a few frames, a keyframe
# on every moving frame of a 640x480, 10 fps run (the forest-run preset's camera) replayed at its
# recorded pace with a 100 ms budget (config/stress.toml). Prints and writes the latency table and
# the resident-memory report (docs/benchmarks.md, "Stress").
#   RETRACE_BIN           retrace binary (default: build/release/tools/retrace/retrace, built if missing)
#   RETRACE_STRESS_DIR    models, recording and results (default: out/stress, where
#                         config/stress.toml names the models; they are passed explicitly too)
#   RETRACE_STRESS_FRAMES stereo frames of the forest-run route to render (default: 600, one minute)
#   RETRACE_STRESS_REPEAT passes of the recording in one run (default: 1; 60 makes an hour of 600 frames)
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ -z "${RETRACE_BIN:-}" ]; then
  bash tools/setup/build.sh release retrace retrace_random_model
fi
bin=${RETRACE_BIN:-build/release/tools/retrace/retrace}
random_model_bin=$(dirname "$bin")/../../models/retrace_random_model
dir=${RETRACE_STRESS_DIR:-out/stress}
frames=${RETRACE_STRESS_FRAMES:-600}
repeat=${RETRACE_STRESS_REPEAT:-1}
run="$dir/forest-run-$frames"
mkdir -p "$dir"

if [ ! -f "$run/recording.yaml" ]; then
  rm -rf "$run"
  "$bin" --log-level warn synth --preset forest-run --seed 1 --frames "$frames" --jpeg --out "$run"
fi
# Random weights cost the same time as trained ones: the benchmark is about time and memory.
for model in place:netvlad:vgg16 pose:pose_regressor:vgg16; do
  role=${model%%:*}
  network=${model#*:}
  [ -f "$dir/$role-fp32.safetensors" ] || "$random_model_bin" --network "$network" --seed 1 --out "$dir/$role-fp32.safetensors"
  [ -f "$dir/$role-int8.safetensors" ] ||
    "$bin" --log-level warn quantize "$dir/$role-fp32.safetensors" --calib "$run" --frames 8 --out "$dir/$role-int8.safetensors"
done

"$bin" --log-level warn bench pipeline "$run" --config config/stress.toml \
  --model "$dir/place-int8.safetensors" --pose-model "$dir/pose-int8.safetensors" --repeat "$repeat" --out "$dir/bench-x$repeat" |
  tee "$dir/bench-x$repeat.txt"
