// Building odometry signal specs (recording::CanSignal) for the vehicles Retrace meets: presets for
// J1939 CCVS wheel-based speed and for a wheel-pulse counter, signals looked up by message and signal
// name in the vehicle maker's DBC file, and the [odometry] table of the vehicle config:
//
//   [odometry]
//   stale_timeout_ms = 500
//   dbc = "machine.dbc"                  # relative to the config file
//   [[odometry.signals]]
//   role = "wheel_speed"                 # or "yaw_rate"
//   kind = "dbc"                         # "j1939_ccvs", "j1939_vdc2", "dbc", "linear", "pulse_counter"
//   message = "WheelInfo"                # dbc (and pulse_counter from the DBC)
//   signal = "Speed"
//   interface = "can0"
//
// Units of a DBC signal are converted to SI from its unit string (km/h, m/s, mph, rad/s, deg/s);
// si_per_unit overrides that for other units.
#pragma once

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "drivers/can/dbc/dbc.h"
#include "drivers/can/odometry/odometry.h"
#include "drivers/recording/recording.h"
#include "platform/config.h"
#include "platform/result.h"

namespace retrace::drivers::odometry {

// J1939 CCVS (PGN 65265) wheel-based speed from `source_address`.
recording::CanSignal j1939_ccvs_preset(std::uint8_t source_address, const std::string& interface = "can0");
// J1939 VDC2 (PGN 61449) yaw rate from `source_address`.
recording::CanSignal j1939_vdc2_preset(std::uint8_t source_address, const std::string& interface = "can0");
// A wrapping wheel-pulse counter in `field` (factor and offset unused), `pulses_per_metre` pulses per
// metre travelled.
recording::CanSignal wheel_pulse_preset(const CanBitField& field, double pulses_per_metre,
                                        const std::string& interface = "can0");

// SI units per unit of `unit` for a speed or angular rate ("km/h" -> 1/3.6), or an error naming it.
platform::Result<double> si_per_unit(std::string_view unit);

// A "linear" signal of `role` from DBC message/signal names; the unit is converted to SI.
platform::Result<recording::CanSignal> signal_from_dbc(const dbc::Database& database,
                                                       std::string_view message, std::string_view signal,
                                                       const std::string& role,
                                                       const std::string& interface = "can0");

struct OdometryConfig {
  OdometryOptions options;
  std::vector<recording::CanSignal> signals;
};

// Reads the [odometry] table (see above); no signals leaves config.signals empty (a replay then
// takes the recording's). Errors name the file, line and key.
platform::Status load_options(const platform::ConfigTable& table, OdometryConfig& config);

}  // namespace retrace::drivers::odometry
