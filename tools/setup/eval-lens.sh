#!/usr/bin/env bash
# Reproduces docs/results.md's lens study: opposite-direction place recognition with the front
# camera alone against its lens, on one held-out world rendered three ways (the same world, drive
# and seed 3): config/worlds/held-out-birch-curvy.toml (90-degree pinhole), -wide (120-degree
# pinhole) and -fisheye (180-degree equidistant fisheye). The fisheye run is scored twice: the raw
# fisheye image (--undistort none) and through the pipeline's undistortion step to a 120-degree
# pinhole (--undistort pinhole, the [lens] default). Descriptors: the shipped place model
# (MobileNetV2-NetVLAD, pretrained), the same network with random weights, the paper's trained
# VGG16-NetVLAD (place-vgg16), its random weights, and ORB-VLAD (64 words learnt from the mined
# forest-small training runs, out/train/mined-fs, which tools/setup/train-shipped-models.sh makes).
# `retrace eval place --every 2` prints the chance level of each case beside it.
# Writes out/lens/. RETRACE_BIN=path/to/retrace uses an existing build.
set -euo pipefail
cd "$(dirname "$0")/../.."
source tools/setup/retrace-bin.sh
out=out/lens
mkdir -p "$out"
source tools/setup/place-descriptors.sh
for world in held-out-birch-curvy held-out-birch-curvy-wide held-out-birch-curvy-fisheye; do
  run=$out/${world#held-out-}
  [ -f "$run/recording.yaml" ] || "$bin" --log-level warn synth --world "config/worlds/$world.toml" --seed 3 --out "$run"
done
score() {  # NAME RUN [eval place options...]
  local name=$1 run=$2
  shift 2
  "$bin" --log-level warn eval place --db "$run" --query "$run" --every 2 --model "${models[@]}" "$@" \
    --out "$out/$name" > "$out/$name.txt"
  echo "== $name"
  grep -E '^(model|place|random|orb)' "$out/$name.txt"
}
score pinhole-90 "$out/birch-curvy"
score pinhole-120 "$out/birch-curvy-wide"
score fisheye-180-raw "$out/birch-curvy-fisheye" --undistort none
score fisheye-180-to-120 "$out/birch-curvy-fisheye" --undistort pinhole --undistort-hfov-deg 120

# The pipeline through the undistortion step: the fisheye pair replayed with config/replay.toml
# ([lens] at its default, a 120-degree pinhole) beside the 90-degree pinhole run, and a rig whose
# rear camera is a 180-degree fisheye (config/worlds/held-out-rig-birch-curvy-fisheye.toml) with
# config/replay-rig.toml; each scored by retrace eval loop (and eval drift for the rig).
rig_run=$out/rig-birch-curvy-fisheye
[ -f "$rig_run/recording.yaml" ] || "$bin" --log-level warn synth --world config/worlds/held-out-rig-birch-curvy-fisheye.toml --seed 3 --out "$rig_run"
replay() {  # NAME RUN CONFIG
  rm -f "$out/$1.events.jsonl"
  "$bin" --log-level warn replay "$2" --config "$3" --fast --events "$out/$1.events.jsonl" > "$out/$1.replay.txt"
  "$bin" --log-level warn eval loop "$out/$1.events.jsonl" "$2" --out "$out/$1.loop" > "$out/$1.loop.txt"
  echo "== replay $1"
  sed -n '/^direction accepted/,/^all/p;/^chance/p' "$out/$1.loop.txt"
}
replay pinhole "$out/birch-curvy" config/replay.toml
replay fisheye "$out/birch-curvy-fisheye" config/replay.toml
replay rig-fisheye-120 "$rig_run" config/replay-rig.toml
replay rig-fisheye "$rig_run" config/replay-rig-fisheye.toml
"$bin" --log-level warn eval drift "$out/rig-fisheye.events.jsonl" "$rig_run" --out "$out/rig-fisheye.drift" > "$out/rig-fisheye.drift.txt" || true
grep 'ATE RMSE:' "$out/rig-fisheye.drift.txt" || true
