// The fast int8 engine: every int8 model file the int8 reference runs (any backbone graph of
// models/backbone_graph.h: VGG and MobileNetV2 of any width and input size; NetVLAD, fc / fcnorm,
// the pose regressor's branch and dense layers),
// computed with oneDNN 2.6 u8 x s8 primitives. It may differ from the reference by at most 1 LSB
// per element of every quantized tensor (tests/models/onednn_int8_engine_test.cpp): oneDNN
// requantizes in float with round-half-even where the reference uses gemmlowp's fixed point, so
// the two differ only where the exact value lies within float error of a rounding tie.
//
// How the scheme (docs/quantization.md) maps onto oneDNN:
// - Everything is set up in make_int8_engine(): one primitive per layer of the backbone graph for
//   the network's input size (strides, asymmetric padding and groups as the graph says; depthwise
//   convs as oneDNN's grouped convs), weights reordered once into the primitives' layouts,
//   activations kept in them across layers (u8, or s8 for a backbone output without ReLU);
//   per-channel output scales s_in * s_w[o] / s_out, the output zero point as oneDNN's dst zero
//   point, ReLU and ReLU6 fused as post-ops, max-pool as a u8 pooling (the scale kept), the
//   shortcut add as a binary add with scales (within 1 LSB of int8::add_quantized).
// - oneDNN's int8 kernels read u8 sources: an I8 tensor that a conv or add reads is stored shifted
//   by +128 (oneDNN writes it so, through the dst zero point), and every input zero point z is
//   folded into the bias, bias - (z + 128 * signed) * sum_i w[o, i]; exact, since
//   sum w (x - z) = sum w x - z sum w. Only 1x1 convs (MobileNetV2's expand convs) read a tensor
//   with a zero point besides the first conv, so no padding is involved; the first conv reads an
//   explicitly padded image (its own padding, any stride, TensorFlow's asymmetric "same"
//   included) whose border holds the input zero point (a real 0), so the fold stays exact at the
//   edges.
// - Dense layers (fc heads, the regressor) produce int32 accumulators that are requantized with the
//   reference's own fixed-point code; the NetVLAD assignment and the projection are dequantized to
//   fp32 by oneDNN's output scales; NetVLAD's normalisation, softmax, aggregation and L2 in fp32
//   as the reference.
// - Without VNNI (AVX2, AVX-512 core, SSE4.1) oneDNN multiplies with vpmaddubsw, whose u8 x s8
//   pair sums saturate to int16: exact for 7-bit weights (2 * 255 * 63 < 32767), not for 8-bit
//   ones. make_int8_engine() refuses an 8-bit file on such a CPU with the reason (and "auto" says
//   it falls back to int8-reference); `retrace quantize` writes 7-bit weights by default, so its
//   files run here on every x86 CPU with the same result as the reference.
//
// Threads: OpenMP, the count set on every call from EngineOptions::threads. A call allocates only
// the std::vector it returns (the traced variants allocate freely). Thread safety: one thread at a
// time per engine (activations are members). oneDNN's exceptions become error results.
#pragma once

#include <memory>
#include <string>
#include <string_view>

#include "models/engine.h"
#include "models/model_file.h"
#include "platform/result.h"

namespace retrace::models::onednn {

// The kind make_engine() knows this engine by.
inline constexpr std::string_view kInt8Kind = "int8-onednn";

// Empty when oneDNN's int8 kernels on this CPU compute exactly what int8-reference computes for
// weights of `weight_bits` bits, else why not (names the ISA found): VNNI CPUs run 7 and 8 bits,
// AVX2 / AVX-512 without VNNI (and SSE4.1, AVX) 7 bits only, other CPUs none. ONEDNN_MAX_CPU_ISA
// caps the ISA oneDNN uses, so a VNNI machine can test the others.
std::string int8_unsupported_reason(int weight_bits);
// The same for an int8 model file's declared weight bits.
std::string int8_unsupported_reason(const ModelFile& model);

// `threads` <= 0 means the machine's core count. The model must be an int8 file; one with a
// missing or bad scale is refused by the same check as the reference (int8::plan_int8_layers).
// The engine also implements int8::Int8Traced (dynamic_cast) for parity tests.
platform::Result<std::unique_ptr<InferenceEngine>> make_int8_engine(const ModelFile& model, int threads);

}  // namespace retrace::models::onednn
