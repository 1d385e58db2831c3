// Shared test fixtures: a seeded RNG whose seed is printed (so a failure can be replayed with
// RETRACE_TEST_SEED=N), scratch folders that are removed afterwards, and the path of the retrace
// binary under test.
#pragma once

#include <cstdint>
#include <filesystem>
#include <random>
#include <string>

namespace retrace::testing {

// The seed for this test: RETRACE_TEST_SEED if set, else `fallback`. Printed through the test log.
std::uint64_t test_seed(std::uint64_t fallback);
std::mt19937_64 seeded_rng(std::uint64_t fallback);

// A fresh empty folder under the build tree's temp dir, removed when the object dies.
class ScratchDir {
 public:
  explicit ScratchDir(const std::string& label);
  ~ScratchDir();
  ScratchDir(const ScratchDir&) = delete;
  ScratchDir& operator=(const ScratchDir&) = delete;
  const std::filesystem::path& path() const { return path_; }
  std::string file(const std::string& name) const { return (path_ / name).string(); }

 private:
  std::filesystem::path path_;
};

void write_text(const std::filesystem::path& path, const std::string& text);

// Path to the `retrace` binary (CTest sets RETRACE_BIN), or empty.
std::string retrace_binary();

// The synthetic forest-small run (seed 7) that the CTest fixture `fixture.forest_small` generates
// for tests registered with FOREST_SMALL; RETRACE_FOREST_SMALL overrides.
std::string forest_small_dir();

// tests/data in the source tree: small real data committed with its licence (tests/data/*/LICENSE).
std::string test_data_dir();

// Runs a shell command, returning its exit status; stdout+stderr go to `output` when given.
int run_command(const std::string& command, std::string* output = nullptr);

}  // namespace retrace::testing
