#include "platform/geometry.h"

#include <algorithm>
#include <cmath>

namespace retrace::platform {

Pose Pose::from_matrix(const Eigen::Matrix4d& m) {
  Pose p;
  p.t = m.block<3, 1>(0, 3);
  p.q = Eigen::Quaterniond(Eigen::Matrix3d(m.block<3, 3>(0, 0))).normalized();
  return p;
}

Eigen::Matrix4d Pose::matrix() const {
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  m.block<3, 3>(0, 0) = q.toRotationMatrix();
  m.block<3, 1>(0, 3) = t;
  return m;
}

Pose Pose::inverse() const {
  Pose inv;
  inv.q = q.conjugate();
  inv.t = -(inv.q * t);
  return inv;
}

Pose Pose::operator*(const Pose& other) const {
  Pose out;
  out.q = (q * other.q).normalized();
  out.t = q * other.t + t;
  return out;
}

double rotation_angle(const Eigen::Quaterniond& a, const Eigen::Quaterniond& b) {
  const double d = std::abs(a.normalized().dot(b.normalized()));
  return 2.0 * std::acos(std::clamp(d, 0.0, 1.0));
}

Pose interpolate(const Pose& a, const Pose& b, double alpha) {
  Pose out;
  out.t = (1.0 - alpha) * a.t + alpha * b.t;
  out.q = a.q.slerp(alpha, b.q).normalized();  // Eigen's slerp takes the shorter arc
  return out;
}

Result<Trajectory> Trajectory::from_samples(std::vector<StampedPose> samples) {
  for (std::size_t i = 1; i < samples.size(); ++i) {
    if (samples[i].t_ns <= samples[i - 1].t_ns) {
      return make_error("trajectory sample {}: time {} ns is not after the previous sample ({} ns)", i,
                        samples[i].t_ns, samples[i - 1].t_ns);
    }
  }
  Trajectory trajectory;
  trajectory.samples_ = std::move(samples);
  return trajectory;
}

Result<Pose> Trajectory::at(TimeNs t_ns) const {
  if (samples_.empty()) return make_error("trajectory is empty");
  if (t_ns < samples_.front().t_ns || t_ns > samples_.back().t_ns) {
    return make_error("time {} ns is outside the trajectory [{}, {}] ns", t_ns, samples_.front().t_ns,
                      samples_.back().t_ns);
  }
  auto after = std::lower_bound(samples_.begin(), samples_.end(), t_ns,
                                [](const StampedPose& s, TimeNs t) { return s.t_ns < t; });
  if (after->t_ns == t_ns) return after->pose;
  auto before = std::prev(after);
  const double alpha = static_cast<double>(t_ns - before->t_ns) / static_cast<double>(after->t_ns - before->t_ns);
  return interpolate(before->pose, after->pose, alpha);
}

}  // namespace retrace::platform
