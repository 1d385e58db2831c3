// The fp32 fast path: every network the reference engine runs (netvlad, fc, fcnorm; the pose
// regressor's branch and dense layers), computed with oneDNN 2.6 primitives. Results equal the
// reference within float rounding (the parity test asks for a relative max error <= 1e-4).
//
// Everything is set up in make_fp32_engine(): one primitive per layer of the backbone graph
// (models/backbone_graph.h) for the network's fixed input size, with the layer's stride, padding
// and groups (depthwise convs as oneDNN's grouped convs), weights reordered once into the layouts
// the primitives prefer, activations kept in those layouts across layers (a reorder only where two
// primitives disagree), ReLU / ReLU6 fused as post-ops, max-pool as a oneDNN pooling, the shortcut
// add as a binary add. A call to encode() / branch_vector() / regress() allocates only the
// std::vector it returns. Threads: OpenMP (oneDNN's runtime in Debian), the count set from
// EngineOptions::threads on every call, so whichever thread calls the engine gets that many.
//
// Thread safety: one thread at a time per engine (the activations are members); make one engine
// per worker. oneDNN's exceptions never leave this file: they become error results.
#pragma once

#include <map>
#include <memory>
#include <string>
#include <vector>

#include "models/engine.h"
#include "models/model_file.h"
#include "models/network.h"
#include "platform/result.h"

namespace retrace::models::onednn {

// The kind make_engine() knows this engine by.
inline constexpr std::string_view kFp32Kind = "onednn-fp32";

// `threads` <= 0 means the machine's core count. The model must hold F32 weights.
platform::Result<std::unique_ptr<InferenceEngine>> make_fp32_engine(const ModelFile& model, int threads);
// From weights in memory (tests, benchmarks), names and sizes as expected_tensors(network).
platform::Result<std::unique_ptr<InferenceEngine>> make_fp32_engine(
    const NetworkDescription& network, const std::map<std::string, std::vector<float>>& weights, int threads);

}  // namespace retrace::models::onednn
