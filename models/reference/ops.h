// The fp32 reference operators. Plain C++ with Eigen matrix products where a product is the
// clearest statement of the maths; these define what every faster engine must reproduce, so they
// favour obvious correctness over speed. All weights are in PyTorch layout (conv OIHW, linear
// [out, in]). Functions are pure and thread-safe.
#pragma once

#include <span>
#include <vector>

#include "models/backbone_graph.h"
#include "models/feature_map.h"
#include "models/network.h"

namespace retrace::models::reference {

// PyTorch's F.normalize epsilon: a zero vector stays zero instead of becoming NaN.
inline constexpr float kNormEpsilon = 1e-12F;

// act(v) for one value (negative_slope: leaky ReLU only).
float activate(float v, Activation activation, float negative_slope);

// A conv layer of a backbone graph (kernel, stride, zero padding, groups, activation from
// `layer`). weight: [out, in.channels / groups, k, k], bias: [out].
FeatureMap conv2d(const FeatureMap& in, std::span<const float> weight, std::span<const float> bias,
                  const BackboneLayer& layer);

// A max-pool layer, floor (an odd last row/column is dropped, as in PyTorch).
FeatureMap max_pool(const FeatureMap& in, const BackboneLayer& layer);

// Elementwise a + b (a residual add).
FeatureMap add(const FeatureMap& a, const FeatureMap& b);

// v / max(||v||_2, kNormEpsilon), in place.
void l2_normalize(std::span<float> v);

// Numerically stable softmax in place (the maximum is subtracted first).
void softmax(std::span<float> v);

// NetVLAD over the H*W local descriptors of `features` (D = features.channels), paper Eq. 2:
//   a_k(x_i) = softmax_k(w_k . x_i + b_k),  V(j, k) = sum_i a_k(x_i) (x_i(j) - c_k(j)),
// then intra-normalisation (each cluster's D-vector L2-normalised) and L2 of the whole vector.
// With normalize_input, each x_i is first L2-normalised over D. The result has K*D entries with
// index k * D + j (PyTorch's vlad.view(N, -1) of a [N, K, D] tensor).
// assign_weight, centroids: [K, D]; assign_bias: [K]. If `soft_assign` is given it receives the
// assignment [K, H, W].
std::vector<float> netvlad(const FeatureMap& features, std::span<const float> assign_weight,
                           std::span<const float> assign_bias, std::span<const float> centroids, int clusters,
                           bool normalize_input, FeatureMap* soft_assign = nullptr);

// y = act(W x + b), W: [out, x.size()] row-major.
std::vector<float> dense(std::span<const float> x, std::span<const float> weight, std::span<const float> bias,
                         int out_features, Activation activation, float negative_slope);

// A feature map as one vector: flatten in CHW order, or the mean of each channel.
std::vector<float> vectorise(const FeatureMap& in, Vectorisation how);

}  // namespace retrace::models::reference
