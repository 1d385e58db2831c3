// Runs the nsfwjs MobileNetV2 in TF.js (CPU) on a deterministic input and writes the input and
// the outputs of some layers as raw float32 (NHWC from TF.js, converted to CHW here).
const tf = require("@tensorflow/tfjs");
const fs = require("fs");
const path = require("path");
const [dir, out] = process.argv.slice(2);
(async () => {
  await tf.setBackend("cpu");
  const model = JSON.parse(fs.readFileSync(path.join(dir, "model.json")));
  const specs = model.weightsManifest.flatMap(g => g.weights);
  const data = Buffer.concat(model.weightsManifest.flatMap(g => g.paths.map(p => fs.readFileSync(path.join(dir, p)))));
  const ab = data.buffer.slice(data.byteOffset, data.byteOffset + data.byteLength);
  const m = await tf.loadLayersModel(tf.io.fromMemory(model.modelTopology, specs, ab));
  const H = 224, W = 224;
  const input = new Float32Array(H * W * 3);
  for (let y = 0; y < H; ++y) for (let x = 0; x < W; ++x) for (let c = 0; c < 3; ++c)
    input[(y * W + x) * 3 + c] = 0.5 + 0.4 * Math.sin(0.05 * x * (c + 1) + 0.031 * y) * Math.cos(0.017 * x * y / 10 + c);
  const toChw = (t) => { const [h, w, ch] = t.shape.slice(1); const v = t.dataSync(); const o = new Float32Array(v.length);
    for (let y = 0; y < h; ++y) for (let x = 0; x < w; ++x) for (let c = 0; c < ch; ++c) o[(c * h + y) * w + x] = v[(y * w + x) * ch + c];
    return {o, shape: [ch, h, w]}; };
  fs.writeFileSync(path.join(out, "input.f32"), Buffer.from(toChw(tf.tensor4d(input, [1, H, W, 3])).o.buffer));
  const names = ["block_1_depthwise_relu", "block_2_add", "block_10_project_BN", "block_12_add"];
  const sub = tf.model({inputs: m.inputs, outputs: names.map(n => m.getLayer(n).output)});
  const outs = sub.predict(tf.tensor4d(input, [1, H, W, 3]));
  const meta = {};
  names.forEach((n, i) => { const {o, shape} = toChw(outs[i]); fs.writeFileSync(path.join(out, n + ".f32"), Buffer.from(o.buffer)); meta[n] = shape; });
  fs.writeFileSync(path.join(out, "layers.json"), JSON.stringify(meta));
  console.log("tfjs-check:", JSON.stringify(meta));
})();
