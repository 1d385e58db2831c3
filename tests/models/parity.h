// Shared by the tests that compare an engine or another runtime with the fp32 reference: the
// relative max error they bound (max |got - want| over max |want|, so a tolerance means the same
// for a descriptor of unit norm and for an unnormalised regressor output), presets and inputs.
#pragma once

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <span>
#include <string>

#include "models/network.h"
#include "tests/models/naive.h"

namespace retrace::models::testing {

inline double relative_max_error(std::span<const float> got, std::span<const float> want) {
  if (got.size() != want.size()) return INFINITY;
  double diff = 0.0;
  double scale = 0.0;
  for (std::size_t i = 0; i < want.size(); ++i) {
    diff = std::max(diff, std::abs(static_cast<double>(got[i]) - want[i]));
    scale = std::max(scale, std::abs(static_cast<double>(want[i])));
  }
  return diff / std::max(scale, 1e-30);
}

inline NetworkDescription preset(const std::string& spec) {
  auto n = network_preset(spec);
  EXPECT_TRUE(n) << n.message();
  return *n;
}

inline FeatureMap random_input(std::mt19937_64& rng, const NetworkDescription& n) {
  return naive::random_map(rng, n.backbone.input_channels, n.backbone.input_height, n.backbone.input_width);
}

}  // namespace retrace::models::testing
