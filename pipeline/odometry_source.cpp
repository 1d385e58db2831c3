#include "pipeline/odometry_source.h"

#include <chrono>

namespace retrace::pipeline {

OdometrySource::OdometrySource(drivers::odometry::OdometryDecoder decoder, int inputs)
    : decoder_(std::move(decoder)), inputs_open_(inputs) {}

void OdometrySource::add(const drivers::CanFrame& frame, std::string_view interface) {
  std::lock_guard lock(mutex_);
  if (decoder_.add(frame, interface)) progressed_.notify_all();
}

void OdometrySource::finish_input() {
  std::lock_guard lock(mutex_);
  if (inputs_open_ > 0) --inputs_open_;
  progressed_.notify_all();
}

bool OdometrySource::covers(platform::TimeNs t_ns) const {
  if (inputs_open_ == 0) return true;
  const auto last = decoder_.last_speed_time();
  return last && *last >= t_ns;
}

platform::Result<double> OdometrySource::distance_at(platform::TimeNs t_ns, platform::TimeNs wait_ns) {
  std::unique_lock lock(mutex_);
  if (wait_ns < 0) {
    progressed_.wait(lock, [&] { return covers(t_ns); });
  } else {
    progressed_.wait_for(lock, std::chrono::nanoseconds(wait_ns), [&] { return covers(t_ns); });
  }
  return decoder_.distance_at(t_ns);
}

std::optional<double> OdometrySource::yaw_at(platform::TimeNs t_ns) const {
  std::lock_guard lock(mutex_);
  auto yaw = decoder_.yaw_at(t_ns);
  if (!yaw) return std::nullopt;
  return *yaw;
}

drivers::odometry::OdometryCounters OdometrySource::counters() const {
  std::lock_guard lock(mutex_);
  return decoder_.counters();
}

std::vector<drivers::odometry::StaleInterval> OdometrySource::stale_intervals() const {
  std::lock_guard lock(mutex_);
  return decoder_.stale_intervals();
}

double OdometrySource::total_distance_m() const {
  std::lock_guard lock(mutex_);
  return decoder_.total_distance_m();
}

}  // namespace retrace::pipeline
