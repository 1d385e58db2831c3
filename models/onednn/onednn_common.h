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
