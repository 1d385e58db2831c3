// Exception-free helpers for reading the JSON that model files carry. nlohmann::json throws on
// type mismatches and parse errors; everything here checks types first and reports the first
// problem as an Error naming the field path ("network.backbone.blocks[1].channels"), so loading a
// model never throws. Internal to models/.
#pragma once

#include <cstdint>
#include <initializer_list>
#include <optional>
#include <string>
#include <string_view>

#include <nlohmann/json.hpp>

#include "platform/result.h"

namespace retrace::models::detail {

// Parses `text` as one JSON value. Nesting deeper than `max_depth` is refused before parsing, so a
// hostile header cannot exhaust the stack; `what` names the text in the error ("model header").
platform::Result<nlohmann::json> parse_json(std::string_view text, int max_depth, std::string_view what);

// A float as the double with the fewest decimal digits that still reads back as the same float,
// so 0.485F is written as 0.485 rather than 0.48500001430511475.
double float_for_json(float value);

// Serialises without throwing: invalid UTF-8 in strings is replaced rather than raising.
std::string dump_json(const nlohmann::json& value, int indent = -1);

// Reads fields of one JSON object, remembering the first error (later reads then return defaults
// and report nothing), so parsing code reads as a flat list of fields.
class FieldReader {
 public:
  FieldReader(const nlohmann::json& value, std::string path);

  bool has(std::string_view key) const;
  // Integers must be JSON integers (3.0 is refused) within [min, max].
  std::int64_t integer(std::string_view key, std::int64_t min, std::int64_t max);
  std::int64_t integer_or(std::string_view key, std::int64_t fallback, std::int64_t min, std::int64_t max);
  double number(std::string_view key);
  double number_or(std::string_view key, double fallback);
  bool boolean_or(std::string_view key, bool fallback);
  std::string string(std::string_view key);
  std::string string_or(std::string_view key, std::string fallback);
  // Arrays and objects are returned for the caller to walk; nullptr (and an error if required).
  const nlohmann::json* array(std::string_view key);
  const nlohmann::json* object(std::string_view key);
  const nlohmann::json* optional_object(std::string_view key);

  // Records an error at this object's path (the first one wins).
  void fail(std::string message);
  // Records an error at one field's path: "<path>.<key>: <message>".
  void fail_field(std::string_view key, std::string_view message);
  // Takes over an error from a nested reader or parser.
  void absorb(const platform::Status& status);
  // Records an error if the object has keys outside `allowed`.
  void allow_only(std::initializer_list<std::string_view> allowed);

  const std::string& path() const { return path_; }
  std::string field_path(std::string_view key) const;
  bool ok() const { return !error_.has_value(); }
  platform::Status status() const;

 private:
  const nlohmann::json* find(std::string_view key, bool required);

  const nlohmann::json& value_;
  std::string path_;
  std::optional<std::string> error_;
};

}  // namespace retrace::models::detail
