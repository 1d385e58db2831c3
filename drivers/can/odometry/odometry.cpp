// Odometry decoder: J1939 wheel speed and yaw rate into distance, speed and yaw at any timestamp.
#include "drivers/can/odometry/odometry.h"

#include <algorithm>
#include <cmath>

#include "drivers/can/odometry/j1939.h"

namespace retrace::drivers::odometry {

using platform::make_error;
using platform::TimeNs;

namespace {

// Checks a signal's kind against those its role accepts, and the bit field of the bit-field kinds.
platform::Status check_signal(const recording::CanSignal& signal, const char* j1939_kind,
                              bool counter_allowed) {
  const bool bit_field = signal.kind == "linear" || (counter_allowed && signal.kind == "pulse_counter");
  if (signal.kind != j1939_kind && !bit_field) {
    return make_error("odometry: {} signal kind '{}' is not supported (expected {}, linear{})", signal.role,
                      signal.kind, j1939_kind, counter_allowed ? " or pulse_counter" : "");
  }
  if (!bit_field) return {};
  if (auto v = validate(signal.field); !v) {
    return make_error("odometry: {} signal (frame 0x{:X}): {}", signal.role, signal.field.id, v.message());
  }
  if (signal.kind == "pulse_counter") {
    if (signal.pulses_per_metre <= 0 || !std::isfinite(signal.pulses_per_metre)) {
      return make_error("odometry: pulse_counter signal: pulses_per_metre must be positive, got {}",
                        signal.pulses_per_metre);
    }
    if (signal.field.length > 32 || signal.field.is_signed) {
      return make_error(
          "odometry: pulse_counter signal: expected an unsigned counter of at most 32 bits, got "
          "{} {} bits",
          signal.field.is_signed ? "signed" : "unsigned", signal.field.length);
    }
  } else if (signal.si_per_unit == 0 || !std::isfinite(signal.si_per_unit)) {
    return make_error("odometry: {} signal: si_per_unit must be a non-zero number", signal.role);
  }
  return {};
}

bool matches(const recording::CanSignal& signal, const CanFrame& frame, std::string_view interface) {
  if (interface != signal.interface) return false;
  if (signal.kind == "j1939_ccvs" || signal.kind == "j1939_vdc2") {
    const std::uint32_t pgn = signal.kind == "j1939_ccvs" ? j1939::kPgnCcvs : j1939::kPgnVdc2;
    return frame.extended && j1939::pgn_of(frame.id) == pgn &&
           j1939::source_of(frame.id) == signal.source_address;
  }
  return frame.extended == signal.field.extended && frame.id == signal.field.id;
}

}  // namespace

platform::Result<OdometryDecoder> OdometryDecoder::create(const std::vector<recording::CanSignal>& signals,
                                                          const OdometryOptions& options) {
  if (options.stale_timeout_ns <= 0) return make_error("odometry: stale_timeout_ns must be positive");
  OdometryDecoder decoder;
  decoder.options_ = options;
  bool have_speed = false;
  for (const auto& signal : signals) {
    if (signal.role == "wheel_speed") {
      if (have_speed) return make_error("odometry: more than one wheel_speed signal");
      if (auto s = check_signal(signal, "j1939_ccvs", true); !s) return s.error();
      decoder.speed_signal_ = signal;
      decoder.speed_.measured_integral = signal.kind == "pulse_counter";
      have_speed = true;
    } else if (signal.role == "yaw_rate") {
      if (decoder.yaw_signal_) return make_error("odometry: more than one yaw_rate signal");
      if (auto s = check_signal(signal, "j1939_vdc2", false); !s) return s.error();
      decoder.yaw_signal_ = signal;
    } else {
      return make_error("odometry: unknown signal role '{}' (expected wheel_speed or yaw_rate)", signal.role);
    }
  }
  if (!have_speed) return make_error("odometry: no wheel_speed signal configured");
  return decoder;
}

bool OdometryDecoder::add(const CanFrame& frame, std::string_view interface) {
  if (frame.error || frame.remote) return false;
  if (matches(speed_signal_, frame, interface))
    return add_to(speed_, speed_signal_, frame, counters_.speed_frames);
  if (yaw_signal_ && matches(*yaw_signal_, frame, interface)) {
    return add_to(yaw_, *yaw_signal_, frame, counters_.yaw_frames);
  }
  return false;
}

bool OdometryDecoder::add_to(Channel& channel, const recording::CanSignal& signal, const CanFrame& frame,
                             std::uint64_t& used) {
  std::optional<double> value;
  std::optional<std::uint64_t> count;
  if (signal.kind == "j1939_ccvs") {
    value = j1939::decode_ccvs_speed_mps(frame);
  } else if (signal.kind == "j1939_vdc2") {
    value = j1939::decode_vdc2_yaw_rate(frame);
  } else if (signal.kind == "linear") {
    value = decode(signal.field, frame);
    if (value) *value *= signal.si_per_unit;
  } else {
    count = extract_raw(signal.field, frame);
    if (count) value = 0;
  }
  if (!value) {
    ++counters_.not_available;
    return false;
  }
  if (!channel.t.empty() && frame.t_ns <= channel.t.back()) {
    ++counters_.out_of_order;
    return false;
  }
  if (!count) {
    push(channel, frame.t_ns, *value);
  } else {
    // The counter wraps at 2^length; the difference modulo that is right as long as fewer than
    // 2^length pulses pass between two frames (a 16-bit counter at 100 pulses/m and 10 Hz: 6.5 km/s).
    const std::uint64_t modulus = std::uint64_t{1} << signal.field.length;
    double distance = 0;
    if (!channel.t.empty()) {
      const std::uint64_t delta = (*count + modulus - last_count_) % modulus;
      const double step = static_cast<double>(delta) / signal.pulses_per_metre;
      distance = channel.integral.back() + step;
      value = step / platform::ns_to_seconds(frame.t_ns - channel.t.back());
    }
    last_count_ = *count;
    push(channel, frame.t_ns, *value, distance);
  }
  ++used;
  return true;
}

void OdometryDecoder::push(Channel& channel, TimeNs t_ns, double value, std::optional<double> measured) {
  double integral = 0;
  if (!channel.t.empty()) {
    const TimeNs gap = t_ns - channel.t.back();
    if (gap > options_.stale_timeout_ns) stale_.push_back({channel.role, channel.t.back(), t_ns});
    integral = channel.integral.back() + 0.5 * (channel.value.back() + value) * platform::ns_to_seconds(gap);
  }
  if (measured) integral = *measured;
  channel.t.push_back(t_ns);
  channel.value.push_back(value);
  channel.integral.push_back(integral);
}

std::optional<OdometryDecoder::Interpolated> OdometryDecoder::sample(const Channel& channel,
                                                                     TimeNs t_ns) const {
  if (channel.t.empty() || t_ns < channel.t.front()) return std::nullopt;
  if (t_ns >= channel.t.back()) {
    const TimeNs past = t_ns - channel.t.back();
    if (past > options_.stale_timeout_ns) return std::nullopt;
    return Interpolated{channel.value.back(),
                        channel.integral.back() + channel.value.back() * platform::ns_to_seconds(past)};
  }
  // First sample strictly after t_ns; the one before it is at or before t_ns.
  const auto after = static_cast<std::size_t>(std::upper_bound(channel.t.begin(), channel.t.end(), t_ns) -
                                              channel.t.begin());
  const std::size_t before = after - 1;
  const double dt = platform::ns_to_seconds(channel.t[after] - channel.t[before]);
  const double tau = platform::ns_to_seconds(t_ns - channel.t[before]);
  if (channel.measured_integral) {
    // A pulse counter measures distance at the samples; in between, the segment's mean speed holds.
    return Interpolated{channel.value[after], channel.integral[before] + channel.value[after] * tau};
  }
  const double v0 = channel.value[before];
  const double slope = (channel.value[after] - v0) / dt;
  return Interpolated{v0 + slope * tau, channel.integral[before] + v0 * tau + 0.5 * slope * tau * tau};
}

const StaleInterval* OdometryDecoder::gap_at(const std::string& role, TimeNs t_ns) const {
  for (const auto& gap : stale_) {
    if (gap.role == role && t_ns > gap.from_ns + options_.stale_timeout_ns && t_ns < gap.to_ns) return &gap;
  }
  return nullptr;
}

platform::Result<OdometrySample> OdometryDecoder::at(TimeNs t_ns) const {
  const auto speed = sample(speed_, t_ns);
  if (!speed) {
    if (speed_.t.empty()) return make_error("odometry: no wheel-speed frame received yet (t = {} ns)", t_ns);
    if (t_ns < speed_.t.front()) {
      return make_error("odometry: t = {} ns is before the first wheel-speed frame ({} ns)", t_ns,
                        speed_.t.front());
    }
    return make_error("odometry: wheel speed is stale at t = {} ns: last frame at {} ns, timeout {} ms", t_ns,
                      speed_.t.back(), platform::ns_to_ms(options_.stale_timeout_ns));
  }
  OdometrySample out;
  out.distance_m = speed->integral;
  out.speed_mps = speed->value;
  out.stale = gap_at(speed_.role, t_ns) != nullptr;
  if (const auto yaw = sample(yaw_, t_ns)) out.yaw_rad = yaw->integral;
  return out;
}

platform::Result<double> OdometryDecoder::distance_at(TimeNs t_ns) const {
  auto s = at(t_ns);
  if (!s) return s.error();
  if (const auto* gap = gap_at(speed_.role, t_ns)) {
    return make_error("odometry: wheel speed is stale at t = {} ns: no frame between {} ns and {} ns", t_ns,
                      gap->from_ns, gap->to_ns);
  }
  return s->distance_m;
}

platform::Result<double> OdometryDecoder::speed_at(TimeNs t_ns) const {
  auto s = at(t_ns);
  if (!s) return s.error();
  if (const auto* gap = gap_at(speed_.role, t_ns)) {
    return make_error("odometry: wheel speed is stale at t = {} ns: no frame between {} ns and {} ns", t_ns,
                      gap->from_ns, gap->to_ns);
  }
  return s->speed_mps;
}

platform::Result<double> OdometryDecoder::yaw_at(TimeNs t_ns) const {
  if (!yaw_signal_) return make_error("odometry: no yaw_rate signal configured");
  const auto yaw = sample(yaw_, t_ns);
  if (!yaw) {
    if (yaw_.t.empty()) return make_error("odometry: no yaw-rate frame received yet (t = {} ns)", t_ns);
    if (t_ns < yaw_.t.front()) {
      return make_error("odometry: t = {} ns is before the first yaw-rate frame ({} ns)", t_ns,
                        yaw_.t.front());
    }
    return make_error("odometry: yaw rate is stale at t = {} ns: last frame at {} ns", t_ns, yaw_.t.back());
  }
  if (const auto* gap = gap_at(yaw_.role, t_ns)) {
    return make_error("odometry: yaw rate is stale at t = {} ns: no frame between {} ns and {} ns", t_ns,
                      gap->from_ns, gap->to_ns);
  }
  return yaw->integral;
}

bool OdometryDecoder::speed_stale_at(TimeNs now_ns) const {
  return speed_.t.empty() || now_ns - speed_.t.back() > options_.stale_timeout_ns;
}

std::optional<TimeNs> OdometryDecoder::last_speed_time() const {
  if (speed_.t.empty()) return std::nullopt;
  return speed_.t.back();
}

std::optional<TimeNs> OdometryDecoder::first_speed_time() const {
  if (speed_.t.empty()) return std::nullopt;
  return speed_.t.front();
}

}  // namespace retrace::drivers::odometry
