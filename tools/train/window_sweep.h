// `retrace train sweep-window`: the paper's Fig. 4 experiment for your own cameras. For each
// backward window (min, max) in metres it mines the training and validation recordings with that
// window, trains the place network briefly, and reports the training loss, the validation loss and
// their gap (the generalisation gap): a window too narrow gives few, easy pairs; too wide, pairs
// that share little of the view. The paper found 2-11 m for its cameras.
#pragma once

#include <string>
#include <vector>

#include "platform/result.h"
#include "tools/mine/mining.h"
#include "tools/train/trainer.h"

namespace retrace::tools::train {

struct BackwardWindow {
  double min_m = 0;
  double max_m = 0;
};
// "MIN:MAX" in metres, 0 <= MIN < MAX; the error names the text.
platform::Result<BackwardWindow> parse_window(const std::string& text);

struct WindowSweepOptions {
  std::vector<std::string> train_recordings;
  std::vector<std::string> val_recordings;  // other recordings, as for training
  std::vector<BackwardWindow> windows;
  mine::MineOptions mine;  // everything but the backward window
  TrainOptions train;      // network, epochs, steps, minutes per window...; data/val/out are set per window
  std::string out;         // DIR/window_sweep.csv, DIR/window_sweep.png, DIR/<window>/...
};

struct WindowResult {
  BackwardWindow window;
  int train_backward_pairs = 0;
  int val_backward_pairs = 0;
  int train_triplets = 0;
  // From the epoch with the lowest validation loss (the one training keeps).
  int best_epoch = 0;
  double train_loss = 0;
  double val_loss = 0;
  double gap() const { return val_loss - train_loss; }
};

// The metrics CSV retrace-train writes: the row with the lowest val_loss. Errors name file and line.
platform::Result<WindowResult> read_best_epoch(const std::string& metrics_csv);

platform::Result<std::vector<WindowResult>> sweep_windows(const WindowSweepOptions& options);

}  // namespace retrace::tools::train
