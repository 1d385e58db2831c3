#!/usr/bin/env bash
# Training the place model at scale on randomised worlds (docs/training.md, "Training at scale"):
#   train-at-scale.sh [render|mine|train|eval|all]...   (default: all, in that order)
# render  `retrace synth` of config/worlds/randomized-forest.toml, training seeds 1..WORLDS and
#         validation seeds 901..900+VAL (seeds 1-999 are for training; 1000 and up are held out);
# mine    `retrace mine` of the training worlds into one dataset, and of the validation worlds;
# train   `retrace train place` from the pretrained backbone with augmentation, for MINUTES at most
#         per call, resuming from the checkpoint when there is one: call it again (another day, after
#         a reboot) and it goes on where it stopped, until EPOCHS epochs are done;
# eval    `retrace eval place` of the model, its int8 file, its k-means start (no step taken), the
#         shipped one, the same network with random weights and ORB-VLAD on the real RTAB-Map images,
#         the validation styles (config/worlds/validation-style-*.toml, seed 5: may inform a choice),
#         held-out draws (seeds 1001, 1002) and the held-out styles
#         (config/worlds/held-out-style-*.toml: may not), `--every 2`, with chance per row.
# Every step skips what is already made, so the script is safe to rerun. Environment (defaults):
#   RETRACE_SCALE_WORLDS=40 RETRACE_SCALE_VAL=2 RETRACE_SCALE_MINUTES=120 RETRACE_SCALE_EPOCHS=30
#   RETRACE_SCALE_OUT=out/scale RETRACE_SCALE_NETWORK=netvlad-p0:mobilenetv2
#   RETRACE_SCALE_INIT=models/shipped/place.safetensors (its pretrained backbone)
#   RETRACE_SCALE_AUGMENT=full RETRACE_SCALE_THREADS=$(nproc) RETRACE_BIN=path/to/retrace
#   RETRACE_SCALE_TRAIN_OPTS="--lr 1e-5 --lr-decay 0.9 --batch 8 --max-steps 40 --patience 4": a fine-tune
#   of a pretrained backbone (a tenth of the from-scratch rate), in epochs of 320 triplets so that a
#   checkpoint is never far behind
set -euo pipefail
cd "$(dirname "$0")/../.."
source tools/setup/retrace-bin.sh
worlds=${RETRACE_SCALE_WORLDS:-40}
val_worlds=${RETRACE_SCALE_VAL:-2}
minutes=${RETRACE_SCALE_MINUTES:-120}
epochs=${RETRACE_SCALE_EPOCHS:-30}
out=${RETRACE_SCALE_OUT:-out/scale}
network=${RETRACE_SCALE_NETWORK:-netvlad-p0:mobilenetv2}
init=${RETRACE_SCALE_INIT:-models/shipped/place.safetensors}
augment=${RETRACE_SCALE_AUGMENT:-full}
threads=${RETRACE_SCALE_THREADS:-$(nproc)}
read -r -a train_opts <<<"${RETRACE_SCALE_TRAIN_OPTS:---lr 1e-5 --lr-decay 0.9 --batch 8 --max-steps 40 --patience 4}"
world=config/worlds/randomized-forest.toml
model=$out/place-scale.safetensors
mkdir -p "$out"
steps=("$@")
if [ ${#steps[@]} -eq 0 ] || [ "${steps[*]}" = all ]; then steps=(render mine train eval); fi
log() { echo "train-at-scale: $(date +%H:%M:%S) $*"; }

synth() {  # synth WORLD_FILE SEED OUT
  [ -f "$3/recording.yaml" ] && return 0
  rm -rf "$3.tmp"
  "$bin" --log-level warn synth --world "$1" --seed "$2" --jpeg --out "$3.tmp" > "$3.synth.txt"
  mv "$3.tmp" "$3"
  log "$(tail -n 1 "$3.synth.txt")"
}

train_runs=()
for seed in $(seq 1 "$worlds"); do train_runs+=("$out/rf-$seed"); done
val_runs=()
for seed in $(seq 901 $((900 + val_worlds))); do val_runs+=("$out/rf-$seed"); done
train_data=$out/mined-train-$worlds
val_data=$out/mined-val-$val_worlds

for step in "${steps[@]}"; do
  case "$step" in
    render)
      for run in "${train_runs[@]}" "${val_runs[@]}"; do synth "$world" "${run##*rf-}" "$run"; done
      ;;
    mine)
      [ -f "$train_data/manifest.json" ] || "$bin" --log-level warn mine "${train_runs[@]}" --out "$train_data"
      [ -f "$val_data/manifest.json" ] || "$bin" --log-level warn mine "${val_runs[@]}" --out "$val_data"
      log "mined $(($(wc -l < "$train_data/triplets.csv") - 1)) training and $(($(wc -l < "$val_data/triplets.csv") - 1)) validation triplets"
      ;;
    train)
      resume=()
      [ -f "$model.checkpoint" ] && resume=(--resume)
      log "training $network for at most $minutes min (${resume[*]:-from $init})"
      "$bin" --log-level info train place --data "$train_data" --val "$val_data" --network "$network" \
        --init "$init" --augment "$augment" --epochs "$epochs" --max-minutes "$minutes" --threads "$threads" \
        --seed 1 "${train_opts[@]}" --out "$model" "${resume[@]}" >> "$out/train.log" 2>&1
      tail -n 3 "$model.metrics.csv"
      ;;
    eval)
      source tools/setup/place-descriptors.sh
      # What the training added: the same start (pretrained backbone, NetVLAD centroids by k-means
      # over the training features), no step taken.
      kmeans=$out/place-kmeans.safetensors
      [ -f "$kmeans" ] || "$bin" --log-level warn train place --data "$train_data" --val "$val_data" \
        --network "$network" --init "$init" --epochs 0 --seed 1 --out "$kmeans"
      # The int8 model the vehicle runs, calibrated on training worlds.
      int8=$out/place-scale.int8.safetensors
      [ -f "$int8" ] || "$bin" --log-level warn quantize "$model" --calib "${train_runs[@]:0:3}" --out "$int8"
      # The same network as the trained one, random weights.
      random=$out/random-${network//[:@\/]/-}.safetensors
      [ -f "$random" ] || "$random_model_bin" --network "$network" --seed 1 --out "$random"
      eval_models=("$model" "$int8" "$kmeans" models/shipped/place.safetensors "$random" "$descriptors/orb-vlad.safetensors")
      "$bin" --log-level warn eval place --images tests/data/rtabmap_loop_samples/images \
        --pairs tests/data/rtabmap_loop_samples/gt_loop_pairs.csv --model "${eval_models[@]}" \
        --out "$out/place-rtabmap" > "$out/place-rtabmap.txt"
      echo "== place rtabmap (real images)"
      grep -E '^(model|place|random|orb)' "$out/place-rtabmap.txt"
      # Validation styles (config/worlds/validation-style-*.toml): outside the distribution like the
      # held-out styles, but looking at them is allowed, so they may weigh in a choice of model.
      for style in config/worlds/validation-style-*.toml; do
        name=$(basename "$style" .toml)
        synth "$style" 5 "$out/$name"
        "$bin" --log-level warn eval place --db "$out/$name" --query "$out/$name" --every 2 --model "${eval_models[@]}" \
          --out "$out/place-$name" > "$out/place-$name.txt"
        echo "== place $name (validation style)"
        grep -E '^(model|place|random|orb)' "$out/place-$name.txt"
      done
      held_out=()
      for seed in 1001 1002; do
        synth "$world" "$seed" "$out/rf-$seed"
        held_out+=("$out/rf-$seed")
      done
      for style in config/worlds/held-out-style-*.toml; do
        name=$(basename "$style" .toml)
        synth "$style" 3 "$out/$name"
        held_out+=("$out/$name")
      done
      for run in "${held_out[@]}"; do
        name=$(basename "$run")
        "$bin" --log-level warn eval place --db "$run" --query "$run" --every 2 --model "${eval_models[@]}" \
          --out "$out/place-$name" > "$out/place-$name.txt"
        echo "== place $name"
        grep -E '^(model|place|random|orb)' "$out/place-$name.txt"
      done
      ;;
    *) echo "train-at-scale: unknown step '$step' (render, mine, train, eval or all alone)" >&2; exit 2 ;;
  esac
done
