// Value checks of config loaders (each module's load_options): one message shape for a value out of
// its range, naming the file, line and dotted key, so every loader says it the same way.
#pragma once

#include <string_view>

#include "platform/config.h"
#include "platform/result.h"

namespace retrace::platform {

// Ok when `ok`; else "FILE:LINE: key 'a.b.key': expected EXPECTED".
inline Status expect_value(const ConfigTable& table, bool ok, std::string_view key,
                           std::string_view expected) {
  if (ok) return {};
  return make_error("{}: key '{}': expected {}", table.where(key), table.path(key), expected);
}

}  // namespace retrace::platform
