#include "pipeline/keyframe_selector.h"

namespace retrace::pipeline {

platform::Status load_options(const platform::ConfigTable& table, KeyframeOptions& options) {
  if (auto s = table.reject_unknown({"spacing_m"}); !s) return s;
  if (auto s = table.get("spacing_m", options.spacing_m); !s) return s;
  if (options.spacing_m <= 0) {
    return platform::make_error("{}: key '{}': expected a positive distance in metres", table.where("spacing_m"),
                                table.path("spacing_m"));
  }
  return {};
}

bool KeyframeSelector::offer(double s_m) {
  // Odometry from wheel speed never decreases; guard anyway so a glitch cannot stall selection.
  if (last_s_ && s_m - *last_s_ < options_.spacing_m && s_m >= *last_s_) return false;
  last_s_ = s_m;
  return true;
}

}  // namespace retrace::pipeline
