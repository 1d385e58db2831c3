// TOML configuration (toml++) with errors a user can act on: every message names the file, the line
// and the dotted key, and what was expected ("vehicle.toml:12: key 'keyframe.spacing_m': expected a
// number, got a string"). Unknown keys are errors too, so a typo never silently falls back to a
// default.
//
// Modules keep one options struct with in-class defaults and read it with ConfigTable::get(), which
// leaves the default in place when a key is absent.
#pragma once

#include <cstdint>
#include <initializer_list>
#include <utility>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "platform/result.h"

namespace toml {
inline namespace v3 {
class table;
}
}  // namespace toml

namespace retrace::platform {

class ConfigTable {
 public:
  // Reads an optional key into `out`; absent keys leave `out` untouched. Integers are accepted
  // where a double is expected. Supported: bool, int, int64_t, double, std::string,
  // std::vector<double>, std::vector<std::string>.
  template <typename T>
  Status get(std::string_view key, T& out) const;
  // Like get(), but an absent key is an error.
  template <typename T>
  Status require(std::string_view key, T& out) const;

  bool contains(std::string_view key) const;
  // The keys of this table in the order the file wrote them (for tables of named sections such as
  // [cameras.left], [cameras.right], whose order is meaningful).
  std::vector<std::string> keys() const;
  // A nested table; an absent key yields an empty table (so its defaults apply).
  Result<ConfigTable> table(std::string_view key) const;
  // An array of tables ([[key]]); absent yields an empty vector.
  Result<std::vector<ConfigTable>> tables(std::string_view key) const;
  // Fails naming the first key of this table that is not in `known`.
  Status reject_unknown(std::initializer_list<std::string_view> known) const;

  // "file:line" of a key (or of this table when key is empty), for messages of callers that
  // validate values themselves (ranges, enums).
  std::string where(std::string_view key = {}) const;
  // The dotted path of a key inside the file, e.g. "synth.trees.density".
  std::string path(std::string_view key) const;
  const std::string& source() const { return *source_; }

 private:
  friend class Config;
  ConfigTable(std::shared_ptr<const std::string> source, const toml::table* table, std::string prefix)
      : source_(std::move(source)), table_(table), prefix_(std::move(prefix)) {}

  std::shared_ptr<const std::string> source_;
  const toml::table* table_ = nullptr;  // nullptr: an absent table, every key absent
  std::string prefix_;
};

class Config {
 public:
  // Parses a file; a syntax error names the file, line and column.
  static Result<Config> load_file(const std::string& path);
  // Parses text; `source` is the name used in messages.
  static Result<Config> parse(std::string_view text, const std::string& source);

  ConfigTable root() const;

  // A copy with each dotted key ("section.key") set to a number, for variants generated from a
  // file (retrace synth's [randomize]). Missing tables on the way are created; an integral value is
  // stored as an integer, so integer keys take it too. Fails if a part of the path is not a table.
  Result<Config> with_numbers(const std::vector<std::pair<std::string, double>>& values) const;

  Config(Config&&) noexcept;
  Config& operator=(Config&&) noexcept;
  ~Config();

 private:
  Config();
  std::shared_ptr<const std::string> source_;
  std::unique_ptr<toml::table> table_;
};

}  // namespace retrace::platform
