// The bare oneDNN int8 floor of `retrace bench encode`: the layers of the network's backbone graph
// (models/backbone_graph.h) at its input size: every conv with its stride, padding and groups
// (MobileNetV2's depthwise convs included), u8 activations, s8 per-channel weights, layouts chosen
// by oneDNN, ReLU / ReLU6 fused, u8 max-pools, the shortcut adds as plain u8 binary adds; then the
// NetVLAD-size projection FC (K*D -> D_out) in int8, on random weights. No NetVLAD, no zero points,
// no requantization logic of our own: the speed an int8 engine with the same layers can approach,
// measured in the same run as the engines.
#pragma once

#include <memory>
#include <string>

#include "models/network.h"
#include "platform/result.h"

namespace retrace::tools::bench {

class Int8Floor {
 public:
  virtual ~Int8Floor() = default;
  virtual void run_backbone() = 0;
  virtual void run_projection() = 0;  // no-op when the network has no projection
  virtual std::string describe() const = 0;
};

// Threads: OpenMP, set by the caller (omp_set_num_threads) before each run.
platform::Result<std::unique_ptr<Int8Floor>> make_int8_floor(const models::NetworkDescription& network);

}  // namespace retrace::tools::bench
