// Straightforward loop implementations of the reference operators, written from the paper's and
// PyTorch's definitions with double accumulators, for comparison with models/reference/ops.h.
#pragma once

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

#include "models/backbone_graph.h"
#include "models/feature_map.h"
#include "models/network.h"

namespace retrace::models::naive {

inline std::vector<float> random_values(std::mt19937_64& rng, std::size_t n, float scale = 1.0F) {
  std::uniform_real_distribution<float> u(-scale, scale);
  std::vector<float> v(n);
  for (float& x : v) x = u(rng);
  return v;
}

inline FeatureMap random_map(std::mt19937_64& rng, int c, int h, int w) {
  FeatureMap m(c, h, w);
  m.data = random_values(rng, m.size());
  return m;
}

// A conv layer of a backbone graph written as loops: any kernel, stride, padding and groups.
inline FeatureMap conv2d(const FeatureMap& in, const std::vector<float>& weight,
                         const std::vector<float>& bias, const BackboneLayer& layer) {
  const int k = layer.kernel;
  const int group_in = in.channels / layer.groups;
  const int group_out = layer.out.channels / layer.groups;
  FeatureMap out(layer.out.channels, layer.out.height, layer.out.width);
  for (int o = 0; o < out.channels; ++o) {
    const int g = o / group_out;
    for (int y = 0; y < out.height; ++y) {
      for (int x = 0; x < out.width; ++x) {
        double sum = bias[o];
        for (int c = 0; c < group_in; ++c) {
          for (int ky = 0; ky < k; ++ky) {
            for (int kx = 0; kx < k; ++kx) {
              const int sy = y * layer.stride + ky - layer.pad.top;
              const int sx = x * layer.stride + kx - layer.pad.left;
              if (sy < 0 || sy >= in.height || sx < 0 || sx >= in.width) continue;
              sum += static_cast<double>(weight[((o * group_in + c) * k + ky) * k + kx]) *
                     in.at(g * group_in + c, sy, sx);
            }
          }
        }
        if (layer.activation == Activation::kRelu || layer.activation == Activation::kRelu6)
          sum = std::max(sum, 0.0);
        if (layer.activation == Activation::kRelu6) sum = std::min(sum, 6.0);
        out.at(o, y, x) = static_cast<float>(sum);
      }
    }
  }
  return out;
}

// A conv layer description for conv2d(): `in` is the input's shape.
inline BackboneLayer conv_layer(TensorShape in, int out_channels, int kernel, int stride, Padding pad,
                                int groups, Activation activation) {
  BackboneLayer l;
  l.name = "test.conv";
  l.in = in;
  l.kernel = kernel;
  l.stride = stride;
  l.pad = pad;
  l.groups = groups;
  l.activation = activation;
  l.out = {out_channels, (in.height + pad.top + pad.bottom - kernel) / stride + 1,
           (in.width + pad.left + pad.right - kernel) / stride + 1};
  return l;
}

// 3x3, stride 1, padding 1 (VGG's conv).
inline BackboneLayer conv3x3_layer(const FeatureMap& in, int out_channels, bool relu) {
  return conv_layer({in.channels, in.height, in.width}, out_channels, 3, 1, {1, 1, 1, 1}, 1,
                    relu ? Activation::kRelu : Activation::kNone);
}

inline FeatureMap max_pool(const FeatureMap& in) {
  FeatureMap out(in.channels, in.height / 2, in.width / 2);
  for (int c = 0; c < in.channels; ++c) {
    for (int y = 0; y < out.height; ++y) {
      for (int x = 0; x < out.width; ++x) {
        float m = -INFINITY;
        for (int dy = 0; dy < 2; ++dy) {
          for (int dx = 0; dx < 2; ++dx) m = std::max(m, in.at(c, 2 * y + dy, 2 * x + dx));
        }
        out.at(c, y, x) = m;
      }
    }
  }
  return out;
}

inline void l2(std::vector<double>& v, std::size_t begin, std::size_t end) {
  double s = 0.0;
  for (std::size_t i = begin; i < end; ++i) s += v[i] * v[i];
  const double n = std::max(std::sqrt(s), 1e-12);
  for (std::size_t i = begin; i < end; ++i) v[i] /= n;
}

// Paper Eq. 2 written literally: V(j, k) = sum_i softmax_k(w_k^T x_i + b_k) (x_i(j) - c_k(j)),
// then intra-normalisation per cluster and L2 of the whole, flattened with index k * D + j.
inline std::vector<float> netvlad(const FeatureMap& f, const std::vector<float>& w,
                                  const std::vector<float>& b, const std::vector<float>& c, int clusters,
                                  bool normalize_input) {
  const int d = f.channels;
  const int n = f.height * f.width;
  std::vector<std::vector<double>> x(n, std::vector<double>(d));
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < d; ++j) x[i][j] = f.data[static_cast<std::size_t>(j) * n + i];
    if (normalize_input) l2(x[i], 0, d);
  }
  std::vector<double> v(static_cast<std::size_t>(clusters) * d, 0.0);
  for (int i = 0; i < n; ++i) {
    std::vector<double> logits(clusters);
    for (int k = 0; k < clusters; ++k) {
      logits[k] = b[k];
      for (int j = 0; j < d; ++j) logits[k] += static_cast<double>(w[k * d + j]) * x[i][j];
    }
    double denominator = 0.0;
    for (int k = 0; k < clusters; ++k) denominator += std::exp(logits[k]);
    for (int k = 0; k < clusters; ++k) {
      const double a = std::exp(logits[k]) / denominator;
      for (int j = 0; j < d; ++j) v[static_cast<std::size_t>(k) * d + j] += a * (x[i][j] - c[k * d + j]);
    }
  }
  for (int k = 0; k < clusters; ++k)
    l2(v, static_cast<std::size_t>(k) * d, static_cast<std::size_t>(k + 1) * d);
  l2(v, 0, v.size());
  return {v.begin(), v.end()};
}

inline std::vector<float> dense(const std::vector<float>& x, const std::vector<float>& w,
                                const std::vector<float>& b, int out, Activation act, float slope) {
  std::vector<float> y(out);
  for (int o = 0; o < out; ++o) {
    double s = b[o];
    for (std::size_t i = 0; i < x.size(); ++i) s += static_cast<double>(w[o * x.size() + i]) * x[i];
    if (act == Activation::kRelu) s = std::max(s, 0.0);
    if (act == Activation::kLeakyRelu && s < 0.0) s *= slope;
    y[o] = static_cast<float>(s);
  }
  return y;
}

// Largest |a - b| / (1 + |b|) over two equally long ranges.
template <typename A, typename B>
double max_relative_error(const A& a, const B& b) {
  double worst = 0.0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    worst = std::max(
        worst, std::abs(static_cast<double>(a[i]) - b[i]) / (1.0 + std::abs(static_cast<double>(b[i]))));
  }
  return worst;
}

}  // namespace retrace::models::naive
