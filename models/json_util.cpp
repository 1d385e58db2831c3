#include "models/json_util.h"

#include <algorithm>
#include <cstdlib>
#include <set>
#include <vector>

#include <fmt/format.h>

namespace retrace::models::detail {

namespace {

using nlohmann::json;

// Nesting depth of a JSON text, counting only brackets outside strings. Cheap and run before the
// real parser so that "[[[[..." cannot make anything downstream recurse deeply.
int nesting_depth(std::string_view text) {
  int depth = 0;
  int max_depth = 0;
  bool in_string = false;
  bool escaped = false;
  for (const char c : text) {
    if (in_string) {
      if (escaped) {
        escaped = false;
      } else if (c == '\\') {
        escaped = true;
      } else if (c == '"') {
        in_string = false;
      }
      continue;
    }
    if (c == '"') {
      in_string = true;
    } else if (c == '[' || c == '{') {
      max_depth = std::max(max_depth, ++depth);
    } else if (c == ']' || c == '}') {
      --depth;
    }
  }
  return max_depth;
}

// nlohmann's DOM builder with two changes: a syntax error is recorded instead of thrown, and a
// key repeated within one object is an error (nlohmann would silently keep the last value, which
// in a safetensors header would hide a second, conflicting tensor entry).
class StrictDomParser : public nlohmann::detail::json_sax_dom_parser<json> {
 public:
  using Base = nlohmann::detail::json_sax_dom_parser<json>;
  explicit StrictDomParser(json& root) : Base(root, /*allow_exceptions_=*/false) {}

  bool start_object(std::size_t elements) {
    keys_.emplace_back();
    return Base::start_object(elements);
  }
  bool end_object() {
    if (!keys_.empty()) keys_.pop_back();
    return Base::end_object();
  }
  bool key(json::string_t& value) {
    if (!keys_.empty() && !keys_.back().insert(value).second) {
      error_ = fmt::format("duplicate key \"{}\"", value);
      return false;
    }
    return Base::key(value);
  }
  template <typename Exception>
  bool parse_error(std::size_t /*position*/, const std::string& /*last_token*/, const Exception& ex) {
    error_ = ex.what();
    return false;
  }

  const std::string& error() const { return error_; }

