// `retrace run --config FILE [--events FILE] [--map FILE] [--trace FILE]`: the loop-closure pipeline
// on the vehicle's devices ([cameras.*], [can.*] of the config), until SIGINT or SIGTERM, then the
// latency table. The same pipeline and setup as `retrace replay` (pipeline_setup.h); only the
// devices differ. Under systemd (Type=notify, tools/deploy/retrace.service.in) it reports READY=1 once
// the devices are open and the pipeline runs, WATCHDOG=1 while frames are being processed, a
// STATUS= line with the counts, and STOPPING=1 (docs/deployment.md).
#include <condition_variable>
#include <cstdio>
#include <filesystem>
#include <mutex>
#include <thread>

#include <fmt/format.h>

#include "drivers/device/open_devices.h"
#include "platform/log.h"
#include "platform/service_notify.h"
#include "tools/retrace/commands.h"
#include "tools/retrace/pipeline_setup.h"
#include "tools/retrace/stop_signals.h"

namespace retrace::tools {
namespace {

struct RunArgs {
  PipelineFlags pipeline;
  bool stepped = false;
};

// Pets the systemd watchdog while the pipeline makes progress and keeps STATUS= current. Without a
// watchdog it still updates the status every few seconds.
class ServiceMonitor {
 public:
  ServiceMonitor(const platform::ServiceNotifier& notifier, const pipeline::Pipeline& pipeline)
      : notifier_(notifier), pipeline_(pipeline) {
    if (!notifier_.active()) return;
    // Three pets per watchdog period: one late tick never gets the service killed.
    const platform::TimeNs period = notifier_.watchdog_period_ns() > 0 ? notifier_.watchdog_period_ns() / 3
                                                                       : 5 * platform::kNsPerSecond;
    thread_ = std::thread([this, period] { loop(period); });
  }
  ~ServiceMonitor() {
    {
      std::lock_guard lock(mutex_);
      done_ = true;
    }
    wake_.notify_all();
    if (thread_.joinable()) thread_.join();
  }

 private:
  void loop(platform::TimeNs period) {
    auto log = platform::logger("run");
    pipeline::Progress before = pipeline_.progress();
    bool stalled = false;
    std::unique_lock lock(mutex_);
    while (!wake_.wait_for(lock, std::chrono::nanoseconds(period), [&] { return done_; })) {
      const pipeline::Progress now = pipeline_.progress();
      if (pipeline::made_progress(before, now)) {
        if (notifier_.watchdog_period_ns() > 0) notifier_.watchdog();
        if (stalled) log->info("the pipeline moves again ({} frames)", now.frames);
        stalled = false;
      } else if (!stalled) {
        // No pet: if this lasts a whole WatchdogSec, systemd restarts the service.
        log->warn("no progress for {:.1f} s ({} frames, {} of {} keyframes through), withholding the watchdog",
                  platform::ns_to_seconds(period), now.frames, now.keyframes_settled, now.keyframes_selected);
        stalled = true;
      }
      const std::string map = now.map_pending + now.map_lost == 0
                                  ? std::string()
                                  : fmt::format(", map waiting for the disk {}, LOST {}", now.map_pending, now.map_lost);
      notifier_.status(fmt::format("frames {}, keyframes {}, camera gaps {}{}{}", now.frames, now.keyframes_selected,
                                   now.device_gaps, map, stalled ? ", stalled" : ""));
      before = now;
    }
  }

  const platform::ServiceNotifier& notifier_;
  const pipeline::Pipeline& pipeline_;
  std::mutex mutex_;
  std::condition_variable wake_;
  bool done_ = false;
  std::thread thread_;
};

int run_live(const RunArgs& args) {
  const platform::ServiceNotifier notifier;
  auto fail = [&](const std::string& message) {
    fmt::print(stderr, "retrace run: {}\n", message);
    notifier.status("failed: " + message);
    return 1;
  };
  if (args.pipeline.config.empty()) return fail("--config FILE is required (the vehicle's devices are in it)");
  auto options = pipeline_options(args.pipeline, "live");
  if (!options) return fail(options.message());
  auto config = platform::Config::load_file(args.pipeline.config);
  if (!config) return fail(config.message());
  const auto base = std::filesystem::path(args.pipeline.config).parent_path().string();
  auto device_config = drivers::device::load_device_config(config->root(), base.empty() ? "." : base);
  if (!device_config) return fail(device_config.message());
  if (device_config->cameras.empty()) return fail(args.pipeline.config + ": no [cameras.*] section");

  // Before any thread starts (devices, pipeline), so every one inherits the blocked signals.
  std::atomic<bool> stop_early{false};
  pipeline::Pipeline* running = nullptr;
  std::mutex running_mutex;
  StopSignals signals([&](int signal) {
    platform::logger("run")->info("signal {}: stopping", signal);
    notifier.stopping();
    std::lock_guard lock(running_mutex);
    stop_early.store(true);
    if (running != nullptr) running->request_stop();
  });

  auto pipeline = create_pipeline(*options, "run");
  if (!pipeline) return fail(pipeline.message());
  auto devices = drivers::device::open_devices(*device_config);
  if (!devices) return fail(devices.message());

  pipeline::RunInputs inputs;
  for (auto& camera : (*devices)->cameras()) inputs.cameras.push_back(camera.camera.get());
  for (auto& bus : (*devices)->buses()) inputs.buses.emplace_back(bus.interface, bus.bus.get());
  inputs.name = options->session_name;
  inputs.trace_file = args.pipeline.trace;
  inputs.keep_records = false;  // a shift is unbounded: the summary keeps counts, the events keep the rest
  if (!options->rig.empty()) {
    std::vector<std::string> names;
    for (auto& camera : (*devices)->cameras()) names.push_back(camera.name);
    auto why = pipeline::use_rig_file(options->rig, names, options->camera, options->lens, inputs);
    if (!why) return fail(why.message());
    if (!why->empty()) platform::logger("run")->warn("no stereo depth for verification: {}", *why);
  }
  {
    std::lock_guard lock(running_mutex);
    if (stop_early.load()) return 0;
    running = pipeline->get();
  }

  const auto wall_start = platform::now_ns();
  (*devices)->start();
  notifier.ready();
  notifier.status("running");
  platform::Result<pipeline::RunSummary> summary = platform::make_error("not run");
  {
    ServiceMonitor monitor(notifier, **pipeline);
    summary = (*pipeline)->run(inputs, args.stepped ? pipeline::RunMode::kStepped : pipeline::RunMode::kThreaded);
  }
  notifier.stopping();
  {
    std::lock_guard lock(running_mutex);
    running = nullptr;
  }
  if (!summary) return fail(summary.message());
  fmt::print("config: {}\n", args.pipeline.config);
  print_run_summary(*summary, platform::ns_to_seconds(platform::now_ns() - wall_start));
  return 0;
}

}  // namespace

void add_run_command(CLI::App& app, int& exit_code) {
  auto* cmd = app.add_subcommand(
      "run", "Run the loop-closure pipeline live on the configured cameras and CAN buses, until SIGINT/SIGTERM");
  auto args = std::make_shared<RunArgs>();
  add_pipeline_flags(*cmd, args->pipeline, false);
  cmd->add_flag("--stepped", args->stepped, "Run every stage on one thread (for debugging; drops nothing)");
  cmd->callback([&exit_code, args] { exit_code = run_live(*args); });
}

}  // namespace retrace::tools
