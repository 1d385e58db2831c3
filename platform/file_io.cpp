#include "platform/file_io.h"

#include <atomic>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

namespace retrace::platform {
namespace {

std::string errno_text(int err) { return std::strerror(err); }

// Creates a file of a name no other writer (thread or process) uses, next to `path`.
int create_temporary(const std::string& path, std::string& temporary) {
  static std::atomic<unsigned> counter{0};
  for (int attempt = 0; attempt < 100; ++attempt) {
    temporary = fmt::format("{}.tmp.{}.{}", path, ::getpid(), counter.fetch_add(1));
    const int fd = ::open(temporary.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
    if (fd >= 0 || errno != EEXIST) return fd;
  }
  errno = EEXIST;
  return -1;
}

Status write_all(int fd, const std::byte* data, std::size_t size, const std::string& path,
                 const std::string& temporary) {
  while (size > 0) {
    const ssize_t n = ::write(fd, data, size);
    if (n < 0) {
      if (errno == EINTR) continue;
      return make_error("{}: write failed (to {}): {}", path, temporary, errno_text(errno));
    }
    data += n;
    size -= static_cast<std::size_t>(n);
  }
  return {};
}

// So that the rename itself survives a power cut; some file systems refuse to fsync a directory,
// which changes nothing about the file's contents, so that is not an error.
void sync_directory(const std::string& path) {
  const std::filesystem::path parent = std::filesystem::path(path).parent_path();
  const int fd = ::open(parent.empty() ? "." : parent.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) return;
  (void)::fsync(fd);
  ::close(fd);
}

}  // namespace

Status write_file_atomically(const std::string& path, std::span<const std::byte> bytes) {
  std::string temporary;
  const int fd = create_temporary(path, temporary);
  if (fd < 0) return make_error("{}: cannot create a temporary file next to it: {}", path, errno_text(errno));
  Status status = write_all(fd, bytes.data(), bytes.size(), path, temporary);
  if (status && ::fsync(fd) != 0)
    status = make_error("{}: fsync failed (of {}): {}", path, temporary, errno_text(errno));
  if (::close(fd) != 0 && status)
    status = make_error("{}: close failed (of {}): {}", path, temporary, errno_text(errno));
  if (status && std::rename(temporary.c_str(), path.c_str()) != 0) {
    status = make_error("{}: cannot rename from {}: {}", path, temporary, errno_text(errno));
  }
  if (!status) {
    ::unlink(temporary.c_str());
    return status;
  }
  sync_directory(path);
  return {};
}

Status write_file_atomically(const std::string& path, std::string_view bytes) {
  return write_file_atomically(path, std::as_bytes(std::span<const char>(bytes.data(), bytes.size())));
}

FileIdentity file_identity(const std::string& path) {
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0) return {};
  return {true, static_cast<std::uint64_t>(st.st_dev), static_cast<std::uint64_t>(st.st_ino),
          static_cast<std::int64_t>(st.st_size),
          static_cast<std::int64_t>(st.st_mtim.tv_sec) * 1'000'000'000 + st.st_mtim.tv_nsec};
}

std::string_view describe_change(const FileIdentity& then, const FileIdentity& now) {
  if (!now.exists) return "removed";
  if (now.device != then.device || now.inode != then.inode) return "replaced";
  return "rewritten";
}

}  // namespace retrace::platform
