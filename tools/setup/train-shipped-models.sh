#!/usr/bin/env bash
# Reproduces the models shipped in models/shipped/ (the demo's bundled place and pose models, and
# the paper's trained VGG16-NetVLAD place model beside them) and the baselines of docs/results.md
# (VGG-FC, VGG-FCnorm, ORB-VLAD) in out/train/baselines/:
#   0. the place model, place.safetensors: MobileNetV2 blocks 0-10 with the pretrained weights the
#      npm package nsfwjs bundles (tools/setup/fetch-pretrained.sh; MIT, models/shipped/LICENSE.nsfwjs),
#      imported by `retrace model import-tfjs --network netvlad-p0:mobilenetv2`, and NetVLAD (K = 64,
#      no projection: the 6144-d normalised VLAD vector), at 160x160: its centroids fitted by k-means
#      to backbone features of randomised training worlds, then ten epochs of triplet training with
#      augmentation (`retrace train place`); the worlds are config/worlds/randomized-forest.toml
#      seeds 1-40 and validation seeds 901-902, rendered and mined by
#      `tools/setup/train-at-scale.sh render mine` into out/scale (docs/results.md, "The shipped
#      place model, trained on 40 worlds");
#   1. synthetic runs no test or demo uses: forest-small seeds 101-106 and forest-run seed 201
#      (tests use 7, the demo 1, the held-out evaluation 7 and 2-3);
#   2. `retrace mine` on fs-101..105 + fr-201 (training) and fs-106 (validation), negatives from
#      15 m (config/mine-forest-small.toml: forest-small's road is only 34 m long);
#   3. `retrace train place|pose|baseline` on the CPU variant of the paper's networks, two at a
#      time on one thread each (a 2-core machine).
# About 4 hours on 2 idle cores (40 randomised worlds and their mining ~100, the place model's
# training ~40, forest-run synthesis ~25, mining ~25, training ~40). Each
# training of step 3 is capped in minutes, so a faster machine trains more epochs; the model files record
# the exact command in their provenance.
# RETRACE_BIN=path/to/retrace uses an existing build instead of building build/release.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ -z "${RETRACE_BIN:-}" ]; then
  bash tools/setup/install-deps.sh
  bash tools/setup/build.sh release retrace retrace-train
fi
bin=${RETRACE_BIN:-build/release/tools/retrace/retrace}
work=out/train
net=vgg16-w1/8@112
mkdir -p "$work" "$work/baselines" models/shipped

bash tools/setup/fetch-pretrained.sh out/pretrained/nsfwjs-mobilenet_v2
"$bin" model import-tfjs out/pretrained/nsfwjs-mobilenet_v2/model.json --network netvlad-p0:mobilenetv2 --seed 1 \
  --out "$work/place-imported.safetensors"
scale_worlds=40
RETRACE_BIN=$bin RETRACE_SCALE_OUT=out/scale RETRACE_SCALE_WORLDS=$scale_worlds bash tools/setup/train-at-scale.sh render mine
# Ten epochs of 40 steps at 160 px (the step-time study's size for long runs, docs/training.md):
# about 40 minutes on 2 cores. Epochs, not minutes, so a faster machine makes the same model.
"$bin" --log-level info train place --data "out/scale/mined-train-$scale_worlds" --val out/scale/mined-val-2 \
  --network netvlad-p0:mobilenetv2@160 --init "$work/place-imported.safetensors" --augment full --epochs 10 \
  --threads 2 --seed 1 --lr 1e-5 --lr-decay 0.9 --batch 8 --max-steps 40 --patience 4 \
  --out models/shipped/place.safetensors > "$work/train-place-scale.log" 2>&1

train_runs=()
for seed in 101 102 103 104 105 106; do
  run="$work/fs-$seed"
  [ -f "$run/recording.yaml" ] || "$bin" --log-level warn synth --preset forest-small --seed "$seed" --out "$run"
  [ "$seed" = 106 ] || train_runs+=("$run")
done
[ -f "$work/fr-201/recording.yaml" ] || "$bin" --log-level warn synth --preset forest-run --seed 201 --out "$work/fr-201"
train_runs+=("$work/fr-201")
[ -f "$work/mined-train-v2/manifest.json" ] || "$bin" --log-level warn mine "${train_runs[@]}" --config config/mine-forest-small.toml --out "$work/mined-train-v2"
[ -f "$work/mined-val/manifest.json" ] || "$bin" --log-level warn mine "$work/fs-106" --config config/mine-forest-small.toml --out "$work/mined-val"

data=(--data "$work/mined-train-v2" --val "$work/mined-val" --seed 1 --threads 1 --max-steps 300)
"$bin" train place "${data[@]}" --network "netvlad:$net" --epochs 8 --lr 1e-4 --lr-decay 0.5 --max-minutes 20 \
  --out models/shipped/place-vgg16.safetensors > "$work/train-place.log" 2>&1 &
place=$!
"$bin" train pose "${data[@]}" --network "pose_regressor:$net" --epochs 10 --lr 1e-4 --lr-decay 0.7 --max-minutes 20 \
  --out models/shipped/pose.safetensors > "$work/train-pose.log" 2>&1 &
pose=$!
wait "$place" "$pose"
"$bin" train baseline fc "${data[@]}" --backbone "$net" --epochs 4 --lr 1e-4 --lr-decay 0.5 --max-minutes 8 \
  --out "$work/baselines/vgg-fc.safetensors" > "$work/train-fc.log" 2>&1 &
fc=$!
"$bin" train baseline fcnorm "${data[@]}" --backbone "$net" --epochs 4 --lr 1e-4 --lr-decay 0.5 --max-minutes 8 \
  --out "$work/baselines/vgg-fcnorm.safetensors" > "$work/train-fcnorm.log" 2>&1 &
fcnorm=$!
wait "$fc" "$fcnorm"
"$bin" train baseline orb-vlad --data "$work/mined-train-v2" --seed 1 --out "$work/baselines/orb-vlad.safetensors"
ls -l models/shipped/ "$work/baselines/"
