#include "models/reference/ops.h"

#include <algorithm>
#include <cassert>
#include <cmath>

#include <Eigen/Core>

namespace retrace::models::reference {

namespace {

using RowMatrix = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using ConstMatrixMap = Eigen::Map<const RowMatrix>;
using MatrixMap = Eigen::Map<RowMatrix>;

// im2col works on bands of output rows so the column matrix stays around 4M floats (16 MB) even
// for VGG16's conv1_2 (64*9 x 224*224 would be 115 MB at once).
constexpr std::size_t kIm2colBudget = std::size_t{1} << 22;

}  // namespace

float activate(float v, Activation activation, float negative_slope) {
  switch (activation) {
    case Activation::kNone:
      return v;
    case Activation::kRelu:
      return std::max(v, 0.0F);
    case Activation::kRelu6:
      return std::min(std::max(v, 0.0F), 6.0F);
    case Activation::kLeakyRelu:
      return v < 0.0F ? v * negative_slope : v;
  }
  return v;
}

FeatureMap conv2d(const FeatureMap& in, std::span<const float> weight, std::span<const float> bias,
                  const BackboneLayer& layer) {
  const int h = in.height;
  const int w = in.width;
  const int k = layer.kernel;
  const int groups = layer.groups;
  const int group_in = in.channels / groups;
  const int group_out = layer.out.channels / groups;
  const int oh = layer.out.height;
  const int ow = layer.out.width;
  const int patch = group_in * k * k;
  assert(in.channels == layer.in.channels && h == layer.in.height && w == layer.in.width);
  assert(weight.size() == static_cast<std::size_t>(layer.out.channels) * patch);
  assert(bias.size() == static_cast<std::size_t>(layer.out.channels));
  FeatureMap out(layer.out.channels, oh, ow);
  const int band_rows = std::clamp(
      static_cast<int>(kIm2colBudget / (static_cast<std::size_t>(patch) * std::max(ow, 1))), 1, oh);

  // Weight [O, C/g * k * k]: row o is OIHW flattened, so column index is c*k*k + ky*k + kx, which
  // is the row order of the column matrix below (per group).
  MatrixMap out_mat(out.data.data(), layer.out.channels, static_cast<Eigen::Index>(oh) * ow);
  RowMatrix cols(patch, static_cast<Eigen::Index>(band_rows) * ow);

  for (int g = 0; g < groups; ++g) {
    const ConstMatrixMap w_mat(weight.data() + static_cast<std::size_t>(g) * group_out * patch, group_out,
                               patch);
    for (int y0 = 0; y0 < oh; y0 += band_rows) {
      const int rows = std::min(band_rows, oh - y0);
      const Eigen::Index n = static_cast<Eigen::Index>(rows) * ow;
      for (int c = 0; c < group_in; ++c) {
        for (int ky = 0; ky < k; ++ky) {
          for (int kx = 0; kx < k; ++kx) {
            float* dst = cols.row((c * k + ky) * k + kx).data();
            for (int y = 0; y < rows; ++y) {
              const int sy = (y0 + y) * layer.stride + ky - layer.pad.top;
              for (int x = 0; x < ow; ++x) {
                const int sx = x * layer.stride + kx - layer.pad.left;
                const bool inside = sy >= 0 && sy < h && sx >= 0 && sx < w;
                dst[y * ow + x] = inside ? in.at(g * group_in + c, sy, sx) : 0.0F;
              }
            }
          }
        }
      }
      auto block = out_mat.block(static_cast<Eigen::Index>(g) * group_out, static_cast<Eigen::Index>(y0) * ow,
                                 group_out, n);
      block.noalias() = w_mat * cols.leftCols(n);
    }
  }
  for (int o = 0; o < layer.out.channels; ++o) {
    float* plane = out.data.data() + static_cast<std::size_t>(o) * out.plane();
    for (std::size_t i = 0; i < out.plane(); ++i)
      plane[i] = activate(plane[i] + bias[o], layer.activation, 0.0F);
  }
  return out;
}

FeatureMap max_pool(const FeatureMap& in, const BackboneLayer& layer) {
  const int k = layer.kernel;
  const int s = layer.stride;
  FeatureMap out(in.channels, layer.out.height, layer.out.width);
  for (int c = 0; c < in.channels; ++c) {
    for (int y = 0; y < out.height; ++y) {
      for (int x = 0; x < out.width; ++x) {
        float m = in.at(c, y * s, x * s);
        for (int ky = 0; ky < k; ++ky)
          for (int kx = 0; kx < k; ++kx) m = std::max(m, in.at(c, y * s + ky, x * s + kx));
        out.at(c, y, x) = m;
      }
    }
  }
  return out;
}

FeatureMap add(const FeatureMap& a, const FeatureMap& b) {
  assert(a.data.size() == b.data.size());
  FeatureMap out = a;
  for (std::size_t i = 0; i < out.data.size(); ++i) out.data[i] += b.data[i];
  return out;
}

void l2_normalize(std::span<float> v) {
  double sum = 0.0;
  for (const float x : v) sum += static_cast<double>(x) * x;
  const float scale = 1.0F / std::max(static_cast<float>(std::sqrt(sum)), kNormEpsilon);
  for (float& x : v) x *= scale;
}

void softmax(std::span<float> v) {
  if (v.empty()) return;
  const float max = *std::max_element(v.begin(), v.end());
  double sum = 0.0;
  for (float& x : v) {
    x = std::exp(x - max);
    sum += x;
  }
  const float inv = static_cast<float>(1.0 / sum);
  for (float& x : v) x *= inv;
}

std::vector<float> netvlad(const FeatureMap& features, std::span<const float> assign_weight,
                           std::span<const float> assign_bias, std::span<const float> centroids, int clusters,
                           bool normalize_input, FeatureMap* soft_assign) {
  const int d = features.channels;
  const auto n = static_cast<Eigen::Index>(features.plane());
  assert(assign_weight.size() == static_cast<std::size_t>(clusters) * d);
  assert(centroids.size() == static_cast<std::size_t>(clusters) * d);

  // X [D, N]: CHW storage is already "one column per location".
  RowMatrix x = ConstMatrixMap(features.data.data(), d, n);
  if (normalize_input) {
    for (Eigen::Index i = 0; i < n; ++i) {
      const float norm = x.col(i).norm();
      x.col(i) /= std::max(norm, kNormEpsilon);
    }
  }
  // Soft assignment A [K, N]: the 1x1 convolution w_k . x_i + b_k, softmax over k per location.
  RowMatrix a = ConstMatrixMap(assign_weight.data(), clusters, d) * x;
  const Eigen::Map<const Eigen::VectorXf> b(assign_bias.data(), clusters);
  Eigen::VectorXf column(clusters);
  for (Eigen::Index i = 0; i < n; ++i) {
    column = a.col(i) + b;
    softmax(std::span<float>(column.data(), static_cast<std::size_t>(clusters)));
    a.col(i) = column;
  }
  if (soft_assign != nullptr) {
    *soft_assign = FeatureMap(clusters, features.height, features.width);
    MatrixMap(soft_assign->data.data(), clusters, n) = a;
  }
  // V [K, D]: sum_i a_ki (x_i - c_k) = (A X^T)_k - (sum_i a_ki) c_k.
  RowMatrix v = a * x.transpose();
  const Eigen::VectorXf mass = a.rowwise().sum();
  const ConstMatrixMap c(centroids.data(), clusters, d);
  for (int k = 0; k < clusters; ++k) v.row(k) -= mass[k] * c.row(k);

  std::vector<float> out(v.data(), v.data() + v.size());  // row-major: index k * D + j
  for (int k = 0; k < clusters; ++k)
    l2_normalize(std::span<float>(out).subspan(static_cast<std::size_t>(k) * d, d));
  l2_normalize(out);
  return out;
}

std::vector<float> dense(std::span<const float> x, std::span<const float> weight, std::span<const float> bias,
                         int out_features, Activation activation, float negative_slope) {
  const auto in = static_cast<Eigen::Index>(x.size());
  assert(weight.size() == static_cast<std::size_t>(out_features) * x.size());
  std::vector<float> y(static_cast<std::size_t>(out_features));
  Eigen::Map<Eigen::VectorXf> y_map(y.data(), out_features);
  y_map.noalias() =
      ConstMatrixMap(weight.data(), out_features, in) * Eigen::Map<const Eigen::VectorXf>(x.data(), in);
  for (int o = 0; o < out_features; ++o) y[o] = activate(y[o] + bias[o], activation, negative_slope);
  return y;
}

std::vector<float> vectorise(const FeatureMap& in, Vectorisation how) {
  if (how == Vectorisation::kFlatten) return in.data;
  std::vector<float> out(static_cast<std::size_t>(in.channels));
  for (int c = 0; c < in.channels; ++c) {
    double sum = 0.0;
    for (std::size_t i = 0; i < in.plane(); ++i) sum += in.data[static_cast<std::size_t>(c) * in.plane() + i];
    out[c] = static_cast<float>(sum / static_cast<double>(in.plane()));
  }
  return out;
}

}  // namespace retrace::models::reference
