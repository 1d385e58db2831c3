#!/usr/bin/env bash
# Reproduces docs/results.md's "Randomised worlds with revisits that differ": place recognition on
# held-out draws of config/worlds/randomized-forest.toml (seeds 1001 and 1002; seeds of 1000 and up
# are held out), whose passes differ in wetness, snow and autumn and whose images carry noise, speed
# blur and JPEG (docs/synth.md). `retrace eval place --every 2` for the shipped place model, the same
# network with random weights, the paper's VGG16-NetVLAD (place-vgg16), its random weights and
# ORB-VLAD, each with its chance level; then the pipeline (config/replay.toml) scored by eval loop.
# The descriptors come from tools/setup/place-descriptors.sh. Writes out/rand/. RETRACE_BIN=path/to/retrace uses an existing build.
set -euo pipefail
cd "$(dirname "$0")/../.."
source tools/setup/retrace-bin.sh
out=out/rand
mkdir -p "$out"
source tools/setup/place-descriptors.sh
for seed in 1001 1002; do
  run=$out/rf-$seed
  [ -f "$run/recording.yaml" ] || "$bin" --log-level warn synth --world config/worlds/randomized-forest.toml --seed "$seed" --out "$run"
  "$bin" --log-level warn eval place --db "$run" --query "$run" --every 2 --model "${models[@]}" --out "$out/place-$seed" > "$out/place-$seed.txt"
  echo "== place rf-$seed"
  grep -E '^(model|place|random|orb)' "$out/place-$seed.txt"
  rm -f "$out/replay-$seed.events.jsonl"
  "$bin" --log-level warn replay "$run" --config config/replay.toml --fast --events "$out/replay-$seed.events.jsonl" > "$out/replay-$seed.txt"
  "$bin" --log-level warn eval loop "$out/replay-$seed.events.jsonl" "$run" --out "$out/loop-$seed" > "$out/loop-$seed.txt"
  echo "== replay rf-$seed"
  sed -n '/^direction accepted/,/^all/p;/^chance/p' "$out/loop-$seed.txt"
done
