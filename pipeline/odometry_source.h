// OdometrySource: the odometry decoder shared between the CAN threads that feed it and the capture
// thread (or, stepped, the caller) that asks it for the travelled distance at a frame's timestamp.
//
// A frame's distance is interpolated between the speed samples around it, so it is only final once
// a speed sample at or after the frame's time has arrived. distance_at() therefore waits (bounded)
// for that sample or for the end of the CAN input: in replay as fast as possible the CAN thread may
// lag the camera thread, and waiting makes keyframe selection independent of thread timing, which
// is what makes two runs give identical events. Live, the wait is at most one CAN period.
//
// Thread-safety: every member may be called from any thread (one mutex).
#pragma once

#include <condition_variable>
#include <mutex>
#include <string_view>

#include "drivers/can/can_bus.h"
#include "drivers/can/odometry/odometry.h"
#include "platform/clock.h"
#include "platform/result.h"

namespace retrace::pipeline {

class OdometrySource {
 public:
  // `inputs`: how many CAN streams feed it; the input has ended when each called finish_input().
  OdometrySource(drivers::odometry::OdometryDecoder decoder, int inputs);

  void add(const drivers::CanFrame& frame, std::string_view interface);
  void finish_input();

  // Travelled distance at t_ns, once the speed signal covers t_ns or the input ended, waiting at
  // most wait_ns (negative: no limit). Fails when the signal is stale or absent at t_ns.
  platform::Result<double> distance_at(platform::TimeNs t_ns, platform::TimeNs wait_ns);
  // The dead-reckoned yaw at t_ns (no waiting: ask after distance_at); nullopt without a yaw-rate
  // signal or outside its span.
  std::optional<double> yaw_at(platform::TimeNs t_ns) const;

  // A copy of the decoder's counters and stale intervals, for the run summary.
  drivers::odometry::OdometryCounters counters() const;
  std::vector<drivers::odometry::StaleInterval> stale_intervals() const;
  double total_distance_m() const;

 private:
  bool covers(platform::TimeNs t_ns) const;  // mutex held

  mutable std::mutex mutex_;
  std::condition_variable progressed_;
  drivers::odometry::OdometryDecoder decoder_;  // guarded by mutex_
  int inputs_open_;                             // guarded by mutex_
};

}  // namespace retrace::pipeline
