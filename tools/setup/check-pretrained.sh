#!/usr/bin/env bash
# Checks the TF.js import of the pretrained MobileNetV2 against TF.js itself: runs the model in
# TF.js (CPU backend, installed into out/pretrained/node_modules from npm) on a fixed input, then
# tfjs_model_test's LayerOutputsMatchTfjs compares the imported backbone layer by layer.
#   check-pretrained.sh [BUILD_DIR]     (default build/release; fetch-pretrained.sh first)
set -euo pipefail
cd "$(dirname "$0")/../.."
build="${1:-build/release}"
model=out/pretrained/nsfwjs-mobilenet_v2
[ -f "$model/model.json" ] || bash tools/setup/fetch-pretrained.sh "$model"
if [ ! -d out/pretrained/node_modules/@tensorflow/tfjs ]; then
  (cd out/pretrained && npm install --silent --no-save @tensorflow/tfjs@4.22.0 >/dev/null)
fi
mkdir -p out/pretrained/tfjs-check
NODE_PATH="$PWD/out/pretrained/node_modules" node tools/setup/check-pretrained.js "$model" out/pretrained/tfjs-check
RETRACE_TFJS_CHECK=out/pretrained/tfjs-check RETRACE_TFJS_MODEL="$model/model.json" \
  "$build/tests/models/tfjs_model_test" --gtest_filter='TfjsImportOfNsfwjs.*'
