// Writing whole files so that a reader sees the old file or the new one, never half of either:
// model files, ONNX exports, a recording's recording.yaml. And noticing that a file changed on
// disk under a running process (a model file replaced under the service).
#pragma once

#include <cstddef>
#include <cstdint>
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

// What a file on disk is now: which inode, how large, when last written. Two differ when the file
// was replaced (a rename over it), rewritten in place (cp onto it, a truncation) or removed.
struct FileIdentity {
  bool exists = false;
  std::uint64_t device = 0;
  std::uint64_t inode = 0;
  std::int64_t size = 0;
  std::int64_t mtime_ns = 0;
  bool operator==(const FileIdentity&) const = default;
};
FileIdentity file_identity(const std::string& path);
// "replaced", "rewritten" or "removed": how `now` differs from `then` (which existed).
std::string_view describe_change(const FileIdentity& then, const FileIdentity& now);

}  // namespace retrace::platform
