#include "tools/train/window_sweep.h"

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>

#include <fmt/format.h>

#include "platform/log.h"
#include "platform/text.h"
#include "tools/retrace/script_path.h"

namespace retrace::tools::train {

namespace {

using platform::make_error;

std::string window_name(const BackwardWindow& w) { return fmt::format("window-{:g}-{:g}m", w.min_m, w.max_m); }

// Mines `recordings` with `options` into `directory`; returns the counts of backward pairs and triplets.
platform::Result<std::pair<int, int>> mine_into(const std::vector<std::string>& recordings,
                                                const mine::MineOptions& options, const std::string& directory) {
  int backward = 0;
  int triplets = 0;
  const auto count = [&](const drivers::recording::Recording&, const mine::Dataset& dataset) {
    for (const auto& p : dataset.pairs) backward += p.kind == mine::Case::kBackward ? 1 : 0;
    triplets += static_cast<int>(dataset.triplets.size());
  };
  if (auto s = mine::mine_recordings(recordings, options, directory, "retrace train sweep-window", count); !s) {
    return s.error();
  }
  return std::pair{backward, triplets};
}

}  // namespace

platform::Result<BackwardWindow> parse_window(const std::string& text) {
  const std::size_t colon = text.find(':');
  BackwardWindow w;
  if (colon == std::string::npos) return make_error("window \"{}\": expected MIN:MAX in metres, e.g. 2:11", text);
  auto min = platform::parse_double(text.substr(0, colon));
  auto max = platform::parse_double(text.substr(colon + 1));
  if (!min || !max) return make_error("window \"{}\": expected MIN:MAX in metres, e.g. 2:11", text);
  w.min_m = *min;
  w.max_m = *max;
  if (w.min_m < 0 || w.max_m <= w.min_m) return make_error("window \"{}\": expected 0 <= MIN < MAX", text);
  return w;
}

platform::Result<WindowResult> read_best_epoch(const std::string& metrics_csv) {
  std::ifstream in(metrics_csv);
  if (!in) return make_error("{}: cannot open", metrics_csv);
  std::string line;
  if (!std::getline(in, line)) return make_error("{}: empty", metrics_csv);
  const std::vector<std::string_view> header = platform::split(line, ',');
  const auto column = [&](std::string_view name) -> int {
    for (std::size_t i = 0; i < header.size(); ++i) {
      if (header[i] == name) return static_cast<int>(i);
    }
    return -1;
  };
  const int epoch_col = column("epoch");
  const int train_col = column("train_loss");
  const int val_col = column("val_loss");
  if (epoch_col < 0 || train_col < 0 || val_col < 0) {
    return make_error("{}:1: expected columns epoch, train_loss and val_loss, found \"{}\"", metrics_csv, line);
  }
  WindowResult best;
  best.val_loss = std::numeric_limits<double>::infinity();
  int line_number = 1;
  while (std::getline(in, line)) {
    ++line_number;
    if (line.empty()) continue;
    const std::vector<std::string_view> cells = platform::split(line, ',');
    if (cells.size() != header.size()) {
      return make_error("{}:{}: {} fields, expected {}", metrics_csv, line_number, cells.size(), header.size());
    }
    auto epoch = platform::parse_int64(cells[static_cast<std::size_t>(epoch_col)]);
    auto train = platform::parse_double(cells[static_cast<std::size_t>(train_col)]);
    auto val = platform::parse_double(cells[static_cast<std::size_t>(val_col)]);
    if (!epoch || !train || !val) return make_error("{}:{}: expected numbers, found \"{}\"", metrics_csv, line_number, line);
    if (*val < best.val_loss) {
      best.best_epoch = static_cast<int>(*epoch);
      best.train_loss = *train;
      best.val_loss = *val;
    }
  }
  if (best.best_epoch == 0) return make_error("{}: no epochs", metrics_csv);
  return best;
}

platform::Result<std::vector<WindowResult>> sweep_windows(const WindowSweepOptions& options) {
  auto log = platform::logger("train");
  if (options.windows.empty()) return make_error("sweep-window: no windows given");
  std::error_code ec;
  std::filesystem::create_directories(options.out, ec);
  if (ec) return make_error("{}: cannot create: {}", options.out, ec.message());
  std::vector<WindowResult> results;
  std::string csv = "window_min_m,window_max_m,train_backward_pairs,val_backward_pairs,train_triplets,best_epoch,"
                    "train_loss,val_loss,generalisation_gap\n";
  for (const BackwardWindow& window : options.windows) {
    const std::string dir = options.out + "/" + window_name(window);
    mine::MineOptions mine_options = options.mine;
    mine_options.backward_min_m = window.min_m;
    mine_options.backward_max_m = window.max_m;
    log->info("window {:g}-{:g} m: mining", window.min_m, window.max_m);
    auto train_counts = mine_into(options.train_recordings, mine_options, dir + "/mined-train");
    if (!train_counts) return train_counts.error();
    auto val_counts = mine_into(options.val_recordings, mine_options, dir + "/mined-val");
    if (!val_counts) return val_counts.error();

    TrainOptions train = options.train;
    train.data = dir + "/mined-train";
    train.val = dir + "/mined-val";
    train.out = dir + "/place.safetensors";
    train.metrics = dir + "/place.metrics.csv";
    log->info("window {:g}-{:g} m: training on {} triplets ({} backward pairs)", window.min_m, window.max_m,
              train_counts->second, train_counts->first);
    if (auto s = train_place(train); !s) return make_error("window {:g}-{:g} m: {}", window.min_m, window.max_m, s.message());
    auto result = read_best_epoch(train.metrics);
    if (!result) return result.error();
    result->window = window;
    result->train_backward_pairs = train_counts->first;
    result->val_backward_pairs = val_counts->first;
    result->train_triplets = train_counts->second;
    csv += fmt::format("{:g},{:g},{},{},{},{},{:.6f},{:.6f},{:.6f}\n", window.min_m, window.max_m,
                       result->train_backward_pairs, result->val_backward_pairs, result->train_triplets,
                       result->best_epoch, result->train_loss, result->val_loss, result->gap());
    results.push_back(*result);
    // Written after every window, so an interrupted sweep keeps what it measured.
    std::ofstream f(options.out + "/window_sweep.csv");
    f << csv;
    if (!f) return make_error("{}/window_sweep.csv: write failed", options.out);
  }
  const std::string plot = fmt::format("'{}' '{}' '{}/window_sweep.csv' '{}/window_sweep.png'", plot_python(),
                                       script_path("plot_window_sweep.py"), options.out, options.out);
  if (std::system(plot.c_str()) != 0) log->warn("could not draw {}/window_sweep.png: {}", options.out, plot);
  return results;
}

}  // namespace retrace::tools::train
