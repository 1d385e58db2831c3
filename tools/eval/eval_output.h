// What every `retrace eval ...` writes the same way: its output folder, JSON/CSV files, the exact
// command that made them (recorded in each JSON so `retrace report` can show it), and a PNG drawn
// by a matplotlib script of tools/plots/. Plus the mean/median summary the tables use.
#pragma once

#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json_fwd.hpp>

#include "platform/result.h"

namespace retrace::tools::eval {

// Creates `directory` (and parents) if needed; the error names it.
platform::Status make_output_folder(const std::string& directory);
// Writes `text` to `path`, replacing it; the error names the file.
platform::Status write_text_file(const std::string& path, std::string_view text);
platform::Status write_json_file(const std::string& path, const nlohmann::json& json);

// One shell word: unchanged when it is plain (letters, digits, -_./=:@+,), else single-quoted.
std::string shell_quote(std::string_view word);
// "retrace eval loop 'a b.jsonl' rec --out o": the words quoted and joined, so the command can be
// pasted into a shell and reproduces the run (options are written out with their effective values).
std::string command_line(const std::vector<std::string>& words);

// Runs tools/plots/<script> with Debian's python3 on `args` (typically input JSON, output PNG).
// Returns true if it succeeded; otherwise logs a warning naming the command (a missing
// python3-matplotlib must not fail an evaluation whose numbers are already written).
bool draw_plot(const std::string& script, const std::vector<std::string>& args);

struct MeanMedian {
  double mean = 0;
  double median = 0;  // of an even count: the mean of the two middle values
};
// 0, 0 for an empty input.
MeanMedian mean_median(std::vector<double> values);

}  // namespace retrace::tools::eval
