#!/usr/bin/env bash
# Reproduces docs/results.md's rig table (docs/rigs.md): out-and-back runs of a vehicle with a
# front stereo pair and a rear camera, where every revisit is an opposite-direction one, replayed
#   - with the front camera alone (config/replay.toml) and with the rig (config/replay-rig.toml,
#     pipeline.cameras = [0, 2]);
#   - with the shipped place model (MobileNetV2-NetVLAD), the same network with random weights,
#     the paper's trained VGG16-NetVLAD (models/shipped/place-vgg16) and its random weights (the
#     front camera alone only with the shipped model: it accepts nothing with any);
# each scored by `retrace eval loop` (both rules, chance level) and `retrace eval drift`.
# Worlds: config/worlds/held-out-rig-*.toml (held out: no model, test or threshold used them) and
# the forest-rig preset, seed 3. Writes out/rigs/. RETRACE_BIN=path/to/retrace uses an existing build.
set -euo pipefail
cd "$(dirname "$0")/../.."
source tools/setup/retrace-bin.sh
out=out/rigs
mkdir -p "$out"
[ -f "$out/random-place-160.safetensors" ] || "$random_model_bin" --network "netvlad-p0:mobilenetv2@160" --seed 1 --out "$out/random-place-160.safetensors"
[ -f "$out/random-vgg16.safetensors" ] || "$random_model_bin" --network "netvlad:vgg16-w1/8@112" --seed 1 --out "$out/random-vgg16.safetensors"
models=("shipped:models/shipped/place.safetensors" "random:$out/random-place-160.safetensors"
        "vgg16:models/shipped/place-vgg16.safetensors" "random-vgg16:$out/random-vgg16.safetensors")

declare -A worlds=([rig-birch-curvy]="--world config/worlds/held-out-rig-birch-curvy.toml"
                   [rig-spruce-fog]="--world config/worlds/held-out-rig-spruce-fog.toml"
                   [forest-rig]="--preset forest-rig")
for name in rig-birch-curvy rig-spruce-fog forest-rig; do
  run=$out/$name
  # shellcheck disable=SC2086
  [ -f "$run/recording.yaml" ] || "$bin" --log-level warn synth ${worlds[$name]} --seed 3 --out "$run"
  for model in "${models[@]}"; do
    label=${model%%:*}
    file=${model#*:}
    rigs=(rig)
    [ "$label" = shipped ] && rigs=(front rig)
    for rig in "${rigs[@]}"; do
      config=config/replay.toml
      [ "$rig" = rig ] && config=config/replay-rig.toml
      tag=$name.$rig.$label
      rm -f "$out/$tag.events.jsonl"
      "$bin" --log-level warn replay "$run" --config "$config" --model "$file" --fast --events "$out/$tag.events.jsonl" > "$out/$tag.replay.txt"
      "$bin" --log-level warn eval loop "$out/$tag.events.jsonl" "$run" --out "$out/$tag.loop" > "$out/$tag.loop.txt"
      "$bin" --log-level warn eval drift "$out/$tag.events.jsonl" "$run" --out "$out/$tag.drift" > "$out/$tag.drift.txt" || true
      echo "== $tag"
      sed -n '/^direction accepted/,/^all/p;/^chance/p' "$out/$tag.loop.txt"
      grep 'ATE RMSE:' "$out/$tag.drift.txt" || grep '^odometry ' "$out/$tag.drift.txt" || true
    done
  done
done
