// The tables of camera and CAN kinds: one entry per kind, each calling its driver's own header.
// A new kind: its folder under drivers/, its sources in drivers/CMakeLists.txt, one entry here.
#include "drivers/device/device_kinds.h"

#include "drivers/camera/v4l2/v4l2_camera.h"
#include "drivers/can/slcan/slcan_bus.h"
#include "drivers/can/socketcan/socketcan_bus.h"
#include "drivers/replay/live_replay.h"
#ifdef RETRACE_ARAVIS_ENABLED
#include "drivers/camera/aravis/aravis_camera.h"
#endif
#ifdef RETRACE_LIBCAMERA_ENABLED
#include "drivers/camera/libcamera/libcamera_camera.h"
#endif

namespace retrace::drivers::device {
namespace {

using platform::ConfigTable;
using platform::Result;

// `options` (preset by the caller) with the section's keys read by `load(table, options)`.
template <typename Options, typename Load>
Result<std::any> read_options(const ConfigTable& table, Options options, Load&& load) {
  if (auto s = load(table, options); !s) return s.error();
  return std::any(std::move(options));
}

// A live camera's options: its index, then its driver's keys.
template <typename Options, typename Load>
Result<std::any> live_options(const ConfigTable& table, const LoadContext& context, Load&& load) {
  Options options;
  options.live.camera_index = context.index;
  return read_options(table, std::move(options), load);
}

// An opened device behind its interface, or why it did not open.
template <typename Base, typename Opened>
Result<std::unique_ptr<Base>> as(Result<std::unique_ptr<Opened>> opened) {
  if (!opened) return opened.error();
  return std::unique_ptr<Base>(std::move(*opened));
}

template <typename T>
const T& options_of(const std::any& options) {
  return std::any_cast<const T&>(options);
}

template <typename T>
T& state_of(const OpenContext& context) {
  return *static_cast<T*>(context.prepared->state.get());
}

// What a replay kind's `prepare(options)` read (a T: first_ns, or its frames' first), kept for open().
template <typename Config, typename T, typename Prepare>
Result<Prepared> prepare_with(const std::any& options, Prepare&& prepare) {
  auto prepared = prepare(options_of<Config>(options));
  if (!prepared) return prepared.error();
  auto state = std::make_shared<T>(std::move(*prepared));
  Prepared out;
  if constexpr (requires(T & t) { t.first_ns; }) {
    out.first_ns = state->first_ns;
  } else {
    out.first_ns = state->frames.front().t_ns;
  }
  out.state = std::move(state);
  return out;
}

constexpr CameraKind kCameraKinds[] = {
    {
        .kind = "v4l2",
        .load =
            [](const ConfigTable& t, const LoadContext& c) {
              return live_options<v4l2::V4l2Options>(
                  t, c, [](auto& table, auto& o) { return v4l2::load_options(table, o); });
            },
        .open =
            [](const std::any& o, const OpenContext&) {
              return as<Camera>(
                  v4l2::V4l2Camera::open(options_of<v4l2::V4l2Options>(o), v4l2::system_kernel()));
            },
    },
#ifdef RETRACE_ARAVIS_ENABLED
    {
        .kind = "aravis",
        .load =
            [](const ConfigTable& t, const LoadContext& c) {
              return live_options<aravis::AravisOptions>(
                  t, c, [](auto& table, auto& o) { return aravis::load_options(table, o); });
            },
        .open =
            [](const std::any& o, const OpenContext&) {
              const auto& options = options_of<aravis::AravisOptions>(o);
              // Aravis' fake camera ("Fake_1") lives on an interface Aravis hides unless asked for.
              if (options.camera.rfind("Fake_", 0) == 0) aravis::enable_fake_interface();
              return as<Camera>(aravis::AravisCamera::open(options));
            },
    },
#else
    {.kind = "aravis", .compiled_in = false},
#endif
#ifdef RETRACE_LIBCAMERA_ENABLED
    {
        .kind = "libcamera",
        .load =
            [](const ConfigTable& t, const LoadContext& c) {
              return live_options<libcam::LibcameraOptions>(
                  t, c, [](auto& table, auto& o) { return libcam::load_options(table, o); });
            },
        .open =
            [](const std::any& o, const OpenContext&) {
              return as<Camera>(libcam::LibcameraCamera::open(options_of<libcam::LibcameraOptions>(o)));
            },
    },
#else
    {.kind = "libcamera", .compiled_in = false},
#endif
    {
        .kind = "replay",
        .load =
            [](const ConfigTable& t, const LoadContext& c) {
              return read_options(t, replay::ReplayCameraConfig{}, [&](auto& table, auto& o) {
                return replay::load_replay_camera(table, c.base_dir, o);
              });
            },
        .prepare =
            [](const std::any& o) {
              return prepare_with<replay::ReplayCameraConfig, replay::PreparedRecording>(
                  o, replay::prepare_replay_camera);
            },
        .open = [](const std::any& o, const OpenContext& c) -> Result<std::unique_ptr<Camera>> {
          return replay::open_replay_camera(options_of<replay::ReplayCameraConfig>(o),
                                            state_of<replay::PreparedRecording>(c), *c.clock, c.index);
        },
    },
};

constexpr CanKind kCanKinds[] = {
    {
        .kind = "socketcan",
        .load =
            [](const ConfigTable& t, const LoadContext& c) {
              socketcan::SocketCanOptions options;
              options.interface = c.name;  // [can.can0] is interface can0 unless it says otherwise
              return read_options(t, std::move(options),
                                  [](auto& table, auto& o) { return socketcan::load_options(table, o); });
            },
        .open =
            [](const std::any& o, const OpenContext&) {
              return as<CanBus>(socketcan::SocketCanBus::open(options_of<socketcan::SocketCanOptions>(o),
                                                              socketcan::kernel_sockets()));
            },
    },
    {
        .kind = "slcan",
        .load =
            [](const ConfigTable& t, const LoadContext&) {
              return read_options(t, slcan::SlcanOptions{},
                                  [](auto& table, auto& o) { return slcan::load_options(table, o); });
            },
        .open =
            [](const std::any& o, const OpenContext&) {
              return as<CanBus>(slcan::SlcanBus::open(options_of<slcan::SlcanOptions>(o)));
            },
    },
    {
        .kind = "candump",
        .load =
            [](const ConfigTable& t, const LoadContext& c) {
              replay::CandumpBusConfig options;
              options.interface = c.name;
              return read_options(t, std::move(options), [&](auto& table, auto& o) {
                return replay::load_candump_bus(table, c.base_dir, o);
              });
            },
        .prepare =
            [](const std::any& o) {
              return prepare_with<replay::CandumpBusConfig, replay::PreparedLog>(o,
                                                                                 replay::prepare_candump_bus);
            },
        .open = [](const std::any& o, const OpenContext& c) -> Result<std::unique_ptr<CanBus>> {
          return replay::open_candump_bus(options_of<replay::CandumpBusConfig>(o),
                                          state_of<replay::PreparedLog>(c), *c.clock);
        },
    },
};

}  // namespace

std::span<const CameraKind> camera_kind_table() { return kCameraKinds; }
std::span<const CanKind> can_kind_table() { return kCanKinds; }

}  // namespace retrace::drivers::device
