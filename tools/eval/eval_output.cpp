// Output helpers shared by the eval subcommands; see eval_output.h.
#include "tools/eval/eval_output.h"

#include <algorithm>
#include <cctype>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <numeric>

#include <nlohmann/json.hpp>

#include "platform/log.h"
#include "tools/retrace/script_path.h"

namespace retrace::tools::eval {

platform::Status make_output_folder(const std::string& directory) {
  std::error_code ec;
  std::filesystem::create_directories(directory, ec);
  if (ec) return platform::make_error("{}: cannot create folder: {}", directory, ec.message());
  return {};
}

platform::Status write_text_file(const std::string& path, std::string_view text) {
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  f << text;
  f.flush();
  if (!f) return platform::make_error("{}: write failed", path);
  return {};
}

platform::Status write_json_file(const std::string& path, const nlohmann::json& json) {
  return write_text_file(path, json.dump(2) + "\n");
}

std::string shell_quote(std::string_view word) {
  const bool plain = !word.empty() && std::all_of(word.begin(), word.end(), [](char c) {
    return std::isalnum(static_cast<unsigned char>(c)) != 0 || std::string_view("-_./=:@+,").find(c) != std::string_view::npos;
  });
  if (plain) return std::string(word);
  std::string out = "'";
  for (char c : word) {
    if (c == '\'') {
      out += "'\\''";  // close, escaped quote, reopen
    } else {
      out += c;
    }
  }
  return out + "'";
}

std::string command_line(const std::vector<std::string>& words) {
  std::string out;
  for (const std::string& w : words) {
    if (!out.empty()) out += ' ';
    out += shell_quote(w);
  }
  return out;
}

bool draw_plot(const std::string& script, const std::vector<std::string>& args) {
  std::vector<std::string> words = {plot_python(), script_path(script)};
  words.insert(words.end(), args.begin(), args.end());
  const std::string command = command_line(words);
  if (std::system(command.c_str()) != 0) {
    platform::logger("eval")->warn("plot failed (needs python3-matplotlib): {}", command);
    return false;
  }
  return true;
}

MeanMedian mean_median(std::vector<double> values) {
  if (values.empty()) return {};
  MeanMedian out;
  out.mean = std::accumulate(values.begin(), values.end(), 0.0) / static_cast<double>(values.size());
  std::sort(values.begin(), values.end());
  const std::size_t n = values.size();
  out.median = n % 2 == 1 ? values[n / 2] : 0.5 * (values[n / 2 - 1] + values[n / 2]);
  return out;
}

}  // namespace retrace::tools::eval
