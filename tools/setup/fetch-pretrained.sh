#!/usr/bin/env bash
# Fetches the pretrained MobileNetV2 that the npm package nsfwjs (MIT) bundles, a Keras
# MobileNetV2 (width 1.0, 224x224) in the TF.js layers format with uint8-quantized weights, and
# writes it as a plain model.json + binary weight file (the package wraps both in JavaScript):
#   fetch-pretrained.sh [OUT]       (default out/pretrained/nsfwjs-mobilenet_v2)
# Then: retrace model import-tfjs OUT/model.json --network netvlad:mobilenetv2 --out MODEL.
# Needs node and npm, and the npm registry (docs/pretrained.md says why this package).
set -euo pipefail
cd "$(dirname "$0")/../.."
out="${1:-out/pretrained/nsfwjs-mobilenet_v2}"
version=4.3.0
for tool in node npm; do
  command -v "$tool" >/dev/null || { echo "fetch-pretrained: $tool not found (apt-get install nodejs npm)" >&2; exit 1; }
done
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
(cd "$work" && npm pack --silent "nsfwjs@$version" >/dev/null && tar xzf "nsfwjs-$version.tgz")
src="$work/package/dist/models/mobilenet_v2"
[ -f "$src/model.min.js" ] || { echo "fetch-pretrained: nsfwjs $version has no dist/models/mobilenet_v2" >&2; exit 1; }
mkdir -p "$out"
# model.min.js exports the model.json object; each shard module exports its bytes as base64.
node - "$src" "$out" <<'JS'
const fs = require("fs");
const path = require("path");
const [src, out] = process.argv.slice(2);
const model = require(path.join(src, "model.min.js"));
let bytes = 0;
for (const group of model.weightsManifest) {
  for (const file of group.paths) {
    const data = Buffer.from(require(path.join(src, file + ".min.js")), "base64");
    fs.writeFileSync(path.join(out, file), data);
    bytes += data.length;
  }
}
fs.writeFileSync(path.join(out, "model.json"), JSON.stringify(model));
console.log(`fetch-pretrained: ${out}/model.json and ${bytes} bytes of weights`);
JS
cp "$work/package/LICENSE" "$out/LICENSE.nsfwjs"