 private:
  std::vector<std::set<std::string>> keys_;
  std::string error_;
};

std::string describe(const json& value) {
  switch (value.type()) {
    case json::value_t::null:
      return "null";
    case json::value_t::boolean:
      return "a boolean";
    case json::value_t::number_integer:
    case json::value_t::number_unsigned:
      return "an integer";
    case json::value_t::number_float:
      return "a number";
    case json::value_t::string:
      return "a string";
    case json::value_t::array:
      return "an array";
    case json::value_t::object:
      return "an object";
    default:
      return "an unsupported value";
  }
}

}  // namespace

platform::Result<json> parse_json(std::string_view text, int max_depth, std::string_view what) {
  const int depth = nesting_depth(text);
  if (depth > max_depth) {
    return platform::make_error("{}: JSON nested {} levels deep, at most {} expected", what, depth,
                                max_depth);
  }
  json root;
  StrictDomParser parser(root);
  const bool ok = json::sax_parse(text.begin(), text.end(), &parser);
  if (!ok || !parser.error().empty()) {
    return platform::make_error("{}: invalid JSON: {}", what,
                                parser.error().empty() ? std::string("parse failed") : parser.error());
  }
  return root;
}

double float_for_json(float value) {
  const std::string shortest = fmt::format("{}", value);  // fmt prints the shortest round-trip form
  return std::strtod(shortest.c_str(), nullptr);
}

std::string dump_json(const json& value, int indent) {
  return value.dump(indent, ' ', false, json::error_handler_t::replace);
}

FieldReader::FieldReader(const json& value, std::string path) : value_(value), path_(std::move(path)) {
  if (!value_.is_object()) fail(fmt::format("expected an object, found {}", describe(value_)));
}

std::string FieldReader::field_path(std::string_view key) const { return fmt::format("{}.{}", path_, key); }

void FieldReader::fail(std::string message) {
  if (!error_) error_ = fmt::format("{}: {}", path_, message);
}

void FieldReader::fail_field(std::string_view key, std::string_view message) {
  if (!error_) error_ = fmt::format("{}: {}", field_path(key), message);
}

void FieldReader::absorb(const platform::Status& status) {
  if (!status.ok() && !error_) error_ = status.message();
}

platform::Status FieldReader::status() const {
  if (error_) return platform::Error{*error_};
  return {};
}

bool FieldReader::has(std::string_view key) const {
  return value_.is_object() && value_.find(key) != value_.end();
}

const json* FieldReader::find(std::string_view key, bool required) {
  if (error_ || !value_.is_object()) return nullptr;
  const auto it = value_.find(key);
  if (it == value_.end()) {
    if (required) error_ = fmt::format("{}: missing", field_path(key));
    return nullptr;
  }
  return &*it;
}

std::int64_t FieldReader::integer(std::string_view key, std::int64_t min, std::int64_t max) {
  const json* v = find(key, true);
  if (v == nullptr) return 0;
  std::int64_t result = 0;
  if (v->is_number_unsigned()) {
    const auto u = v->get<std::uint64_t>();
    if (u > static_cast<std::uint64_t>(max)) {
      error_ = fmt::format("{}: {} is out of range [{}, {}]", field_path(key), u, min, max);
      return 0;
    }
    result = static_cast<std::int64_t>(u);
  } else if (v->is_number_integer()) {
    result = v->get<std::int64_t>();
  } else {
    error_ = fmt::format("{}: expected an integer, found {}", field_path(key), describe(*v));
    return 0;
  }
  if (result < min || result > max) {
    error_ = fmt::format("{}: {} is out of range [{}, {}]", field_path(key), result, min, max);
    return 0;
  }
  return result;
}

std::int64_t FieldReader::integer_or(std::string_view key, std::int64_t fallback, std::int64_t min,
                                     std::int64_t max) {
  return has(key) ? integer(key, min, max) : fallback;
}

double FieldReader::number(std::string_view key) {
  const json* v = find(key, true);
  if (v == nullptr) return 0.0;
  if (!v->is_number()) {
    error_ = fmt::format("{}: expected a number, found {}", field_path(key), describe(*v));
    return 0.0;
  }
  return v->get<double>();
}

double FieldReader::number_or(std::string_view key, double fallback) {
  return has(key) ? number(key) : fallback;
}

bool FieldReader::boolean_or(std::string_view key, bool fallback) {
  const json* v = find(key, false);
  if (v == nullptr) return fallback;
  if (!v->is_boolean()) {
    error_ = fmt::format("{}: expected true or false, found {}", field_path(key), describe(*v));
    return fallback;
  }
  return v->get<bool>();
}

std::string FieldReader::string(std::string_view key) {
  const json* v = find(key, true);
  if (v == nullptr) return {};
  if (!v->is_string()) {
    error_ = fmt::format("{}: expected a string, found {}", field_path(key), describe(*v));
    return {};
  }
  return v->get<std::string>();
}

std::string FieldReader::string_or(std::string_view key, std::string fallback) {
  return has(key) ? string(key) : fallback;
}

const json* FieldReader::array(std::string_view key) {
  const json* v = find(key, true);
  if (v != nullptr && !v->is_array()) {
    error_ = fmt::format("{}: expected an array, found {}", field_path(key), describe(*v));
    return nullptr;
  }
  return v;
}

const json* FieldReader::object(std::string_view key) {
  const json* v = find(key, true);
  if (v != nullptr && !v->is_object()) {
    error_ = fmt::format("{}: expected an object, found {}", field_path(key), describe(*v));
    return nullptr;
  }
  return v;
}

const json* FieldReader::optional_object(std::string_view key) { return has(key) ? object(key) : nullptr; }

void FieldReader::allow_only(std::initializer_list<std::string_view> allowed) {
  if (error_ || !value_.is_object()) return;
  for (const auto& item : value_.items()) {
    if (std::find(allowed.begin(), allowed.end(), std::string_view(item.key())) == allowed.end()) {
      error_ = fmt::format("{}: unknown field", field_path(item.key()));
      return;
    }
  }
}

}  // namespace retrace::models::detail
