// Odometry signal presets, DBC look-ups and the [odometry] config table.
#include "drivers/can/odometry/signals.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <numbers>
#include <optional>

namespace retrace::drivers::odometry {

using platform::make_error;

namespace {

recording::CanSignal j1939_signal(const char* role, const char* kind, std::uint8_t source,
                                  const std::string& interface) {
  recording::CanSignal signal;
  signal.role = role;
  signal.kind = kind;
  signal.source_address = source;
  signal.interface = interface;
  return signal;
}

// Reads a bit field's keys (id, extended, start_bit, length, byte_order, signed, factor, offset).
platform::Status load_field(const platform::ConfigTable& t, CanBitField& field) {
  std::int64_t id = -1;
  std::int64_t start = -1;
  std::int64_t length = 0;
  std::string order = "intel";
  if (auto s = t.require("id", id); !s) return s;
  if (auto s = t.get("extended", field.extended); !s) return s;
  if (auto s = t.require("start_bit", start); !s) return s;
  if (auto s = t.require("length", length); !s) return s;
  if (auto s = t.get("byte_order", order); !s) return s;
  if (auto s = t.get("signed", field.is_signed); !s) return s;
  if (auto s = t.get("factor", field.factor); !s) return s;
  if (auto s = t.get("offset", field.offset); !s) return s;
  if (order != "intel" && order != "motorola") {
    return make_error("{}: key '{}': expected \"intel\" or \"motorola\", got \"{}\"", t.where("byte_order"),
                      t.path("byte_order"), order);
  }
  if (id < 0 || id > 0x1FFFFFFF) {
    return make_error("{}: key '{}': expected a CAN identifier 0..0x1FFFFFFF", t.where("id"), t.path("id"));
  }
  field.id = static_cast<std::uint32_t>(id);
  field.start_bit = static_cast<int>(std::clamp<std::int64_t>(start, -1, 64));
  field.length = static_cast<int>(std::clamp<std::int64_t>(length, 0, 65));
  field.big_endian = order == "motorola";
  if (auto v = validate(field); !v) return make_error("{}: {}", t.where(), v.message());
  return {};
}

platform::Status load_signal(const platform::ConfigTable& t, const dbc::Database* database,
                             recording::CanSignal& signal) {
  if (auto s = t.reject_unknown({"role", "kind", "interface", "source_address", "message", "signal",
                                 "si_per_unit", "id", "extended", "start_bit", "length", "byte_order",
                                 "signed", "factor", "offset", "pulses_per_metre"});
      !s) {
    return s;
  }
  std::string role;
  std::string kind;
  std::string interface = "can0";
  if (auto s = t.require("role", role); !s) return s;
  if (auto s = t.require("kind", kind); !s) return s;
  if (auto s = t.get("interface", interface); !s) return s;
  if (role != "wheel_speed" && role != "yaw_rate") {
    return make_error("{}: key '{}': expected \"wheel_speed\" or \"yaw_rate\", got \"{}\"", t.where("role"),
                      t.path("role"), role);
  }
  if (kind == "j1939_ccvs" || kind == "j1939_vdc2") {
    std::int64_t source = 0;
    if (auto s = t.get("source_address", source); !s) return s;
    if (source < 0 || source > 253) {
      return make_error("{}: key '{}': expected a J1939 source address 0..253", t.where("source_address"),
                        t.path("source_address"));
    }
    signal = j1939_signal(role.c_str(), kind.c_str(), static_cast<std::uint8_t>(source), interface);
  } else if (kind == "dbc" || (kind == "pulse_counter" && t.contains("message"))) {
    if (!database) {
      return make_error("{}: signal of kind '{}' needs a DBC file: expected key 'dbc' in the odometry table",
                        t.where("kind"), kind);
    }
    std::string message;
    std::string name;
    if (auto s = t.require("message", message); !s) return s;
    if (auto s = t.require("signal", name); !s) return s;
    if (kind == "pulse_counter") {
      auto found = database->find_signal(message, name);
      if (!found) return make_error("{}: {}", t.where("message"), found.message());
      signal = wheel_pulse_preset(found->field, 0, interface);
    } else {
      auto found = signal_from_dbc(*database, message, name, role, interface);
      // A unit the table does not know is fine when si_per_unit is given.
      if (!found && !t.contains("si_per_unit"))
        return make_error("{}: {}", t.where("message"), found.message());
      if (!found) {
        auto raw = database->find_signal(message, name);
        if (!raw) return make_error("{}: {}", t.where("message"), raw.message());
        signal.field = raw->field;
        signal.kind = "linear";
      } else {
        signal = std::move(found).value();
      }
    }
  } else if (kind == "linear" || kind == "pulse_counter") {
    if (auto s = load_field(t, signal.field); !s) return s;
    signal.kind = kind;
  } else {
    return make_error(
        "{}: key '{}': expected \"j1939_ccvs\", \"j1939_vdc2\", \"dbc\", \"linear\" or "
        "\"pulse_counter\", got \"{}\"",
        t.where("kind"), t.path("kind"), kind);
  }
  signal.role = role;
  signal.interface = interface;
  if (auto s = t.get("si_per_unit", signal.si_per_unit); !s) return s;
  if (signal.kind == "pulse_counter") {
    if (auto s = t.require("pulses_per_metre", signal.pulses_per_metre); !s) return s;
    if (signal.pulses_per_metre <= 0) {
      return make_error("{}: key '{}': expected a positive number of pulses per metre",
                        t.where("pulses_per_metre"), t.path("pulses_per_metre"));
    }
  }
  return {};
}

}  // namespace

recording::CanSignal j1939_ccvs_preset(std::uint8_t source_address, const std::string& interface) {
  return j1939_signal("wheel_speed", "j1939_ccvs", source_address, interface);
}

recording::CanSignal j1939_vdc2_preset(std::uint8_t source_address, const std::string& interface) {
  return j1939_signal("yaw_rate", "j1939_vdc2", source_address, interface);
}

recording::CanSignal wheel_pulse_preset(const CanBitField& field, double pulses_per_metre,
                                        const std::string& interface) {
  recording::CanSignal signal;
  signal.role = "wheel_speed";
  signal.kind = "pulse_counter";
  signal.interface = interface;
  signal.field = field;
  signal.pulses_per_metre = pulses_per_metre;
  return signal;
}

platform::Result<double> si_per_unit(std::string_view unit) {
  if (unit == "m/s") return 1.0;
  if (unit == "km/h" || unit == "kph" || unit == "kmh") return 1.0 / 3.6;
  if (unit == "mph") return 0.44704;
  if (unit == "rad/s") return 1.0;
  if (unit == "deg/s" || unit == "\u00b0/s") return std::numbers::pi / 180.0;
  return make_error(
      "unit '{}' is not a known speed or angular rate (m/s, km/h, mph, rad/s, deg/s); give "
      "si_per_unit",
      unit);
}

platform::Result<recording::CanSignal> signal_from_dbc(const dbc::Database& database,
                                                       std::string_view message, std::string_view signal,
                                                       const std::string& role,
                                                       const std::string& interface) {
  auto found = database.find_signal(message, signal);
  if (!found) return found.error();
  auto scale = si_per_unit(found->unit);
  if (!scale) {
    return make_error("{}:{}: signal '{}': {}", database.source, found->line, found->name, scale.message());
  }
  recording::CanSignal out;
  out.role = role;
  out.kind = "linear";
  out.interface = interface;
  out.field = found->field;
  out.si_per_unit = *scale;
  return out;
}

platform::Status load_options(const platform::ConfigTable& table, OdometryConfig& config) {
  if (auto s = table.reject_unknown({"stale_timeout_ms", "dbc", "signals"}); !s) return s;
  double stale_ms = platform::ns_to_ms(config.options.stale_timeout_ns);
  if (auto s = table.get("stale_timeout_ms", stale_ms); !s) return s;
  // At most a day: inf, nan or 1e300 ms do not fit the int64 nanoseconds below (undefined
  // behaviour; tests/fuzz/fuzz_pipeline_config reaches it).
  if (!(stale_ms > 0 && stale_ms <= 86'400'000.0)) {
    return make_error("{}: key '{}': expected a positive time in milliseconds, at most a day (86400000)",
                      table.where("stale_timeout_ms"), table.path("stale_timeout_ms"));
  }
  config.options.stale_timeout_ns = static_cast<platform::TimeNs>(stale_ms * 1e6);
  std::optional<dbc::Database> database;
  if (table.contains("dbc")) {
    std::string path;
    if (auto s = table.get("dbc", path); !s) return s;
    const std::filesystem::path relative(path);
    const auto resolved =
        relative.is_absolute() ? relative : std::filesystem::path(table.source()).parent_path() / relative;
    auto loaded = dbc::load(resolved.string());
    if (!loaded)
      return make_error("{}: key '{}': {}", table.where("dbc"), table.path("dbc"), loaded.message());
    database = std::move(loaded).value();
  }
  auto signals = table.tables("signals");
  if (!signals) return signals.error();
  config.signals.clear();
  for (const auto& t : *signals) {
    recording::CanSignal signal;
    if (auto s = load_signal(t, database ? &*database : nullptr, signal); !s) return s;
    config.signals.push_back(std::move(signal));
  }
  // The decoder's own checks (one wheel_speed, ...) with the table's location. No signals at all is
  // fine: a replay takes the recording's own.
  if (config.signals.empty()) return {};
  if (auto decoder = OdometryDecoder::create(config.signals, config.options); !decoder) {
    return make_error("{}: {}", table.where(), decoder.message());
  }
  return {};
}

}  // namespace retrace::drivers::odometry
