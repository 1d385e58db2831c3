#!/usr/bin/env bash
# Reproduces the tables of docs/results.md from the shipped models and the baselines that
# tools/setup/train-shipped-models.sh leaves in out/train/baselines/:
#   - held-out run: config/worlds/forest-small-twice.toml, seed 2 (out, back and out again: forward
#     and backward revisits; no training or test run uses the seed);
#   - place recognition (retrace eval place) for the shipped place model, VGG-FC, VGG-FCnorm,
#     ORB-VLAD and the shipped network with random weights, on that run and on the real RTAB-Map
#     images (tests/data/rtabmap_loop_samples);
#   - pose errors (retrace eval pose) on pairs mined from the held-out run;
#   - the pipeline on it (retrace replay --fast) scored by retrace eval loop.
# Writes out/results/. RETRACE_BIN=path/to/retrace uses an existing build.
set -euo pipefail
cd "$(dirname "$0")/../.."
source tools/setup/retrace-bin.sh
out=out/results
run=out/fst-2
base=out/train/baselines
mkdir -p "$out"
[ -f "$run/recording.yaml" ] || "$bin" --log-level warn synth --world config/worlds/forest-small-twice.toml --seed 2 --out "$run"
[ -f "$out/random-place.safetensors" ] || "$random_model_bin" --network "netvlad:vgg16-w1/8@112" --seed 1 --out "$out/random-place.safetensors"
models=(models/shipped/place.safetensors "$base/vgg-fc.safetensors" "$base/vgg-fcnorm.safetensors" "$base/orb-vlad.safetensors" "$out/random-place.safetensors")

"$bin" --log-level warn eval place --db "$run" --query "$run" --every 2 --model "${models[@]}" --out "$out/place-fst2" | tee "$out/place-fst2.txt"
"$bin" --log-level warn eval place --images tests/data/rtabmap_loop_samples/images --pairs tests/data/rtabmap_loop_samples/gt_loop_pairs.csv \
  --model "${models[@]}" --out "$out/place-rtabmap" | tee "$out/place-rtabmap.txt"

[ -f "$out/mined-fst2/manifest.json" ] || "$bin" --log-level warn mine "$run" --config config/mine-forest-small.toml --out "$out/mined-fst2" --no-plot
"$bin" --log-level warn eval pose --model models/shipped/pose.safetensors --dataset "$out/mined-fst2" --out "$out/pose-fst2" | tee "$out/pose-fst2.txt"

"$bin" --log-level warn replay "$run" --config config/replay.toml --fast --events "$out/replay-fst2.events.jsonl" | tee "$out/replay-fst2.txt"
"$bin" --log-level warn eval loop "$out/replay-fst2.events.jsonl" "$run" --out "$out/loop-fst2" | tee "$out/loop-fst2.txt"
