// FeatureMap: the float CHW tensor (one image, no batch dimension) that every engine takes as
// input and hands out as intermediate results. Vectors are FeatureMaps of shape [n, 1, 1], so a
// descriptor and a conv activation can sit in the same map of intermediates.
#pragma once

#include <cstddef>
#include <map>
#include <string>
#include <vector>

namespace retrace::models {

struct FeatureMap {
  int channels = 0;
  int height = 0;
  int width = 0;
  std::vector<float> data;  // channels * height * width, index (c * height + y) * width + x

  FeatureMap() = default;
  FeatureMap(int c, int h, int w)
      : channels(c), height(h), width(w), data(static_cast<std::size_t>(c) * h * w, 0.0F) {}
  static FeatureMap vector(std::vector<float> values) {
    FeatureMap m;
    m.channels = static_cast<int>(values.size());
    m.height = m.width = 1;
    m.data = std::move(values);
    return m;
  }

  std::size_t size() const { return data.size(); }
  std::size_t plane() const { return static_cast<std::size_t>(height) * width; }
  float& at(int c, int y, int x) { return data[(static_cast<std::size_t>(c) * height + y) * width + x]; }
  float at(int c, int y, int x) const { return data[(static_cast<std::size_t>(c) * height + y) * width + x]; }
};

// Named intermediate results of one forward pass ("backbone.conv1_1", "netvlad.soft_assign", ...),
// filled only when the caller asks for them (int8 calibration, debugging).
using Intermediates = std::map<std::string, FeatureMap>;

}  // namespace retrace::models
