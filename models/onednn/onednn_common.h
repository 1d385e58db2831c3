// What the two oneDNN engines (onednn_fp32_engine.cpp, onednn_int8_engine.cpp) share: a list of
// primitives run in order with their arguments, the log of which kernel oneDNN chose for each kind
// of primitive (what describe() reports), layout changes between primitives, and NetVLAD's fp32
// tail after the aggregation. Internal to models/onednn/; oneDNN errors escape as dnnl::error.
#pragma once

#include <span>
#include <string>
#include <string_view>
#include <unordered_map>
#include <vector>

#include <oneapi/dnnl/dnnl.hpp>

#include "models/backbone_graph.h"

namespace retrace::models::onednn::detail {

struct Step {
  dnnl::primitive primitive;
  std::unordered_map<int, dnnl::memory> args;
};

// Executes the steps in order and waits for them.
void run(dnnl::stream& stream, const std::vector<Step>& steps);

inline dnnl::memory::dim element_count(const dnnl::memory::dims& dims) {
  dnnl::memory::dim n = 1;
  for (const dnnl::memory::dim d : dims) n *= d;
  return n;
}

// A conv layer's weights as oneDNN sees them: {out, in, k, k} (oihw) for a plain conv, {groups,
// out / groups, in / groups, k, k} (goihw) for a grouped or depthwise one; either is the same
// memory as the model file's [out, in / groups, k, k] (backbone_graph.h).
struct ConvWeights {
  dnnl::memory::dims dims;
  dnnl::memory::format_tag user_tag;
};
ConvWeights conv_weights(const BackboneLayer& layer);

// Stride, padding_l {top, left} and padding_r {bottom, right} of a conv or pool layer.
inline dnnl::memory::dims strides_of(const BackboneLayer& l) { return {l.stride, l.stride}; }
inline dnnl::memory::dims padding_l(const BackboneLayer& l) { return {l.pad.top, l.pad.left}; }
inline dnnl::memory::dims padding_r(const BackboneLayer& l) { return {l.pad.bottom, l.pad.right}; }
inline dnnl::memory::dims dims_of(const TensorShape& s) { return {1, s.channels, s.height, s.width}; }

// The layer fused as a post-op after the conv: ReLU, or ReLU6 as a clip to [0, upper] (6 in fp32;
// 6 / s_out in the int8 engine, whose post-ops see the output in units of its scale).
void append_activation(dnnl::post_ops& ops, Activation activation, float upper);

// "conv: brgconv:avx512_core_vnni", in first-use order, without repeats.
class KernelLog {
 public:
  void note(std::string_view what, const char* impl);
  // "; conv: ...; pool: ..." (empty when nothing was noted), appended to an engine's description.
  std::string text() const;

 private:
  std::vector<std::string> entries_;
};

// `current` itself when it already has the layout `wanted`, else a new memory and a reorder step
// appended to `steps` that fills it.
dnnl::memory to_layout(const dnnl::engine& engine, std::vector<Step>& steps, const dnnl::memory& current,
                       const dnnl::memory::desc& wanted, KernelLog& log);

// NetVLAD after the aggregation V = A X^T (paper Eq. 2, as the references): V(k, :) -= mass[k] c_k,
// each cluster's D-vector L2-normalised, then the whole K*D vector. v: [K, D] row-major.
void finish_vlad(std::span<float> v, std::span<const float> mass, std::span<const float> centroids, int dim);

}  // namespace retrace::models::onednn::detail
