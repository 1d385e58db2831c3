#!/usr/bin/env bash
# Makes the int8 files the shipped configs run (issue 30): models/shipped/place-int8.safetensors and
# pose-int8.safetensors, by `retrace quantize` from the fp32 files beside them (which stay for
# training and evaluation), calibrated on three of the place model's own training worlds
# (config/worlds/randomized-forest.toml seeds 1-3, rendered into out/scale/rf-N as
# tools/setup/train-at-scale.sh does), with the command's defaults: 64 calibration frames spread
# evenly over the three, percentile 99.99 activation ranges, bias correction, 7-bit weights (exact on
# every x86 int8 kernel, VNNI or not; docs/quantization.md). The same inputs give byte-identical
# files (`bash tools/setup/quantize-shipped-models.sh && git diff --stat models/shipped` shows none).
#   quantize-shipped-models.sh        RETRACE_BIN=path/to/retrace uses an existing build.
set -euo pipefail
cd "$(dirname "$0")/../.."
source tools/setup/retrace-bin.sh
calib=()
for seed in 1 2 3; do
  run=out/scale/rf-$seed
  [ -f "$run/recording.yaml" ] ||
    "$bin" --log-level warn synth --world config/worlds/randomized-forest.toml --seed "$seed" --jpeg --out "$run"
  calib+=("$run")
done
for model in place pose; do
  "$bin" --log-level warn quantize "models/shipped/$model.safetensors" --calib "${calib[@]}" \
    --out "models/shipped/$model-int8.safetensors"
done
ls -l models/shipped/place-int8.safetensors models/shipped/pose-int8.safetensors
