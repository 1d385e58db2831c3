// `retrace synth`: the command-line face of run_synth().
#include <cstdlib>
#include <filesystem>

#include <fmt/format.h>
#include <fmt/ranges.h>

#include "platform/log.h"
#include "tools/retrace/commands.h"
#include "tools/synth/synth_run.h"

namespace retrace::tools {

namespace {

struct SynthArgs {
  std::string preset;
  std::string world_file;
  std::uint64_t seed = 1;
  std::string out;
  int frames = 0;
  int first_frame = 0;
  bool jpeg = false;
  int jpeg_quality = 92;
  int threads = 0;
  bool bench = false;
  std::string print_preset;
};

std::string command_line(const SynthArgs& a) {
  std::string line = "retrace synth";
  if (!a.preset.empty()) line += " --preset " + a.preset;
  if (!a.world_file.empty()) line += " --world " + std::filesystem::path(a.world_file).filename().string();
  line += fmt::format(" --seed {}", a.seed);
  if (a.first_frame > 0) line += fmt::format(" --first-frame {}", a.first_frame);
  if (a.frames > 0) line += fmt::format(" --frames {}", a.frames);
  if (a.jpeg) line += fmt::format(" --jpeg --jpeg-quality {}", a.jpeg_quality);
  return line;
}

int run(const SynthArgs& a) {
  if (!a.print_preset.empty()) {
    const std::string_view text = synth::preset_text(a.print_preset);
    if (text.empty()) {
      fmt::print(stderr, "retrace synth: unknown preset '{}'\n", a.print_preset);
      return 1;
    }
    fmt::print("{}", text);
    return 0;
  }
  if (a.preset.empty() == a.world_file.empty()) {
    fmt::print(stderr, "retrace synth: give exactly one of --preset NAME or --world FILE\n");
    return 2;
  }
  if (a.out.empty() && !a.bench) {
    fmt::print(stderr, "retrace synth: --out DIR is required (or --bench to render without writing)\n");
    return 2;
  }
  auto loaded = a.preset.empty() ? synth::load_world_file(a.world_file) : synth::load_preset(a.preset);
  if (!loaded.ok()) {
    fmt::print(stderr, "retrace synth: {}\n", loaded.message());
    return 1;
  }
  auto world = synth::draw_world(*loaded, a.seed);
  if (!world.ok()) {
    fmt::print(stderr, "retrace synth: {}\n", world.message());
    return 1;
  }
  if (a.threads > 0) {
    // llvmpipe's rasteriser threads; must be set before the GL context exists. The output does not
    // depend on it (each tile is rasterised by one thread).
    ::setenv("LP_NUM_THREADS", std::to_string(a.threads).c_str(), 1);
  }
  synth::SynthOptions options;
  options.world = std::move(*world);
  options.seed = a.seed;
  options.out_dir = a.out;
  options.max_frames = a.frames;
  options.first_frame = a.first_frame;
  options.encoding = a.jpeg ? drivers::recording::ImageEncoding::kJpeg : drivers::recording::ImageEncoding::kPng;
  options.jpeg_quality = a.jpeg_quality;
  options.render_only = a.bench;
  // The drawn values go into recording.yaml: with them (or with the same file and seed) the run can
  // be made again.
  options.created_by = command_line(a);
  if (!options.world.drawn.empty()) {
    std::vector<std::string> drawn;
    for (const auto& [key, value] : options.world.drawn) drawn.push_back(fmt::format("{} = {}", key, value));
    options.created_by += fmt::format("; randomize drew {}", fmt::join(drawn, ", "));
  }
  auto report = synth::run_synth(options);
  if (!report.ok()) {
    fmt::print(stderr, "retrace synth: {}\n", report.message());
    return 1;
  }
  const synth::SynthReport& r = *report;
  if (a.bench) {
    fmt::print("rendered {} stereo frames of {}x{} in {:.2f} s: {:.1f} stereo frames/s (render and read back only; "
               "setup {:.1f} s; {:.0f} triangles per view; {})\n",
               r.frames, options.world.camera.width, options.world.camera.height, r.render_seconds,
               r.frames_per_second(), r.setup_seconds, r.triangles_per_view, r.renderer);
  } else {
    fmt::print("wrote {} stereo frames to {} in {:.1f} s: {:.1f} stereo frames/s rendered and written "
               "(setup {:.1f} s; route {:.0f} m, {:.0f} s, {} passes)\n",
               r.frames, a.out, r.total_seconds, r.frames_per_second(), r.setup_seconds, r.route_length_m,
               r.route_duration_s, r.passes);
  }
  return 0;
}

}  // namespace

void add_synth_command(CLI::App& app, int& exit_code) {
  auto args = std::make_shared<SynthArgs>();
  auto* cmd = app.add_subcommand("synth", "Render a synthetic forest drive (stereo images, CAN odometry, ground truth) "
                                          "as a recording");
  cmd->add_option("--preset", args->preset, "Built-in world: forest-small (tests) or forest-run (demo, training)");
  cmd->add_option("--world", args->world_file, "World file (TOML; see docs/synth.md)")->check(CLI::ExistingFile);
  cmd->add_option("--seed", args->seed, "Seed: the same seed gives byte-identical output")->capture_default_str();
  cmd->add_option("--out", args->out, "Output folder (must not exist or be empty)");
  cmd->add_option("--frames", args->frames, "Stop after this many stereo frames (0: the whole route)")
      ->check(CLI::NonNegativeNumber);
  cmd->add_option("--first-frame", args->first_frame, "Start at this frame (a preview of a later part of the route)")
      ->check(CLI::NonNegativeNumber);
  cmd->add_flag("--jpeg", args->jpeg, "Write JPEG instead of PNG images (smaller, faster)");
  cmd->add_option("--jpeg-quality", args->jpeg_quality, "JPEG quality 0-100")->check(CLI::Range(0, 100))->capture_default_str();
  cmd->add_option("--threads", args->threads, "Rasteriser threads for llvmpipe (0: one per core)")->check(CLI::NonNegativeNumber);
  cmd->add_flag("--bench", args->bench, "Benchmark: render and read back the frames, write nothing");
  cmd->add_option("--print-preset", args->print_preset, "Print a preset's world file and exit");
  cmd->callback([args, &exit_code] { exit_code = run(*args); });
}

}  // namespace retrace::tools
