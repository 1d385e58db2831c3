#include "platform/file_io.h"

#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include "tests/support/test_support.h"

namespace retrace::platform {
namespace {

using ::testing::HasSubstr;

std::string read_all(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

std::vector<std::string> names_in(const std::filesystem::path& directory) {
  std::vector<std::string> names;
  for (const auto& entry : std::filesystem::directory_iterator(directory))
    names.push_back(entry.path().filename());
  return names;
}

TEST(WriteFileAtomically, WritesTheBytesAndLeavesNoTemporaryFile) {
  const retrace::testing::ScratchDir dir("file-io-write");
  const std::string path = dir.file("model.bin");
  const std::vector<std::byte> bytes = {std::byte{0}, std::byte{1}, std::byte{0xFF}, std::byte{'\n'}};
  ASSERT_TRUE(write_file_atomically(path, bytes).ok());
  EXPECT_EQ(read_all(path), std::string("\0\1\xFF\n", 4));
  EXPECT_THAT(names_in(dir.path()), ::testing::ElementsAre("model.bin"));
}

TEST(WriteFileAtomically, WritesAnEmptyFileAndText) {
  const retrace::testing::ScratchDir dir("file-io-text");
  ASSERT_TRUE(write_file_atomically(dir.file("empty"), std::span<const std::byte>()).ok());
  EXPECT_TRUE(std::filesystem::exists(dir.file("empty")));
  EXPECT_EQ(std::filesystem::file_size(dir.file("empty")), 0U);
  ASSERT_TRUE(write_file_atomically(dir.file("recording.yaml"), std::string_view("version: 1\n")).ok());
  EXPECT_EQ(read_all(dir.file("recording.yaml")), "version: 1\n");
}

TEST(WriteFileAtomically, ReplacesAnExistingFile) {
  const retrace::testing::ScratchDir dir("file-io-replace");
  const std::string path = dir.file("out.txt");
  retrace::testing::write_text(path, "an old and longer content\n");
  ASSERT_TRUE(write_file_atomically(path, std::string_view("new\n")).ok());
  EXPECT_EQ(read_all(path), "new\n");
  EXPECT_THAT(names_in(dir.path()), ::testing::ElementsAre("out.txt"));
}

TEST(WriteFileAtomically, IntoAMissingDirectoryFailsNamingThePathAndTheReason) {
  const retrace::testing::ScratchDir dir("file-io-missing");
  const std::string path = dir.file("absent/out.txt");
  auto s = write_file_atomically(path, std::string_view("x"));
  ASSERT_FALSE(s.ok());
  EXPECT_THAT(s.message(), HasSubstr(path));
  EXPECT_THAT(s.message(), HasSubstr("No such file or directory"));
  EXPECT_TRUE(names_in(dir.path()).empty());
}

TEST(WriteFileAtomically, OverADirectoryFailsAndLeavesNoTemporaryFile) {
  // Renaming a file over a non-empty directory fails after the temporary file was written: it is
  // removed again and the directory stays.
  const retrace::testing::ScratchDir dir("file-io-over-dir");
  const std::string path = dir.file("taken");
  std::filesystem::create_directory(path);
  retrace::testing::write_text(dir.file("taken/inside"), "kept\n");
  auto s = write_file_atomically(path, std::string_view("x"));
  ASSERT_FALSE(s.ok());
  EXPECT_THAT(s.message(), HasSubstr(path));
  EXPECT_THAT(s.message(), HasSubstr("cannot rename"));
  EXPECT_THAT(names_in(dir.path()), ::testing::ElementsAre("taken"));
  EXPECT_EQ(read_all(dir.file("taken/inside")), "kept\n");
}

TEST(WriteFileAtomically, InAReadOnlyDirectoryFailsAndKeepsTheOldFile) {
  const retrace::testing::ScratchDir dir("file-io-read-only");
  const std::string path = dir.file("out.txt");
  retrace::testing::write_text(path, "old\n");
  std::filesystem::permissions(dir.path(),
                               std::filesystem::perms::owner_read | std::filesystem::perms::owner_exec);
  const bool writable = ::access(dir.path().c_str(), W_OK) == 0;  // root writes anyway
  auto s = write_file_atomically(path, std::string_view("new\n"));
  std::filesystem::permissions(dir.path(), std::filesystem::perms::owner_all);
  if (writable) GTEST_SKIP() << "running with the right to write into read-only directories";
  ASSERT_FALSE(s.ok());
  EXPECT_THAT(s.message(), HasSubstr(path));
  EXPECT_THAT(s.message(), HasSubstr("Permission denied"));
  EXPECT_EQ(read_all(path), "old\n");
  EXPECT_THAT(names_in(dir.path()), ::testing::ElementsAre("out.txt"));
}

}  // namespace
}  // namespace retrace::platform
