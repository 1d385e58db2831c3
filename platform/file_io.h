// Writing whole files so that a reader sees the old file or the new one, never half of either:
// model files, ONNX exports, a recording's recording.yaml.
#pragma once

#include <cstddef>
#include <span>
#include <string>
#include <string_view>

#include "platform/result.h"

namespace retrace::platform {

// Writes `bytes` to a new temporary file next to `path` (same directory, so the rename cannot
// cross file systems), fsyncs it, renames it over `path` and fsyncs the directory. On failure
// `path` is left as it was (absent or the old file) and the temporary file is removed; the error
// names the file and the errno text. The new file's mode is 0666 less the umask, as fopen's.
Status write_file_atomically(const std::string& path, std::span<const std::byte> bytes);
Status write_file_atomically(const std::string& path, std::string_view bytes);

}  // namespace retrace::platform
