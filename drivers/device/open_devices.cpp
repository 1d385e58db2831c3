// Reads the [cameras] and [can] sections of a vehicle config and opens the devices they name,
// through the tables of device_kinds.h.
#include "drivers/device/open_devices.h"

#include <algorithm>

#include "drivers/device/device_kinds.h"
#include "drivers/replay/replay_clock.h"
#include "platform/log.h"

namespace retrace::drivers::device {
namespace {

using platform::ConfigTable;
using platform::make_error;
using platform::TimeNs;

std::string join(const std::vector<std::string>& items) {
  std::string out;
  for (const auto& item : items) out += (out.empty() ? "" : ", ") + item;
  return out;
}

template <typename Kind>
std::vector<std::string> compiled_in(std::span<const Kind> table) {
  std::vector<std::string> kinds;
  for (const auto& entry : table) {
    if (entry.compiled_in) kinds.emplace_back(entry.kind);
  }
  return kinds;
}

template <typename Kind>
const Kind* find_kind(std::span<const Kind> table, std::string_view kind) {
  for (const auto& entry : table) {
    if (entry.kind == kind) return &entry;
  }
  return nullptr;
}

// The `kind` of a section, required and one compiled in, then its options.
template <typename Kind>
platform::Result<DeviceSection> load_section(std::span<const Kind> table, const ConfigTable& t,
                                             const LoadContext& context, std::string_view what) {
  std::string kind;
  if (auto s = t.require("kind", kind); !s) return s.error();
  const Kind* entry = find_kind(table, kind);
  if (entry == nullptr || !entry->compiled_in) {
    return make_error(
        "{}: key '{}': {} kind \"{}\" is {}; kinds compiled in: {}", t.where("kind"), t.path("kind"), what,
        kind, entry != nullptr ? "not compiled into this build" : "unknown", join(compiled_in(table)));
  }
  auto options = entry->load(t, context);
  if (!options) return options.error();
  return DeviceSection{context.name, kind, t.where(), std::move(*options)};
}

}  // namespace

std::vector<std::string> camera_kinds() { return compiled_in(camera_kind_table()); }
std::vector<std::string> can_kinds() { return compiled_in(can_kind_table()); }

platform::Result<DeviceConfig> load_device_config(const ConfigTable& root, const std::string& base_dir) {
  DeviceConfig config;
  auto cameras = root.table("cameras");
  if (!cameras) return cameras.error();
  int index = 0;
  for (const auto& name : cameras->keys()) {
    auto table = cameras->table(name);
    if (!table) return table.error();
    auto camera = load_section(camera_kind_table(), *table, {name, index++, base_dir}, "camera");
    if (!camera) return camera.error();
    config.cameras.push_back(std::move(*camera));
  }
  auto buses = root.table("can");
  if (!buses) return buses.error();
  for (const auto& name : buses->keys()) {
    auto table = buses->table(name);
    if (!table) return table.error();
    auto bus = load_section(can_kind_table(), *table, {name, 0, base_dir}, "CAN");
    if (!bus) return bus.error();
    config.buses.push_back(std::move(*bus));
  }
  return config;
}

struct Devices::Replay {
  std::vector<Prepared> cameras;  // per camera section, empty unless its kind prepares
  std::vector<Prepared> buses;
  std::unique_ptr<ReplayClock> clock;
};

Devices::Devices() : replay_(std::make_unique<Replay>()) {}
Devices::~Devices() {
  // Devices borrow the clock and the recordings: they go first.
  cameras_.clear();
  buses_.clear();
}

void Devices::start() {
  if (replay_->clock) replay_->clock->start();
}

platform::Result<std::unique_ptr<Devices>> open_devices(const DeviceConfig& config) {
  auto devices = std::make_unique<Devices>();
  auto& replay = *devices->replay_;

  // The replay kinds' files first: their earliest time is the shared clock's origin.
  bool any_replay = false;
  TimeNs origin = 0;
  auto prepare = [&](auto table, const DeviceSection& section, std::string_view what,
                     std::vector<Prepared>& out) -> platform::Status {
    const auto* kind = find_kind(table, section.kind);
    out.emplace_back();
    if (kind == nullptr || kind->prepare == nullptr) return {};
    auto prepared = kind->prepare(section.options);
    if (!prepared)
      return make_error("{} '{}' ({}): {}", what, section.name, section.where, prepared.message());
    if (prepared->first_ns) {
      origin = any_replay ? std::min(origin, *prepared->first_ns) : *prepared->first_ns;
      any_replay = true;
    }
    out.back() = std::move(*prepared);
    return {};
  };
  for (const auto& c : config.cameras) {
    if (auto s = prepare(camera_kind_table(), c, "camera", replay.cameras); !s) return s.error();
  }
  for (const auto& b : config.buses) {
    if (auto s = prepare(can_kind_table(), b, "CAN", replay.buses); !s) return s.error();
  }
  if (any_replay) replay.clock = std::make_unique<ReplayClock>(ReplayClock::Mode::kRecordedPace, origin);

  auto log = platform::logger("devices");
  for (std::size_t i = 0; i < config.cameras.size(); ++i) {
    const auto& c = config.cameras[i];
    const auto* kind = find_kind(camera_kind_table(), c.kind);
    if (kind == nullptr || kind->open == nullptr) {
      return make_error("camera '{}' ({}, kind {}): not compiled in", c.name, c.where, c.kind);
    }
    auto camera = kind->open(c.options, {static_cast<int>(i), &replay.cameras[i], replay.clock.get()});
    if (!camera)
      return make_error("camera '{}' ({}, kind {}): {}", c.name, c.where, c.kind, camera.message());
    log->info("camera {} '{}': {} ({}x{})", i, c.name, (*camera)->name(), (*camera)->width(),
              (*camera)->height());
    devices->cameras_.push_back({c.name, c.kind, std::move(*camera)});
  }
  for (std::size_t i = 0; i < config.buses.size(); ++i) {
    const auto& b = config.buses[i];
    const auto* kind = find_kind(can_kind_table(), b.kind);
    if (kind == nullptr || kind->open == nullptr) {
      return make_error("CAN '{}' ({}, kind {}): not compiled in", b.name, b.where, b.kind);
    }
    auto bus = kind->open(b.options, {0, &replay.buses[i], replay.clock.get()});
    if (!bus) return make_error("CAN '{}' ({}, kind {}): {}", b.name, b.where, b.kind, bus.message());
    log->info("CAN '{}': {}", b.name, (*bus)->name());
    devices->buses_.push_back({b.name, b.kind, std::move(*bus)});
  }
  return devices;
}

}  // namespace retrace::drivers::device
