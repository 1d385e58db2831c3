// DBC parsing: a tokenizer that keeps line and column, and a statement parser that reads BO_/SG_
// strictly and skips the sections it does not need up to their terminating ';'.
#include "drivers/can/dbc/dbc.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <optional>

#include <fmt/format.h>

#include "platform/text.h"

namespace retrace::drivers::dbc {
namespace {

using platform::make_error;

enum class Kind { kIdent, kNumber, kString, kPunct, kEnd };

struct Token {
  Kind kind = Kind::kEnd;
  std::string_view text;
  int line = 0;
  int column = 0;
};

constexpr std::uint32_t kExtendedFlag = 0x80000000u;
constexpr std::string_view kIndependentSignals = "VECTOR__INDEPENDENT_SIG_MSG";

// Sections that carry nothing odometry needs; each ends with ';'.
constexpr std::array<std::string_view, 27> kSkipped = {
    "CM_",          "BA_DEF_",          "BA_",         "VAL_",
    "VAL_TABLE_",   "BA_DEF_DEF_",      "BO_TX_BU_",   "EV_",
    "ENVVAR_DATA_", "SGTYPE_",          "SIG_GROUP_",  "BA_DEF_REL_",
    "BA_REL_",      "BA_DEF_DEF_REL_",  "BU_SG_REL_",  "BU_EV_REL_",
    "BU_BO_REL_",   "SG_MUL_VAL_",      "CAT_DEF_",    "CAT_",
    "FILTER",       "SIG_TYPE_REF_",    "SGTYPE_VAL_", "BA_DEF_SGTYPE_",
    "BA_SGTYPE_",   "SIGTYPE_VALTYPE_", "EV_DATA_"};

bool ident_start(char c) { return (c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z') || c == '_'; }
bool digit(char c) { return c >= '0' && c <= '9'; }

std::string describe(const Token& t) {
  if (t.kind == Kind::kEnd) return "end of file";
  return fmt::format("'{}'", t.text.substr(0, 40));
}

class Parser {
 public:
  Parser(std::string_view text, std::string source) : text_(text), source_(std::move(source)) {}

  platform::Result<Database> run() {
    if (auto s = tokenize(); !s) return s.error();
    Database db;
    db.source = source_;
    Message* current = nullptr;
    bool skipping_message = false;
    while (peek().kind != Kind::kEnd) {
      const Token keyword = next();
      if (keyword.kind != Kind::kIdent) return fail(keyword, "a section keyword (BO_, SG_, CM_, ...)");
      const std::string_view k = keyword.text;
      platform::Status status;
      if (k == "VERSION") {
        if (auto v = expect(Kind::kString, "a quoted version string"); !v) return v.error();
      } else if (k == "NS_") {
        status = skip_new_symbols(keyword);
      } else if (k == "BS_" || k == "BU_") {
        if (auto c = expect_punct(':'); !c) return c.error();
        while (peek().kind != Kind::kEnd && peek().line == keyword.line) {
          const Token node = next();
          if (k == "BU_") {
            if (node.kind != Kind::kIdent) return fail(node, "a node name");
            db.nodes.emplace_back(node.text);
          }
        }
      } else if (k == "BO_") {
        auto message = parse_message(keyword);
        if (!message) return message.error();
        skipping_message = message->name == kIndependentSignals;
        if (skipping_message) {
          current = nullptr;
          continue;
        }
        for (const auto& other : db.messages) {
          if (other.id == message->id && other.extended == message->extended) {
            return make_error("{}:{}:{}: message '{}' has the identifier of message '{}' (line {})", source_,
                              keyword.line, keyword.column, message->name, other.name, other.line);
          }
          if (other.name == message->name) {
            return make_error("{}:{}:{}: message '{}' is defined twice (first on line {})", source_,
                              keyword.line, keyword.column, message->name, other.line);
          }
        }
        db.messages.push_back(std::move(message).value());
        current = &db.messages.back();
      } else if (k == "SG_") {
        if (!current && !skipping_message) {
          return make_error("{}:{}:{}: signal outside a message: expected a BO_ line before SG_", source_,
                            keyword.line, keyword.column);
        }
        Message scratch;
        auto signal = parse_signal(keyword, current ? *current : scratch);
        if (!signal) return signal.error();
        if (current) current->signals.push_back(std::move(signal).value());
      } else if (k == "SIG_VALTYPE_") {
        status = check_valtype(keyword);
      } else if (std::find(kSkipped.begin(), kSkipped.end(), k) != kSkipped.end()) {
        status = skip_statement(keyword);
      } else {
        return fail(keyword, "a section keyword (BO_, SG_, CM_, BA_, VAL_, ...)");
      }
      if (!status) return status.error();
    }
    return db;
  }

 private:
  platform::Error fail(const Token& t, std::string_view expected) {
    return make_error("{}:{}:{}: expected {}, got {}", source_, t.line, t.column, expected, describe(t));
  }

  platform::Status tokenize() {
    int line = 1;
    std::size_t line_start = 0;
    std::size_t i = 0;
    while (i < text_.size()) {
      const char c = text_[i];
      if (c == '\n') {
        ++line;
        line_start = ++i;
        continue;
      }
      if (c == ' ' || c == '\t' || c == '\r') {
        ++i;
        continue;
      }
      Token t;
      t.line = line;
      t.column = static_cast<int>(i - line_start) + 1;
      const std::size_t start = i;
      if (ident_start(c)) {
        while (i < text_.size() && (ident_start(text_[i]) || digit(text_[i]))) ++i;
        t.kind = Kind::kIdent;
      } else if (digit(c) || (c == '.' && i + 1 < text_.size() && digit(text_[i + 1]))) {
        while (i < text_.size() && (digit(text_[i]) || text_[i] == '.')) ++i;
        if (i < text_.size() && (text_[i] == 'e' || text_[i] == 'E')) {
          std::size_t j = i + 1;
          if (j < text_.size() && (text_[j] == '+' || text_[j] == '-')) ++j;
          if (j < text_.size() && digit(text_[j])) {
            i = j;
            while (i < text_.size() && digit(text_[i])) ++i;
          }
        }
        t.kind = Kind::kNumber;
      } else if (c == '"') {
        ++i;
        while (i < text_.size() && text_[i] != '"') {
          if (text_[i] == '\\' && i + 1 < text_.size()) ++i;
          if (text_[i] == '\n') {
            ++line;
            line_start = i + 1;
          }
          ++i;
        }
        if (i >= text_.size()) {
          return make_error("{}:{}:{}: unterminated string: expected a closing '\"'", source_, t.line,
                            t.column);
        }
        ++i;
        t.kind = Kind::kString;
      } else if (std::string_view(":|@+-()[],;").find(c) != std::string_view::npos) {
        ++i;
        t.kind = Kind::kPunct;
      } else {
        return make_error("{}:{}:{}: unexpected character '{}'", source_, t.line, t.column,
                          static_cast<unsigned char>(c) < 0x20 || static_cast<unsigned char>(c) > 0x7E
                              ? fmt::format("\\x{:02X}", static_cast<unsigned char>(c))
                              : std::string(1, c));
      }
      t.text = text_.substr(start, i - start);
      tokens_.push_back(t);
    }
    end_.line = line;
    end_.column = static_cast<int>(text_.size() - line_start) + 1;
    return {};
  }

  const Token& peek() const { return pos_ < tokens_.size() ? tokens_[pos_] : end_; }
  Token next() { return pos_ < tokens_.size() ? tokens_[pos_++] : end_; }

  platform::Result<Token> expect(Kind kind, std::string_view expected) {
    const Token t = next();
    if (t.kind != kind) return fail(t, expected);
    return t;
  }
  platform::Status expect_punct(char c) {
    const Token t = next();
    if (t.kind != Kind::kPunct || t.text[0] != c) return fail(t, fmt::format("'{}'", c));
    return {};
  }
  bool accept_punct(char c) {
    if (peek().kind == Kind::kPunct && peek().text[0] == c) {
      ++pos_;
      return true;
    }
    return false;
  }

  // A decimal number with an optional sign.
  platform::Result<double> number(std::string_view expected) {
    double sign = 1;
    if (accept_punct('-'))
      sign = -1;
    else
      accept_punct('+');
    const Token t = next();
    if (t.kind != Kind::kNumber) return fail(t, expected);
    const auto value = platform::parse_double(t.text);
    if (!value) return fail(t, expected);
    return sign * *value;
  }
  platform::Result<std::uint64_t> unsigned_integer(std::string_view expected, std::uint64_t max) {
    const Token t = next();
    const auto value = t.kind == Kind::kNumber ? platform::parse_uint64(t.text) : std::nullopt;
    if (!value || *value > max) return fail(t, expected);
    return *value;
  }

  platform::Status skip_statement(const Token& keyword) {
    while (peek().kind != Kind::kEnd) {
      const Token t = next();
      if (t.kind == Kind::kPunct && t.text[0] == ';') return {};
    }
    return make_error("{}:{}:{}: {} section is not terminated: expected ';' before the end of the file",
                      source_, keyword.line, keyword.column, keyword.text);
  }

  // "NS_ :" is followed by indented symbol names, up to the first token at the start of a line.
  platform::Status skip_new_symbols(const Token& keyword) {
    if (auto c = expect_punct(':'); !c) return c;
    while (peek().kind != Kind::kEnd && (peek().line == keyword.line || peek().column > 1)) ++pos_;
    return {};
  }

  platform::Result<Message> parse_message(const Token& keyword) {
    Message m;
    m.line = keyword.line;
    const Token id_token = peek();
    auto id = unsigned_integer("a message identifier (decimal, bit 31 = extended)", 0xFFFFFFFFull);
    if (!id) return id.error();
    auto name = expect(Kind::kIdent, "a message name");
    if (!name) return name.error();
    m.name = std::string(name->text);
    if (auto c = expect_punct(':'); !c) return c.error();
    const Token dlc_token = peek();
    auto dlc = unsigned_integer("a message length in bytes (0..8)", 255);
    if (!dlc) return dlc.error();
    if (peek().kind == Kind::kIdent && peek().line == keyword.line) m.transmitter = std::string(next().text);
    if (m.name == kIndependentSignals) return m;
    m.extended = (*id & kExtendedFlag) != 0;
    m.id = static_cast<std::uint32_t>(*id & ~kExtendedFlag);
    if (m.id > (m.extended ? 0x1FFFFFFFu : 0x7FFu)) {
      return make_error(
          "{}:{}:{}: message '{}': identifier {} exceeds {} bits (extended identifiers have "
          "bit 31 set)",
          source_, id_token.line, id_token.column, m.name, *id, m.extended ? 29 : 11);
    }
    if (*dlc > 8) {
      return make_error("{}:{}:{}: message '{}': length {} is more than 8 bytes (CAN FD is not supported)",
                        source_, dlc_token.line, dlc_token.column, m.name, *dlc);
    }
    m.length = static_cast<int>(*dlc);
    return m;
  }

  platform::Result<Signal> parse_signal(const Token& keyword, const Message& message) {
    Signal s;
    s.line = keyword.line;
    auto name = expect(Kind::kIdent, "a signal name");
    if (!name) return name.error();
    s.name = std::string(name->text);
    if (peek().kind == Kind::kIdent) {
      const Token mux = next();
      const bool is_mux =
          mux.text == "M" || (mux.text.size() > 1 && mux.text[0] == 'm' && digit(mux.text[1]));
      if (is_mux) {
        return make_error("{}:{}:{}: signal '{}': multiplexed signals ('{}') are not supported", source_,
                          mux.line, mux.column, s.name, mux.text);
      }
      return fail(mux, "':' after the signal name");
    }
    if (auto c = expect_punct(':'); !c) return c.error();
    const Token start_token = peek();
    auto start = unsigned_integer("a start bit (0..63)", 63);
    if (!start) return start.error();
    if (auto c = expect_punct('|'); !c) return c.error();
    auto length = unsigned_integer("a signal length in bits (1..64)", 64);
    if (!length) return length.error();
    if (auto c = expect_punct('@'); !c) return c.error();
    const Token order = next();
    if (order.kind != Kind::kNumber || (order.text != "0" && order.text != "1")) {
      return fail(order, "byte order '0' (Motorola) or '1' (Intel)");
    }
    const Token sign = next();
    if (sign.kind != Kind::kPunct || (sign.text[0] != '+' && sign.text[0] != '-')) {
      return fail(sign, "sign '+' (unsigned) or '-' (signed)");
    }
    if (auto c = expect_punct('('); !c) return c.error();
    auto factor = number("a factor");
    if (!factor) return factor.error();
    if (auto c = expect_punct(','); !c) return c.error();
    auto offset = number("an offset");
    if (!offset) return offset.error();
    if (auto c = expect_punct(')'); !c) return c.error();
    if (auto c = expect_punct('['); !c) return c.error();
    auto minimum = number("a minimum");
    if (!minimum) return minimum.error();
    if (auto c = expect_punct('|'); !c) return c.error();
    auto maximum = number("a maximum");
    if (!maximum) return maximum.error();
    if (auto c = expect_punct(']'); !c) return c.error();
    auto unit = expect(Kind::kString, "a quoted unit");
    if (!unit) return unit.error();
    s.unit = std::string(unit->text.substr(1, unit->text.size() - 2));
    while (peek().kind == Kind::kIdent && peek().line == unit->line) {
      s.receivers.emplace_back(next().text);
      if (!accept_punct(',')) break;
    }
    s.minimum = *minimum;
    s.maximum = *maximum;
    s.field.id = message.id;
    s.field.extended = message.extended;
    s.field.start_bit = static_cast<int>(*start);
    s.field.length = static_cast<int>(*length);
    s.field.big_endian = order.text == "0";
    s.field.is_signed = sign.text[0] == '-';
    s.field.factor = *factor;
    s.field.offset = *offset;
    if (message.name.empty()) return s;  // a signal of the independent pseudo-message: not checked
    if (auto v = validate(s.field); !v) {
      return make_error("{}:{}:{}: signal '{}': {}", source_, start_token.line, start_token.column, s.name,
                        v.message());
    }
    if (bytes_needed(s.field) > message.length) {
      return make_error("{}:{}:{}: signal '{}' needs {} bytes but message '{}' has {}", source_,
                        start_token.line, start_token.column, s.name, bytes_needed(s.field), message.name,
                        message.length);
    }
    for (const auto& other : message.signals) {
      if (other.name == s.name) {
        return make_error("{}:{}:{}: signal '{}' is defined twice in message '{}' (first on line {})",
                          source_, name->line, name->column, s.name, message.name, other.line);
      }
    }
    return s;
  }

  // SIG_VALTYPE_ id name : 1|2 ;  marks a signal as IEEE float/double, which a bit field cannot decode.
  platform::Status check_valtype(const Token& keyword) {
    auto id = unsigned_integer("a message identifier", 0xFFFFFFFFull);
    if (!id) return id.error();
    auto name = expect(Kind::kIdent, "a signal name");
    if (!name) return name.error();
    if (auto c = expect_punct(':'); !c) return c;
    const Token type = next();
    if (type.kind != Kind::kNumber || (type.text != "0" && type.text != "1" && type.text != "2")) {
      return fail(type, "value type 0 (integer), 1 (float) or 2 (double)");
    }
    if (type.text != "0") {
      return make_error("{}:{}:{}: signal '{}': floating-point signals (SIG_VALTYPE_ {}) are not supported",
                        source_, keyword.line, keyword.column, name->text, type.text);
    }
    return expect_punct(';');
  }

  std::string_view text_;
  std::string source_;
  std::vector<Token> tokens_;
  std::size_t pos_ = 0;
  Token end_;
};

}  // namespace

const Message* Database::find_message(std::string_view name) const {
  for (const auto& m : messages) {
    if (m.name == name) return &m;
  }
  return nullptr;
}

platform::Result<Signal> Database::find_signal(std::string_view message, std::string_view signal) const {
  const Message* m = find_message(message);
  if (!m) {
    std::string names;
    for (const auto& other : messages) names += (names.empty() ? "" : ", ") + other.name;
    return make_error("{}: no message '{}' (messages: {})", source, message, names.empty() ? "none" : names);
  }
  std::string names;
  for (const auto& s : m->signals) {
    if (s.name == signal) return s;
    names += (names.empty() ? "" : ", ") + s.name;
  }
  return make_error("{}: message '{}' (line {}) has no signal '{}' (signals: {})", source, message, m->line,
                    signal, names.empty() ? "none" : names);
}

platform::Result<Database> parse(std::string_view text, const std::string& source) {
  return Parser(text, source).run();
}

platform::Result<Database> load(const std::string& path) {
  const auto text = platform::read_file(path);
  if (!text) return make_error("{}: cannot read the DBC file", path);
  return parse(*text, path);
}

}  // namespace retrace::drivers::dbc
