// Odometry decoder: turns the CAN frames of the configured signals (recording.yaml's can.signals, or
// the vehicle config: J1939 CCVS/VDC2, a scaled DBC bit field, or a wheel-pulse counter; see
// signals.h for building them) into travelled distance s (metres along the run), speed, and dead-reckoned
// yaw, each queryable at any timestamp so a camera frame gets the odometry of its own instant.
//
// Distance is the integral of the wheel-based speed taken as piecewise linear between frames, i.e.
// trapezoid integration at the samples and the exact integral of the linear interpolation between
// them, so distance_at() is continuous and agrees with the trapezoid sum at every sample. Yaw is the
// same integral of the yaw rate, starting at 0 at the first yaw-rate frame.
//
// A signal is stale when no valid frame came for longer than OdometryOptions::stale_timeout_ns:
// gaps inside the data are recorded as StaleIntervals (the distance across them is still the
// trapezoid guess, and reported), and queries past the last frame by more than the timeout fail.
//
// Thread-safety: none; one thread (the CAN thread) owns a decoder. Callers that query from other
// threads guard it with their own mutex.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "drivers/can/can_bus.h"
#include "drivers/recording/recording.h"
#include "platform/clock.h"
#include "platform/result.h"

namespace retrace::drivers::odometry {

struct OdometryOptions {
  // Longest gap between two valid speed (or yaw-rate) frames before the signal counts as stale.
  // CCVS is broadcast every 100 ms, so 0.5 s means several frames in a row were lost.
  platform::TimeNs stale_timeout_ns = 500 * platform::kNsPerMs;
};

struct StaleInterval {
  std::string role;              // "wheel_speed" or "yaw_rate"
  platform::TimeNs from_ns = 0;  // the last valid frame before the gap
  platform::TimeNs to_ns = 0;    // the first valid frame after it
};

struct OdometrySample {
  double distance_m = 0;
  double speed_mps = 0;
  std::optional<double> yaw_rad;  // nullopt without a yaw-rate signal or outside its span
  bool stale = false;             // the wheel-speed signal is stale at this time
};

struct OdometryCounters {
  std::uint64_t speed_frames = 0;   // valid wheel-speed frames used
  std::uint64_t yaw_frames = 0;     // valid yaw-rate frames used
  std::uint64_t not_available = 0;  // frames of a signal whose value was error / not available
  std::uint64_t out_of_order = 0;   // frames not after the previous one of their signal (ignored)
};

class OdometryDecoder {
 public:
  // `signals` needs exactly one "wheel_speed" signal and at most one "yaw_rate" signal.
  static platform::Result<OdometryDecoder> create(const std::vector<recording::CanSignal>& signals,
                                                  const OdometryOptions& options = {});

  // Feeds one frame received on `interface`, in time order. Frames of no configured signal are
  // ignored. Returns true if the frame carried a value that was used.
  bool add(const CanFrame& frame, std::string_view interface = "can0");

  // Odometry at t_ns. Fails before the first speed frame, and after the last one by more than the
  // stale timeout (then the last speed is held up to the timeout, which covers a frame that arrives
  // just after the CAN sample it is compared with).
  platform::Result<OdometrySample> at(platform::TimeNs t_ns) const;
  // Like at(), but also fails when the speed signal is stale at t_ns, naming the gap.
  platform::Result<double> distance_at(platform::TimeNs t_ns) const;
  platform::Result<double> speed_at(platform::TimeNs t_ns) const;
  platform::Result<double> yaw_at(platform::TimeNs t_ns) const;

  // Whether the wheel-speed signal is stale at `now_ns` (no frame for longer than the timeout, or
  // none yet). A live pipeline calls this with the current time to raise the alarm.
  bool speed_stale_at(platform::TimeNs now_ns) const;

  // Distance at the last speed frame, and that frame's time (nullopt before any).
  double total_distance_m() const { return speed_.integral.empty() ? 0.0 : speed_.integral.back(); }
  std::optional<platform::TimeNs> last_speed_time() const;
  std::optional<platform::TimeNs> first_speed_time() const;

  const std::vector<StaleInterval>& stale_intervals() const { return stale_; }
  const OdometryCounters& counters() const { return counters_; }
  const OdometryOptions& options() const { return options_; }

 private:
  // One signal's samples and the running integral of its value.
  struct Channel {
    std::string role;
    std::vector<platform::TimeNs> t;
    std::vector<double> value;
    std::vector<double> integral;
    // The integral is measured (a pulse counter), not integrated; value[i] is then the mean speed
    // over (t[i-1], t[i]].
    bool measured_integral = false;
  };
  struct Interpolated {
    double value = 0;
    double integral = 0;
  };

  OdometryDecoder() = default;
  void push(Channel& channel, platform::TimeNs t_ns, double value,
            std::optional<double> measured = std::nullopt);
  // Decodes a frame of `signal` into `channel`; false (and counted) when it carried no usable value.
  bool add_to(Channel& channel, const recording::CanSignal& signal, const CanFrame& frame,
              std::uint64_t& used);
  // Value and integral at t_ns, holding the last value past the end; nullopt before the first sample
  // or after the last by more than the stale timeout.
  std::optional<Interpolated> sample(const Channel& channel, platform::TimeNs t_ns) const;
  const StaleInterval* gap_at(const std::string& role, platform::TimeNs t_ns) const;

  OdometryOptions options_;
  Channel speed_{"wheel_speed", {}, {}, {}, false};
  Channel yaw_{"yaw_rate", {}, {}, {}, false};
  std::uint64_t last_count_ = 0;  // the pulse counter's last raw value
  recording::CanSignal speed_signal_;
  std::optional<recording::CanSignal> yaw_signal_;
  std::vector<StaleInterval> stale_;
  OdometryCounters counters_;
};

}  // namespace retrace::drivers::odometry
