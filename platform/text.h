// Strict text parsing for the line-oriented files Retrace reads from outside (frames.csv, can.log,
// groundtruth.tum, ...). Numbers go through std::from_chars: no locale, no leading '+', no trailing
// garbage, so "12x" is an error rather than 12.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace retrace::platform {

std::optional<std::int64_t> parse_int64(std::string_view text);
std::optional<std::uint64_t> parse_uint64(std::string_view text);
std::optional<double> parse_double(std::string_view text);  // finite values only
// Hexadecimal digits only (no "0x"), as in candump's "18FEF100".
std::optional<std::uint64_t> parse_hex(std::string_view text);

std::string_view trim(std::string_view text);
// Splits on `delimiter`, keeping empty fields.
std::vector<std::string_view> split(std::string_view text, char delimiter);
// Splits on runs of spaces and tabs, dropping empty fields.
std::vector<std::string_view> split_whitespace(std::string_view text);

// Reads a whole file; std::nullopt if it cannot be opened.
std::optional<std::string> read_file(const std::string& path);

// Iterates the lines of a text, counting from 1, accepting "\n" and "\r\n" endings.
class LineReader {
 public:
  explicit LineReader(std::string_view text) : text_(text) {}
  // The next line without its ending; false at the end of the text.
  bool next(std::string_view& line);
  int line_number() const { return line_number_; }

 private:
  std::string_view text_;
  std::size_t pos_ = 0;
  int line_number_ = 0;
};

}  // namespace retrace::platform
