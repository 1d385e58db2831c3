#include "models/pose_scaling.h"

#include <cmath>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "models/json_util.h"

namespace retrace::models {

using nlohmann::json;
using platform::make_error;

platform::Status validate(const PoseScaling& s) {
  if (!std::isfinite(s.scaled_min) || !std::isfinite(s.scaled_max) || !(s.scaled_max > s.scaled_min)) {
    return make_error("pose_scaling: expected finite scaled_min < scaled_max, found [{}, {}]", s.scaled_min,
                      s.scaled_max);
  }
  for (std::size_t i = 0; i < s.min.size(); ++i) {
    if (!std::isfinite(s.min[i]) || !std::isfinite(s.max[i]) || !(s.max[i] > s.min[i])) {
      return make_error("pose_scaling.max[{}]: expected a finite range with max > min, found [{}, {}]",
                        kPoseComponents[i], s.min[i], s.max[i]);
    }
  }
  return {};
}

PoseVector scale_pose(const PoseScaling& s, const PoseVector& raw) {
  PoseVector out{};
  for (std::size_t i = 0; i < raw.size(); ++i) {
    // std::lerp is exact at both ends, so min and max land exactly on scaled_min and scaled_max.
    out[i] = std::lerp(s.scaled_min, s.scaled_max, (raw[i] - s.min[i]) / (s.max[i] - s.min[i]));
  }
  return out;
}

PoseVector unscale_pose(const PoseScaling& s, const PoseVector& scaled) {
  PoseVector out{};
  for (std::size_t i = 0; i < scaled.size(); ++i) {
    out[i] = std::lerp(s.min[i], s.max[i], (scaled[i] - s.scaled_min) / (s.scaled_max - s.scaled_min));
  }
  return out;
}

platform::Result<platform::Pose> pose_from_outputs(const PoseScaling& scaling,
                                                   const std::array<float, 7>& outputs) {
  PoseVector scaled{};
  for (std::size_t i = 0; i < outputs.size(); ++i) scaled[i] = outputs[i];
  const PoseVector raw = unscale_pose(scaling, scaled);
  platform::Pose pose;
  pose.t = Eigen::Vector3d(raw[0], raw[1], raw[2]);
  Eigen::Quaterniond q(raw[6], raw[3], raw[4], raw[5]);  // Eigen's constructor takes (w, x, y, z)
  const double norm = q.norm();
  if (!std::isfinite(norm) || norm < 1e-9) {
    return make_error(
        "pose regressor output: quaternion (qx qy qz qw) = ({} {} {} {}) has norm {}, cannot be "
        "normalised",
        raw[3], raw[4], raw[5], raw[6], norm);
  }
  q.coeffs() /= norm;
  pose.q = q;
  return pose;
}

PoseVector pose_to_vector(const platform::Pose& pose) {
  const double sign = pose.q.w() + pose.q.y() >= 0 ? 1.0 : -1.0;
  return {pose.t.x(), pose.t.y(), pose.t.z(), sign * pose.q.x(), sign * pose.q.y(), sign * pose.q.z(),
          sign * pose.q.w()};
}

std::string to_json(const PoseScaling& s) {
  json j = {{"components", kPoseComponents},
            {"min", s.min},
            {"max", s.max},
            {"scaled_min", s.scaled_min},
            {"scaled_max", s.scaled_max}};
  return detail::dump_json(j);
}

platform::Result<PoseScaling> pose_scaling_from_json(std::string_view text) {
  auto parsed = detail::parse_json(text, 3, "pose_scaling");
  if (!parsed) return parsed.error();
  detail::FieldReader r(*parsed, "pose_scaling");
  r.allow_only({"components", "min", "max", "scaled_min", "scaled_max"});
  PoseScaling s;
  // The component list is stored so the file states its own order; anything else is refused
  // rather than reordered, because a regressor trained on another order would be wrong anyway.
  if (const json* c = r.array("components")) {
    bool same = c->size() == kPoseComponents.size();
    for (std::size_t i = 0; same && i < c->size(); ++i) {
      same = (*c)[i].is_string() && (*c)[i].get_ref<const std::string&>() == kPoseComponents[i];
    }
    if (!same)
      r.fail_field("components", "expected [\"tx\", \"ty\", \"tz\", \"qx\", \"qy\", \"qz\", \"qw\"]");
  }
  for (const char* key : {"min", "max"}) {
    const json* a = r.array(key);
    if (a == nullptr) continue;
    if (a->size() != 7) {
      r.fail_field(key, fmt::format("expected 7 numbers, found {}", a->size()));
      continue;
    }
    PoseVector& out = std::string_view(key) == "min" ? s.min : s.max;
    for (std::size_t i = 0; i < 7; ++i) {
      if (!(*a)[i].is_number()) {
        r.fail_field(fmt::format("{}[{}]", key, kPoseComponents[i]), "expected a number");
        break;
      }
      out[i] = (*a)[i].get<double>();
    }
  }
  s.scaled_min = r.number_or("scaled_min", 0.0);
  s.scaled_max = r.number_or("scaled_max", 1.0);
  if (auto st = r.status(); !st) return st.error();
  if (auto st = validate(s); !st) return st.error();
  return s;
}

platform::Pose opposite_view_pose(const platform::Pose& regressed_T_query_positive,
                                  const Eigen::Vector3d& up_cam) {
  platform::Pose pose = regressed_T_query_positive;
  pose.q = Eigen::Quaterniond(Eigen::AngleAxisd(M_PI, up_cam.normalized()));
  return pose;
}

Eigen::Vector3d up_in_camera(const platform::Pose& T_vehicle_cam) {
  return T_vehicle_cam.q.conjugate() * Eigen::Vector3d::UnitZ();
}

}  // namespace retrace::models
