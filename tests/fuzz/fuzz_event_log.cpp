// Fuzzes the event-log reader of `retrace eval loop` (parse_event_log, docs/events.md), which reads
// a replay's JSON Lines or a UDP capture. What it accepts must keep its parallel arrays parallel
// (views per keyframe; line number and view direction per loop closure), with the 1-based lines
// increasing and inside the text, and cameras in 0..15.
#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "tools/eval/loop_eval.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace retrace::tools::eval;
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  auto log = parse_event_log(text, "fuzz.jsonl");
  if (!log) return 0;
  if (log->keyframe_views.size() != log->keyframes.size()) __builtin_trap();
  if (log->loop_closure_lines.size() != log->loop_closures.size() ||
      log->view_directions.size() != log->loop_closures.size()) {
    __builtin_trap();
  }
  const auto lines = static_cast<int>(std::count(text.begin(), text.end(), '\n')) + 1;
  int previous = 0;
  for (int line : log->loop_closure_lines) {
    if (line <= previous || line > lines) __builtin_trap();
    previous = line;
  }
  for (const auto& k : log->keyframes) {
    if (k.camera < 0 || k.camera > 15) __builtin_trap();
  }
  for (const auto& views : log->keyframe_views) {
    for (int c : views) {
      if (c < 0 || c > 15) __builtin_trap();
    }
  }
  return 0;
}
