// Keyframe selection by travelled distance: a frame becomes a keyframe when the vehicle has driven
// `spacing_m` since the last keyframe (odometry interpolated at the frame's timestamp). Standing
// still adds nothing to the database, and the network only runs on keyframes.
#pragma once

#include <optional>
#include <string>

#include "platform/config.h"

namespace retrace::pipeline {

struct KeyframeOptions {
  double spacing_m = 2.0;
};

platform::Status load_options(const platform::ConfigTable& table, KeyframeOptions& options);

class KeyframeSelector {
 public:
  explicit KeyframeSelector(KeyframeOptions options = {}) : options_(options) {}
  // True if a frame at travelled distance s_m is a keyframe; the first frame always is.
  bool offer(double s_m);
  std::optional<double> last_keyframe_s() const { return last_s_; }

 private:
  KeyframeOptions options_;
  std::optional<double> last_s_;
};

}  // namespace retrace::pipeline
