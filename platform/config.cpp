#include "platform/config.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <sstream>

#include <toml++/toml.h>

namespace retrace::platform {
namespace {

std::string_view type_name(const toml::node& node) {
  switch (node.type()) {
    case toml::node_type::table: return "a table";
    case toml::node_type::array: return "an array";
    case toml::node_type::string: return "a string";
    case toml::node_type::integer: return "an integer";
    case toml::node_type::floating_point: return "a number";
    case toml::node_type::boolean: return "a boolean";
    case toml::node_type::date:
    case toml::node_type::time:
    case toml::node_type::date_time: return "a date/time";
    default: return "nothing";
  }
}

template <typename T>
struct Expected;
template <> struct Expected<bool> { static constexpr std::string_view kName = "a boolean"; };
template <> struct Expected<int> { static constexpr std::string_view kName = "an integer"; };
template <> struct Expected<std::int64_t> { static constexpr std::string_view kName = "an integer"; };
template <> struct Expected<double> { static constexpr std::string_view kName = "a number"; };
template <> struct Expected<std::string> { static constexpr std::string_view kName = "a string"; };
template <> struct Expected<std::vector<double>> { static constexpr std::string_view kName = "an array of numbers"; };
template <> struct Expected<std::vector<std::string>> { static constexpr std::string_view kName = "an array of strings"; };

bool convert(const toml::node& node, bool& out) {
  if (auto v = node.value_exact<bool>()) { out = *v; return true; }
  return false;
}
bool convert(const toml::node& node, std::int64_t& out) {
  if (auto v = node.value_exact<std::int64_t>()) { out = *v; return true; }
  return false;
}
bool convert(const toml::node& node, int& out) {
  std::int64_t wide = 0;
  if (!convert(node, wide) || wide < INT32_MIN || wide > INT32_MAX) return false;
  out = static_cast<int>(wide);
  return true;
}
bool convert(const toml::node& node, double& out) {
  if (node.is_floating_point() || node.is_integer()) { out = *node.value<double>(); return true; }
  return false;
}
bool convert(const toml::node& node, std::string& out) {
  if (auto v = node.value_exact<std::string>()) { out = *v; return true; }
  return false;
}
template <typename Element>
bool convert(const toml::node& node, std::vector<Element>& out) {
  const toml::array* array = node.as_array();
  if (array == nullptr) return false;
  std::vector<Element> values;
  for (const toml::node& element : *array) {
    Element e{};
    if (!convert(element, e)) return false;
    values.push_back(std::move(e));
  }
  out = std::move(values);
  return true;
}

// toml++ 3.3 (Debian 12's) asks whether a code point is whitespace with a lookup that reaches
// __builtin_unreachable() for most of U+00A1..U+0499 (e.g. '°', 'ä') and a few other ranges. It asks
// wherever TOML expects whitespace, a key or a value, and after a line-ending backslash in a
// multi-line basic string: undefined behaviour on a typo such as "legs°" (tests/fuzz/fuzz_world
// found it). TOML allows no character beyond ASCII in those places, so they are refused before
// toml++ reads the text; strings and comments keep any UTF-8. Returns the offset of the first
// such byte, or npos.
std::size_t non_ascii_outside_strings(std::string_view text) {
  enum class In { kCode, kComment, kBasic, kLiteral, kMultiBasic, kMultiLiteral };
  In in = In::kCode;
  bool trimming = false;  // after a line-ending backslash in a multi-line basic string
  const auto at = [&](std::size_t i, std::string_view what) { return text.substr(i, what.size()) == what; };
  // The closing delimiter of a multi-line string may be followed by one or two more quotes, which
  // belong to the string.
  const auto close_multi = [&](std::size_t& i, char quote) {
    i += 2;
    for (int extra = 0; extra < 2 && i + 1 < text.size() && text[i + 1] == quote; ++extra) ++i;
  };
  const std::size_t start = at(0, "\xEF\xBB\xBF") ? 3 : 0;  // a UTF-8 byte order mark, which toml++ skips
  // Where a quote starts a string depends on what toml++ is reading there (fuzz_world and
  // fuzz_pipeline_config found three inputs that a simpler model missed): a key is made of
  // [A-Za-z0-9_-] and ends at any other character, but a bare value (a number, date, boolean or a
  // typo) runs on to whitespace, ']', '}', ',' or '#', quotes and brackets included.
  enum class Expect { kKey, kValue };
  Expect expect = Expect::kKey;
  bool bare_value = false;  // inside a bare value
  std::string nesting;      // '[' (array) and '{' (inline table) of the value being read
  const auto bare_key_char = [](char k) {
    return (k >= 'A' && k <= 'Z') || (k >= 'a' && k <= 'z') || (k >= '0' && k <= '9') || k == '_' || k == '-';
  };
  for (std::size_t i = start; i < text.size(); ++i) {
    const char c = text[i];
    const bool ascii = static_cast<unsigned char>(c) < 0x80;
    switch (in) {
      case In::kCode:
        if (!ascii) return i;
        if (bare_value) {
          if (std::string_view(" \t\r\n]},#").find(c) == std::string_view::npos) break;
          bare_value = false;
        }
        if (c == '#') {
          in = In::kComment;
        } else if (c == '\n') {
          if (nesting.empty()) expect = Expect::kKey;
        } else if (c == '"' || c == '\'') {
          const bool multi = at(i, c == '"' ? "\"\"\"" : "'''");
          in = c == '"' ? (multi ? In::kMultiBasic : In::kBasic) : (multi ? In::kMultiLiteral : In::kLiteral);
          if (multi) i += 2;
        } else if (c == '=') {
          expect = Expect::kValue;
        } else if (c == '[' || c == '{') {
          if (expect == Expect::kValue) nesting.push_back(c);  // else a table header
          if (c == '{') expect = Expect::kKey;
        } else if (c == ']' || c == '}') {
          if (!nesting.empty()) nesting.pop_back();
        } else if (c == ',') {
          expect = !nesting.empty() && nesting.back() == '{' ? Expect::kKey : Expect::kValue;
        } else if (expect == Expect::kValue && c != ' ' && c != '\t' && c != '\r') {
          bare_value = true;
        } else if (expect == Expect::kKey && !bare_key_char(c) && c != '.' && c != ' ' && c != '\t' &&
                   c != '\r') {
          // toml++ refuses the key here, before reading further; treat what follows as a bare value
          bare_value = true;
        }
        break;
      case In::kComment:
        if (c == '\n') in = In::kCode;
        break;
      case In::kBasic:
        if (c == '\\') {
          // Escapes are ASCII; toml++ asks whether the character after a backslash is whitespace.
          if (i + 1 < text.size() && static_cast<unsigned char>(text[i + 1]) >= 0x80) return i + 1;
          ++i;
        } else if (c == '"' || c == '\n') {
          in = In::kCode;
        }
        break;
      case In::kLiteral:
        if (c == '\'' || c == '\n') in = In::kCode;
        break;
      case In::kMultiBasic:
        if (trimming) {
          if (c == ' ' || c == '\t' || c == '\n' || c == '\r') break;
          if (!ascii) return i;
          trimming = false;
        }
        if (c == '\\') {
          std::size_t j = i + 1;
          while (j < text.size() && (text[j] == ' ' || text[j] == '\t')) ++j;
          if (j < text.size() && (text[j] == '\n' || text[j] == '\r')) {
            trimming = true;
            i = j;
          } else if (j < text.size() && static_cast<unsigned char>(text[j]) >= 0x80) {
            return j;  // escapes are ASCII, as above
          } else {
            ++i;  // an escape: the next character is the escaped one
          }
        } else if (at(i, "\"\"\"")) {
          close_multi(i, '"');
          in = In::kCode;
        }
        break;
      case In::kMultiLiteral:
        if (at(i, "'''")) {
          close_multi(i, '\'');
          in = In::kCode;
        }
        break;
    }
  }
  return std::string_view::npos;
}

}  // namespace

std::string ConfigTable::path(std::string_view key) const {
  if (prefix_.empty()) return std::string(key);
  if (key.empty()) return prefix_;
  return prefix_ + "." + std::string(key);
}

std::string ConfigTable::where(std::string_view key) const {
  const toml::node* node = table_;
  if (table_ != nullptr && !key.empty()) node = table_->get(key);
  if (node == nullptr || !node->source().begin) return *source_;
  return fmt::format("{}:{}", *source_, node->source().begin.line);
}

bool ConfigTable::contains(std::string_view key) const {
  return table_ != nullptr && table_->contains(key);
}

std::vector<std::string> ConfigTable::keys() const {
  std::vector<std::pair<std::uint32_t, std::string>> ordered;
  if (table_ != nullptr) {
    for (const auto& [key, node] : *table_) ordered.emplace_back(key.source().begin.line, std::string(key.str()));
  }
  std::stable_sort(ordered.begin(), ordered.end(),
                   [](const auto& a, const auto& b) { return a.first < b.first; });
  std::vector<std::string> out;
  for (auto& [line, key] : ordered) out.push_back(std::move(key));
  return out;
}

template <typename T>
Status ConfigTable::get(std::string_view key, T& out) const {
  if (table_ == nullptr) return {};
  const toml::node* node = table_->get(key);
  if (node == nullptr) return {};
  T value{};
  if (!convert(*node, value)) {
    return make_error("{}: key '{}': expected {}, got {}", where(key), path(key), Expected<T>::kName,
                      type_name(*node));
  }
  out = std::move(value);
  return {};
}

template <typename T>
Status ConfigTable::require(std::string_view key, T& out) const {
  if (!contains(key)) {
    return make_error("{}: missing key '{}' ({})", where(), path(key), Expected<T>::kName);
  }
  return get(key, out);
}

#define RETRACE_CONFIG_INSTANTIATE(T)                                   \
  template Status ConfigTable::get<T>(std::string_view, T&) const;     \
  template Status ConfigTable::require<T>(std::string_view, T&) const;
RETRACE_CONFIG_INSTANTIATE(bool)
RETRACE_CONFIG_INSTANTIATE(int)
RETRACE_CONFIG_INSTANTIATE(std::int64_t)
RETRACE_CONFIG_INSTANTIATE(double)
RETRACE_CONFIG_INSTANTIATE(std::string)
RETRACE_CONFIG_INSTANTIATE(std::vector<double>)
RETRACE_CONFIG_INSTANTIATE(std::vector<std::string>)
#undef RETRACE_CONFIG_INSTANTIATE

Result<ConfigTable> ConfigTable::table(std::string_view key) const {
  if (table_ == nullptr || !table_->contains(key)) return ConfigTable(source_, nullptr, path(key));
  const toml::node* node = table_->get(key);
  if (!node->is_table()) {
    return make_error("{}: key '{}': expected a table, got {}", where(key), path(key), type_name(*node));
  }
  return ConfigTable(source_, node->as_table(), path(key));
}

Result<std::vector<ConfigTable>> ConfigTable::tables(std::string_view key) const {
  std::vector<ConfigTable> out;
  if (table_ == nullptr || !table_->contains(key)) return out;
  const toml::node* node = table_->get(key);
  const toml::array* array = node->as_array();
  if (array == nullptr || !array->is_array_of_tables()) {
    return make_error("{}: key '{}': expected an array of tables ([[{}]]), got {}", where(key), path(key),
                      path(key), type_name(*node));
  }
  for (std::size_t i = 0; i < array->size(); ++i) {
    out.push_back(ConfigTable(source_, (*array)[i].as_table(), fmt::format("{}[{}]", path(key), i)));
  }
  return out;
}

Status ConfigTable::reject_unknown(std::initializer_list<std::string_view> known) const {
  if (table_ == nullptr) return {};
  for (const auto& [key, node] : *table_) {
    bool found = false;
    for (std::string_view k : known) found = found || k == key.str();
    if (!found) {
      std::string list;
      for (std::string_view k : known) list += (list.empty() ? "" : ", ") + std::string(k);
      return make_error("{}:{}: unknown key '{}' (expected one of: {})", *source_, key.source().begin.line,
                        path(key.str()), list);
    }
  }
  return {};
}

Config::Config() = default;
Config::Config(Config&&) noexcept = default;
Config& Config::operator=(Config&&) noexcept = default;
Config::~Config() = default;

Result<Config> Config::parse(std::string_view text, const std::string& source) {
  Config config;
  config.source_ = std::make_shared<const std::string>(source);
  if (const std::size_t bad = non_ascii_outside_strings(text); bad != std::string_view::npos) {
    const std::string_view before = text.substr(0, bad);
    const auto line = std::count(before.begin(), before.end(), '\n') + 1;
    const auto line_start = before.rfind('\n');
    const std::size_t column = line_start == std::string_view::npos ? bad + 1 : bad - line_start;
    return make_error(
        "{}:{}:{}: a character beyond ASCII outside a string or comment (TOML allows none there)", source,
        line, column);
  }
  try {
    config.table_ = std::make_unique<toml::table>(toml::parse(text, source));
  } catch (const toml::parse_error& e) {
    return make_error("{}:{}:{}: {}", source, e.source().begin.line, e.source().begin.column, e.description());
  }
  return config;
}

Result<Config> Config::load_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return make_error("{}: cannot open config file", path);
  std::stringstream text;
  text << in.rdbuf();
  return parse(text.str(), path);
}

ConfigTable Config::root() const { return ConfigTable(source_, table_.get(), ""); }

Result<Config> Config::with_numbers(const std::vector<std::pair<std::string, double>>& values) const {
  Config copy;
  copy.source_ = source_;
  copy.table_ = std::make_unique<toml::table>(*table_);
  for (const auto& [dotted, value] : values) {
    toml::table* table = copy.table_.get();
    std::string_view rest = dotted;
    for (auto dot = rest.find('.'); dot != std::string_view::npos; dot = rest.find('.')) {
      const std::string part(rest.substr(0, dot));
      auto [it, inserted] = table->emplace(part, toml::table{});
      table = it->second.as_table();
      if (table == nullptr)
        return make_error("{}: '{}' is not a table, so '{}' cannot be set", *source_, part, dotted);
      rest.remove_prefix(dot + 1);
    }
    const std::string key(rest);
    if (std::isfinite(value) && value == std::floor(value) && std::abs(value) < 9.0e15) {
      table->insert_or_assign(key, static_cast<std::int64_t>(value));
    } else {
      table->insert_or_assign(key, value);
    }
  }
  return copy;
}

}  // namespace retrace::platform
