// The keyframe database: every keyframe's place descriptor, searched exhaustively for the nearest
// neighbours of a query by squared Euclidean distance (paper III-A).
//
// Storage: int8 codes with one scale per descriptor (symmetric, scale = max|x| / 127), rows padded
// to 64 bytes in one contiguous array: 4096-d costs 4 KiB a keyframe instead of 16 KiB in fp32, and
// the distance is an integer dot product (AVX2 on x86 and NEON on aarch64 when the CPU has them, a
// scalar reference otherwise; all give the same integers). The query is quantized the same way, so
//   d²(q, x) = |q̂|² + |x̂|² - 2 s_q s_x <c_q, c_x>
// is the exact distance between the dequantized vectors q̂, x̂. What the quantization costs in
// recall is measured by `retrace eval` (docs/results.md).
//
// Thread-safety: none; the match stage owns it. add() may reallocate, so no hit outlives an add().
#pragma once

#include <cstdint>
#include <span>
#include <string_view>
#include <vector>

#include "platform/clock.h"

namespace retrace::pipeline {

struct KeyframeInfo {
  std::uint64_t id = 0;
  std::uint32_t session = 0;
  double s_m = 0;            // travelled distance in its session
  platform::TimeNs t_ns = 0;
  int camera = 0;  // the view's camera (RunInputs::cameras index); a rig's keyframe has a row per view
};

struct SearchHit {
  std::size_t row = 0;       // index in the database
  float distance_sq = 0;     // squared Euclidean distance (0..4 for unit vectors)
  // Cosine similarity for unit-norm descriptors: 1 - d²/2, in [-1, 1]; what `tau` thresholds.
  float score() const { return 1.0f - 0.5f * distance_sq; }
};

// Which rows a search may return: the most recent `exclude_recent_m` of travel of the current
// session are skipped (they look like the query because they are where the vehicle just was).
struct SearchFilter {
  std::uint32_t current_session = 0;
  double query_s = 0;
  double exclude_recent_m = 0;
  bool earlier_sessions_only = false;  // the map's rows alone, none of the current session's
};

class KeyframeDatabase {
 public:
  explicit KeyframeDatabase(int dimension);

  int dimension() const { return dimension_; }
  std::size_t size() const { return infos_.size(); }
  const KeyframeInfo& info(std::size_t row) const { return infos_[row]; }
  void reserve(std::size_t rows);
  // What one more row costs: its padded codes, scale, norm and info (vector slack aside).
  std::size_t bytes_per_row() const { return stride_ + 2 * sizeof(float) + sizeof(KeyframeInfo); }

  // Quantizes and stores a descriptor (dimension() floats).
  void add(const KeyframeInfo& info, std::span<const float> descriptor);
  // Stores an already quantized row (as loaded from the map): codes.size() == dimension().
  void add_quantized(const KeyframeInfo& info, std::span<const std::int8_t> codes, float scale);

  // The top_n nearest rows, nearest first; ties broken by row order (deterministic).
  std::vector<SearchHit> search(std::span<const float> query, int top_n, const SearchFilter& filter) const;

  // One row's distance to `query`, as search() computes it.
  SearchHit score_row(std::span<const float> query, std::size_t row) const;

  std::span<const std::int8_t> codes(std::size_t row) const;
  float scale(std::size_t row) const { return scales_[row]; }

  // Which kernel search() uses: "avx2", "neon-dotprod", "neon" or "scalar".
  static std::string_view kernel_name();

 private:
  int dimension_;
  std::size_t stride_;              // dimension rounded up to 64 bytes
  std::vector<std::int8_t> codes_;  // size() * stride_, padding zero
  std::vector<float> scales_;
  std::vector<float> norms_sq_;  // |x̂|² of each dequantized row
  std::vector<KeyframeInfo> infos_;
};

// Symmetric int8 quantization of one vector; returns the scale (0 for an all-zero vector).
float quantize_int8(std::span<const float> values, std::span<std::int8_t> codes);

// Integer dot product of two int8 vectors of equal length (a multiple of 64). The scalar reference
// builds everywhere; each SIMD kernel only on its architecture, and may be called only when its
// cpu_has_*() is true.
using DotInt8Kernel = std::int32_t (*)(const std::int8_t* a, const std::int8_t* b, std::size_t n);
std::int32_t dot_int8_scalar(const std::int8_t* a, const std::int8_t* b, std::size_t n);
#if defined(__x86_64__) || defined(__i386__)
std::int32_t dot_int8_avx2(const std::int8_t* a, const std::int8_t* b, std::size_t n);
#endif
#if defined(__aarch64__)
// Advanced SIMD is mandatory on AArch64: vmull_s8 + vpadalq_s16 (exact int16 products).
std::int32_t dot_int8_neon(const std::int8_t* a, const std::int8_t* b, std::size_t n);
// SDOT (Armv8.2 dot product extension, optional before Armv8.4): vdotq_s32. GCC builds it for any
// -march (a target attribute); clang before 16 only when -march has +dotprod.
#if defined(__ARM_FEATURE_DOTPROD) || !defined(__clang__) || __clang_major__ >= 16
#define RETRACE_HAVE_DOT_INT8_NEON_DOTPROD 1
std::int32_t dot_int8_neon_dotprod(const std::int8_t* a, const std::int8_t* b, std::size_t n);
#endif
#endif
bool cpu_has_avx2();     // false off x86
bool cpu_has_dotprod();  // false off aarch64

struct NamedDotInt8Kernel {
  std::string_view name;
  DotInt8Kernel kernel;
};
// Every kernel this build has that this CPU can run, best last; the first is always "scalar".
std::vector<NamedDotInt8Kernel> available_dot_int8_kernels();

}  // namespace retrace::pipeline
