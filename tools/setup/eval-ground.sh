#!/usr/bin/env bash
# Reproduces docs/results.md's "Opposite views verified on the road surface" (docs/verification.md):
# the held-out worlds with a non-repeating road (config/worlds/held-out-ground-*.toml, seeds 11-14;
# held out: no model, test or threshold used them), replayed with the front camera alone
#   - with the road-surface check off (config/replay.toml, the default) and on
#     (config/replay-ground.toml),
# each scored by `retrace eval loop` (both rules, chance level) and `retrace eval drift`; then the
# opposite-view poses of the mined pairs of the first three by `retrace eval pose`: with --ground,
# the regressor alone, and --ground with the same network's random weights. Writes out/ground/.
# About 15 minutes on 2 cores. RETRACE_BIN=path/to/retrace uses an existing build.
set -euo pipefail
cd "$(dirname "$0")/../.."
source tools/setup/retrace-bin.sh
out=out/ground
mkdir -p "$out"

declare -A seeds=([pine-hills]=11 [birch-narrow]=12 [branch]=13 [out-and-back]=14)
for name in pine-hills birch-narrow branch out-and-back; do
  run=$out/$name
  [ -f "$run/recording.yaml" ] ||
    "$bin" --log-level warn synth --world "config/worlds/held-out-ground-$name.toml" --seed "${seeds[$name]}" --out "$run"
  for config in replay replay-ground; do
    tag=$name.$config
    rm -f "$out/$tag.events.jsonl"
    "$bin" --log-level warn replay "$run" --config "config/$config.toml" --fast --events "$out/$tag.events.jsonl" \
      > "$out/$tag.replay.txt"
    "$bin" --log-level warn eval loop "$out/$tag.events.jsonl" "$run" --out "$out/$tag.loop" > "$out/$tag.loop.txt"
    "$bin" --log-level warn eval drift "$out/$tag.events.jsonl" "$run" --out "$out/$tag.drift" > "$out/$tag.drift.txt" ||
      true  # a run without closures has no pose graph to optimise
    echo "== $tag"
    sed -n '/^direction accepted/,/^all/p;/^chance/p' "$out/$tag.loop.txt"
    grep 'ATE RMSE:' "$out/$tag.drift.txt" || grep '^odometry ' "$out/$tag.drift.txt" || true
  done
done

[ -f "$out/mined/manifest.json" ] ||
  "$bin" --log-level warn mine "$out/pine-hills" "$out/birch-narrow" "$out/branch" \
    --config config/mine-forest-small.toml --out "$out/mined"
[ -f "$out/random-pose.safetensors" ] ||
  "$random_model_bin" --network "pose_regressor:vgg16-w1/8@112" --seed 1 --out "$out/random-pose.safetensors"
pose=(eval pose --dataset "$out/mined" --no-plot)
"$bin" --log-level warn "${pose[@]}" --model models/shipped/pose.safetensors --ground --config config/replay-ground.toml \
  --out "$out/pose-ground" | tee "$out/pose-ground.txt"
"$bin" --log-level warn "${pose[@]}" --model models/shipped/pose.safetensors --out "$out/pose-regressor" \
  | tee "$out/pose-regressor.txt"
"$bin" --log-level warn "${pose[@]}" --model "$out/random-pose.safetensors" --ground --config config/replay-ground.toml \
  --out "$out/pose-random" | tee "$out/pose-random.txt"
