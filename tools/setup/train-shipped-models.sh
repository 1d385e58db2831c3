#!/usr/bin/env bash
# Reproduces the models shipped in models/shipped/ (the demo's bundled models):
#   1. six synthetic forest-small runs, world seeds 101-106 (no test or demo uses these seeds:
#      tests use 7, the demo 1, the held-out evaluation 2 and 3);
#   2. `retrace mine` on 101-105 (training) and 106 (validation);
#   3. `retrace train place` and `retrace train pose` on the CPU variant of the paper's networks.
# Takes about half an hour on 2 cores. Writes into out/train/ and models/shipped/.
# Each training is capped in minutes (14 for place, 12 for pose) as the shipped ones were, so a
# faster machine trains more epochs; the model files record the exact command in their provenance.
set -euo pipefail
cd "$(dirname "$0")/../.."
bash tools/setup/install-deps.sh
bash tools/setup/build.sh release retrace retrace-train
bin=build/release/tools/retrace/retrace
work=out/train
mkdir -p "$work" models/shipped

train_runs=()
for seed in 101 102 103 104 105 106; do
  run="$work/fs-$seed"
  [ -f "$run/recording.yaml" ] || "$bin" --log-level warn synth --preset forest-small --seed "$seed" --out "$run"
  [ "$seed" = 106 ] || train_runs+=("$run")
done
[ -f "$work/mined-train/manifest.json" ] || "$bin" --log-level warn mine "${train_runs[@]}" --config config/mine-forest-small.toml --out "$work/mined-train"
[ -f "$work/mined-val/manifest.json" ] || "$bin" --log-level warn mine "$work/fs-106" --config config/mine-forest-small.toml --out "$work/mined-val"

"$bin" train place --data "$work/mined-train" --val "$work/mined-val" --network "netvlad:vgg16-w1/8@112" \
  --epochs 6 --lr 1e-4 --lr-decay 0.5 --max-minutes 14 --seed 1 --threads 2 --out models/shipped/place.safetensors
"$bin" train pose --data "$work/mined-train" --val "$work/mined-val" --network "pose_regressor:vgg16-w1/8@112" \
  --epochs 8 --lr 1e-4 --lr-decay 0.7 --max-minutes 12 --seed 1 --threads 2 --out models/shipped/pose.safetensors
ls -l models/shipped/
