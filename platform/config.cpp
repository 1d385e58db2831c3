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
