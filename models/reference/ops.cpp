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

FeatureMap conv3x3(const FeatureMap& in, std::span<const float> weight, std::span<const float> bias,
                   int out_channels, bool relu) {
  const int c_in = in.channels;
  const int h = in.height;
  const int w = in.width;
  assert(weight.size() == static_cast<std::size_t>(out_channels) * c_in * 9);
  assert(bias.size() == static_cast<std::size_t>(out_channels));
  FeatureMap out(out_channels, h, w);
  const int patch = c_in * 9;
  const int band_rows =
      std::clamp(static_cast<int>(kIm2colBudget / (static_cast<std::size_t>(patch) * std::max(w, 1))), 1, h);

  // Weight [O, C*9]: row o is OIHW flattened, so column index is c*9 + ky*3 + kx, which is the
  // row order of the column matrix below.
  const ConstMatrixMap w_mat(weight.data(), out_channels, patch);
  MatrixMap out_mat(out.data.data(), out_channels, static_cast<Eigen::Index>(h) * w);
  RowMatrix cols(patch, static_cast<Eigen::Index>(band_rows) * w);

  for (int y0 = 0; y0 < h; y0 += band_rows) {
    const int rows = std::min(band_rows, h - y0);
    const Eigen::Index n = static_cast<Eigen::Index>(rows) * w;
    for (int c = 0; c < c_in; ++c) {
      for (int ky = 0; ky < 3; ++ky) {
        for (int kx = 0; kx < 3; ++kx) {
          float* dst = cols.row(c * 9 + ky * 3 + kx).data();
          for (int y = 0; y < rows; ++y) {
            const int sy = y0 + y + ky - 1;
            for (int x = 0; x < w; ++x) {
              const int sx = x + kx - 1;
              const bool inside = sy >= 0 && sy < h && sx >= 0 && sx < w;
              dst[y * w + x] = inside ? in.at(c, sy, sx) : 0.0F;
            }
          }
        }
      }
    }
    auto block = out_mat.middleCols(static_cast<Eigen::Index>(y0) * w, n);
    block.noalias() = w_mat * cols.leftCols(n);
  }
  for (int o = 0; o < out_channels; ++o) {
    float* plane = out.data.data() + static_cast<std::size_t>(o) * out.plane();
    for (std::size_t i = 0; i < out.plane(); ++i) {
      const float v = plane[i] + bias[o];
      plane[i] = relu ? std::max(v, 0.0F) : v;
    }
  }
  return out;
}

FeatureMap max_pool_2x2(const FeatureMap& in) {
  FeatureMap out(in.channels, in.height / 2, in.width / 2);
  for (int c = 0; c < in.channels; ++c) {
    for (int y = 0; y < out.height; ++y) {
      for (int x = 0; x < out.width; ++x) {
        out.at(c, y, x) = std::max(std::max(in.at(c, 2 * y, 2 * x), in.at(c, 2 * y, 2 * x + 1)),
                                   std::max(in.at(c, 2 * y + 1, 2 * x), in.at(c, 2 * y + 1, 2 * x + 1)));
      }
    }
  }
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
  for (int o = 0; o < out_features; ++o) {
    float v = y[o] + bias[o];
    if (activation == Activation::relu) v = std::max(v, 0.0F);
    if (activation == Activation::leaky_relu && v < 0.0F) v *= negative_slope;
    y[o] = v;
  }
  return y;
}

std::vector<float> vectorise(const FeatureMap& in, Vectorisation how) {
  if (how == Vectorisation::flatten) return in.data;
  std::vector<float> out(static_cast<std::size_t>(in.channels));
  for (int c = 0; c < in.channels; ++c) {
    double sum = 0.0;
    for (std::size_t i = 0; i < in.plane(); ++i) sum += in.data[static_cast<std::size_t>(c) * in.plane() + i];
    out[c] = static_cast<float>(sum / static_cast<double>(in.plane()));
  }
  return out;
}

}  // namespace retrace::models::reference
