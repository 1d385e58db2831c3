// `retrace bench database`: search latency of the keyframe database (int8 codes, SIMD integer dot
// products, pipeline/keyframe_database.h) against FAISS IndexFlatL2 (fp32) in the same process, on
// the same seeded random unit vectors, for growing database sizes; plus what int8 costs in recall
// against the exact fp32 top-N, and memory per keyframe.
//
// Two query sets per size: "random" (fresh unit vectors: every stored vector is about equally far,
// d² ≈ 2, the hardest case for a quantized ranking) and "revisit" (a stored vector plus noise, then
// renormalised: what a loop closure looks like). Latency is measured on the random set, one query at
// a time as the match stage issues them; FAISS is also timed on the whole batch, where it uses BLAS.
#include <algorithm>
#include <cmath>
#include <ctime>
#include <memory>
#include <optional>
#include <random>

#include <Eigen/Core>
#include <fmt/format.h>
#include <fmt/ranges.h>
#include <nlohmann/json.hpp>

#ifdef RETRACE_HAVE_FAISS
#include <faiss/IndexFlat.h>
#include <omp.h>
#endif

#include "pipeline/keyframe_database.h"
#include "platform/clock.h"
#include "platform/file_io.h"
#include "platform/result.h"
#include "platform/telemetry.h"
#include "tools/bench/bench_command.h"

namespace retrace::tools {
namespace {

using platform::make_error;
#ifdef RETRACE_HAVE_FAISS
using FaissId = faiss::Index::idx_t;  // FAISS 1.7 (Debian 12); later versions name it faiss::idx_t
#endif

struct DatabaseBenchOptions {
  int dim = 4096;
  std::vector<std::size_t> sizes = {1000, 10000, 100000};
  int queries = 100;
  int top = 5;
  std::uint64_t seed = 1;
  float revisit_noise = 0.5f;  // noise norm relative to the unit vector, before renormalising
  int threads = 1;             // FAISS OpenMP threads (the int8 search is single-threaded)
  std::string json;
};

// Exact fp32 top-N per query, kept while rows stream past.
class ExactTopN {
 public:
  ExactTopN(std::size_t queries, int top) : heaps_(queries), top_(static_cast<std::size_t>(top)) {}
  void offer(std::size_t query, float distance_sq, std::size_t row) {
    auto& heap = heaps_[query];
    const Entry e{distance_sq, row};
    if (heap.size() < top_) {
      heap.push_back(e);
      std::push_heap(heap.begin(), heap.end());
    } else if (e < heap.front()) {
      std::pop_heap(heap.begin(), heap.end());
      heap.back() = e;
      std::push_heap(heap.begin(), heap.end());
    }
  }
  // Rows of one query's top-N, nearest first.
  std::vector<std::size_t> rows(std::size_t query) const {
    auto sorted = heaps_[query];
    std::sort(sorted.begin(), sorted.end());
    std::vector<std::size_t> out;
    for (const Entry& e : sorted) out.push_back(e.row);
    return out;
  }

  // The queries from `first` on.
  struct View {
    const ExactTopN& top;
    std::size_t first;
  };

 private:
  struct Entry {
    float d;
    std::size_t row;
    bool operator<(const Entry& o) const { return d < o.d || (d == o.d && row < o.row); }
  };
  std::vector<std::vector<Entry>> heaps_;
  std::size_t top_;
};

void normalise_columns(Eigen::MatrixXf& m) {
  for (Eigen::Index c = 0; c < m.cols(); ++c) m.col(c).normalize();
}

struct Recall {
  double at_1 = 0;
  double at_n = 0;
};

Recall recall_of(const std::vector<std::vector<std::size_t>>& got, const ExactTopN::View& exact) {
  Recall r;
  for (std::size_t q = 0; q < got.size(); ++q) {
    const auto truth = exact.top.rows(exact.first + q);
    if (!got[q].empty() && !truth.empty() && got[q][0] == truth[0]) r.at_1 += 1;
    std::size_t common = 0;
    for (std::size_t row : got[q]) common += static_cast<std::size_t>(std::count(truth.begin(), truth.end(), row));
    r.at_n += static_cast<double>(common) / static_cast<double>(truth.size());
  }
  r.at_1 /= static_cast<double>(got.size());
  r.at_n /= static_cast<double>(got.size());
  return r;
}

platform::TimeNs process_cpu_ns() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return ts.tv_sec * platform::kNsPerSecond + ts.tv_nsec;
}

// Wall and CPU time of each query. The machine is shared: wall time includes waiting for a core,
// process CPU time does not (and counts every OpenMP thread), so both are reported and the ratio
// is taken on CPU time.
struct QueryTimes {
  platform::LatencyHistogram wall;
  platform::LatencyHistogram cpu;
  template <typename F>
  void time(F&& f) {
    const platform::TimeNs wall_start = platform::now_ns();
    const platform::TimeNs cpu_start = process_cpu_ns();
    f();
    cpu.record(process_cpu_ns() - cpu_start);
    wall.record(platform::now_ns() - wall_start);
  }
};

struct Latency {
  double p50_ms = 0;
  double p99_ms = 0;
};
Latency latency_of(const platform::LatencyHistogram& h) {
  return {platform::ns_to_ms(h.percentile(50)), platform::ns_to_ms(h.percentile(99))};
}

struct EngineResult {
  std::string engine;
  Latency wall;
  Latency cpu;
  double batch_cpu_per_query_ms = -1;  // FAISS batch search, amortised; -1 when not measured
  Recall random;
  Recall revisit;
  double bytes_per_keyframe = 0;
};

struct SizeResult {
  std::size_t size = 0;
  std::vector<EngineResult> engines;
};

std::optional<std::uint64_t> available_memory_bytes() {
  std::ifstream meminfo("/proc/meminfo");
  std::string key;
  std::uint64_t kib = 0;
  std::string unit;
  while (meminfo >> key >> kib >> unit) {
    if (key == "MemAvailable:") return kib * 1024;
  }
  return std::nullopt;
}

struct BenchOutput {
  std::vector<SizeResult> sizes;
  bool faiss = false;
};

platform::Result<BenchOutput> run_database_bench(const DatabaseBenchOptions& o) {
  if (o.dim <= 0 || o.queries <= 0 || o.top <= 0) {
    return make_error("bench database: --dim, --queries and --top must be > 0");
  }
  std::vector<std::size_t> sizes = o.sizes;
  std::sort(sizes.begin(), sizes.end());
  sizes.erase(std::unique(sizes.begin(), sizes.end()), sizes.end());
  if (sizes.empty() || sizes.front() < static_cast<std::size_t>(o.top)) {
    return make_error("bench database: every --sizes entry must be at least --top ({})", o.top);
  }
  const std::size_t largest = sizes.back();
  const auto dim = static_cast<std::size_t>(o.dim);
  const auto nq = static_cast<std::size_t>(o.queries);

  // The int8 database's cost per keyframe: the padded row, its scale and norm, its KeyframeInfo.
  const double int8_bytes =
      static_cast<double>((dim + 63) / 64 * 64 + 2 * sizeof(float) + sizeof(pipeline::KeyframeInfo));
  double needed = int8_bytes * static_cast<double>(largest);
  BenchOutput output;
#ifdef RETRACE_HAVE_FAISS
  output.faiss = true;
  needed += 4.0 * static_cast<double>(dim) * static_cast<double>(largest);
#endif
  if (auto available = available_memory_bytes(); available && needed > 0.9 * static_cast<double>(*available)) {
    return make_error("bench database: {} keyframes of {}-d need {:.1f} GiB but {:.1f} GiB is available; lower --sizes",
                      largest, o.dim, needed / (1 << 30), static_cast<double>(*available) / (1 << 30));
  }

  std::mt19937_64 rng(o.seed);
  std::normal_distribution<float> normal(0.0f, 1.0f);
  auto random_columns = [&](std::size_t cols) {
    Eigen::MatrixXf m(o.dim, static_cast<Eigen::Index>(cols));
    for (Eigen::Index i = 0; i < m.size(); ++i) m.data()[i] = normal(rng);
    normalise_columns(m);
    return m;
  };

  // Queries are columns: 0..nq-1 random, nq..2nq-1 revisits of rows of the first block, which is
  // generated first, so every size sees the same queries.
  const std::size_t first_block = std::min<std::size_t>(sizes.front(), 4096);
  const Eigen::MatrixXf first = random_columns(first_block);
  Eigen::MatrixXf queries(o.dim, static_cast<Eigen::Index>(2 * nq));
  queries.leftCols(static_cast<Eigen::Index>(nq)) = random_columns(nq);
  std::uniform_int_distribution<Eigen::Index> pick(0, static_cast<Eigen::Index>(first_block) - 1);
  const Eigen::MatrixXf noise = random_columns(nq) * o.revisit_noise;
  for (std::size_t q = 0; q < nq; ++q) {
    const auto column = static_cast<Eigen::Index>(q);
    queries.col(static_cast<Eigen::Index>(nq) + column) = (first.col(pick(rng)) + noise.col(column)).normalized();
  }
  const Eigen::VectorXf query_norms = queries.colwise().squaredNorm().transpose();

  pipeline::KeyframeDatabase database(o.dim);
  database.reserve(largest);
#ifdef RETRACE_HAVE_FAISS
  omp_set_num_threads(o.threads);
  faiss::IndexFlatL2 faiss_index(o.dim);
#endif
  ExactTopN exact(2 * nq, o.top);
  std::size_t rows = 0;
  auto add_rows = [&](const Eigen::MatrixXf& chunk) {
    for (Eigen::Index c = 0; c < chunk.cols(); ++c) {
      const std::size_t row = rows + static_cast<std::size_t>(c);
      database.add({row, 0, static_cast<double>(row), 0}, std::span<const float>(chunk.col(c).data(), dim));
    }
#ifdef RETRACE_HAVE_FAISS
    faiss_index.add(chunk.cols(), chunk.data());
#endif
    // The exact fp32 ranking, one matrix product per chunk, independent of FAISS.
    const Eigen::MatrixXf dots = queries.transpose() * chunk;
    const Eigen::RowVectorXf row_norms = chunk.colwise().squaredNorm();
    for (Eigen::Index c = 0; c < chunk.cols(); ++c) {
      for (Eigen::Index q = 0; q < dots.rows(); ++q) {
        exact.offer(static_cast<std::size_t>(q), query_norms(q) + row_norms(c) - 2 * dots(q, c),
                    rows + static_cast<std::size_t>(c));
      }
    }
    rows += static_cast<std::size_t>(chunk.cols());
  };
  add_rows(first);

  const pipeline::SearchFilter no_exclusion{1, 0, 0};  // rows are session 0: nothing excluded
  std::vector<float> query(dim);
  auto query_at = [&](std::size_t q) {
    std::copy_n(queries.col(static_cast<Eigen::Index>(q)).data(), dim, query.begin());
    return std::span<const float>(query);
  };
  auto split_recall = [&](const std::vector<std::vector<std::size_t>>& got, EngineResult& r) {
    const auto mid = got.begin() + static_cast<std::ptrdiff_t>(nq);
    ExactTopN::View random_truth{exact, 0};
    ExactTopN::View revisit_truth{exact, nq};
    r.random = recall_of({got.begin(), mid}, random_truth);
    r.revisit = recall_of({mid, got.end()}, revisit_truth);
  };

  constexpr std::size_t kChunk = 2048;
  for (std::size_t size : sizes) {
    while (rows < size) add_rows(random_columns(std::min(kChunk, size - rows)));
    SizeResult result;
    result.size = size;
    {
      EngineResult r;
      r.engine = fmt::format("int8 {}", pipeline::KeyframeDatabase::kernel_name());
      (void)database.search(query_at(0), o.top, no_exclusion);  // warm-up: page in the rows
      QueryTimes times;
      std::vector<std::vector<std::size_t>> got(2 * nq);
      for (std::size_t q = 0; q < 2 * nq; ++q) {
        const auto span = query_at(q);
        std::vector<pipeline::SearchHit> hits;
        auto search = [&] { hits = database.search(span, o.top, no_exclusion); };
        if (q < nq) {
          times.time(search);
        } else {
          search();
        }
        for (const auto& h : hits) got[q].push_back(h.row);
      }
      r.wall = latency_of(times.wall);
      r.cpu = latency_of(times.cpu);
      split_recall(got, r);
      r.bytes_per_keyframe = int8_bytes;
      result.engines.push_back(r);
    }
#ifdef RETRACE_HAVE_FAISS
    {
      EngineResult r;
      r.engine = "faiss IndexFlatL2 fp32";
      const auto k = static_cast<FaissId>(o.top);
      std::vector<float> distances(2 * nq * static_cast<std::size_t>(o.top));
      std::vector<FaissId> labels(distances.size());
      faiss_index.search(1, query_at(0).data(), k, distances.data(), labels.data());  // warm-up
      QueryTimes times;
      for (std::size_t q = 0; q < nq; ++q) {
        const auto span = query_at(q);
        times.time([&] { faiss_index.search(1, span.data(), k, distances.data(), labels.data()); });
      }
      r.wall = latency_of(times.wall);
      r.cpu = latency_of(times.cpu);
      // The batch of random queries at once (the BLAS path), then all queries for recall.
      QueryTimes batch;
      batch.time([&] { faiss_index.search(static_cast<FaissId>(nq), queries.data(), k, distances.data(), labels.data()); });
      r.batch_cpu_per_query_ms = platform::ns_to_ms(batch.cpu.max()) / static_cast<double>(nq);
      faiss_index.search(static_cast<FaissId>(2 * nq), queries.data(), k, distances.data(), labels.data());
      std::vector<std::vector<std::size_t>> got(2 * nq);
      for (std::size_t q = 0; q < 2 * nq; ++q) {
        for (std::size_t i = 0; i < static_cast<std::size_t>(o.top); ++i) {
          got[q].push_back(static_cast<std::size_t>(labels[q * static_cast<std::size_t>(o.top) + i]));
        }
      }
      split_recall(got, r);
      r.bytes_per_keyframe = static_cast<double>(faiss_index.codes.size()) / static_cast<double>(faiss_index.ntotal);
      result.engines.push_back(r);
    }
#endif
    output.sizes.push_back(std::move(result));
  }
  return output;
}

std::string format_results(const BenchOutput& out, const DatabaseBenchOptions& o) {
  std::string text = fmt::format("{:>9} {:<23} {:>8} {:>8} {:>8} {:>8} {:>10} {:>8} {:>8} {:>9} {:>9} {:>8}\n",
                                 "keyframes", "engine", "wall p50", "wall p99", "cpu p50", "cpu p99", "batch cpu/q",
                                 "rand R@1", fmt::format("rand R@{}", o.top), "visit R@1",
                                 fmt::format("visit R@{}", o.top), "bytes/kf");
  for (const SizeResult& s : out.sizes) {
    for (const EngineResult& e : s.engines) {
      text += fmt::format("{:>9} {:<23} {:>8.3f} {:>8.3f} {:>8.3f} {:>8.3f} {:>10} {:>8.3f} {:>8.3f} {:>9.3f} {:>9.3f} {:>8.0f}\n",
                          s.size, e.engine, e.wall.p50_ms, e.wall.p99_ms, e.cpu.p50_ms, e.cpu.p99_ms,
                          e.batch_cpu_per_query_ms < 0 ? std::string("-") : fmt::format("{:.3f}", e.batch_cpu_per_query_ms),
                          e.random.at_1, e.random.at_n, e.revisit.at_1, e.revisit.at_n, e.bytes_per_keyframe);
    }
    if (s.engines.size() == 2) {
      text += fmt::format("{:>9} {:<23} {:>8.2f} {:>8} {:>8.2f} {:>8.2f}   FAISS time / int8 time; batch: {:.2f}\n", "",
                          "ratio", s.engines[1].wall.p50_ms / s.engines[0].wall.p50_ms, "",
                          s.engines[1].cpu.p50_ms / s.engines[0].cpu.p50_ms,
                          s.engines[1].cpu.p99_ms / s.engines[0].cpu.p99_ms,
                          s.engines[1].batch_cpu_per_query_ms / s.engines[0].cpu.p50_ms);
    }
  }
  text += "times in ms per query (batch: FAISS on all random queries at once, CPU time / queries); R@N: recall of\n"
          "the top-N against the exact fp32 top-N; bytes/kf: memory per keyframe\n";
  if (!out.faiss) text += "FAISS is absent from this build (libfaiss-dev): only the int8 database was measured\n";
  return text;
}

nlohmann::json results_json(const BenchOutput& out, const DatabaseBenchOptions& o, const std::string& command) {
  nlohmann::json j = {{"command", command},   {"dim", o.dim},     {"queries", o.queries}, {"top", o.top},
                      {"seed", o.seed},       {"faiss", out.faiss}, {"faiss_threads", o.threads},
                      {"revisit_noise", o.revisit_noise}, {"sizes", nlohmann::json::array()}};
  for (const SizeResult& s : out.sizes) {
    nlohmann::json engines = nlohmann::json::array();
    for (const EngineResult& e : s.engines) {
      engines.push_back({{"engine", e.engine},
                         {"wall_p50_ms", e.wall.p50_ms},
                         {"wall_p99_ms", e.wall.p99_ms},
                         {"cpu_p50_ms", e.cpu.p50_ms},
                         {"cpu_p99_ms", e.cpu.p99_ms},
                         {"batch_cpu_per_query_ms",
                          e.batch_cpu_per_query_ms < 0 ? nlohmann::json() : nlohmann::json(e.batch_cpu_per_query_ms)},
                         {"recall_at_1_random", e.random.at_1},
                         {"recall_at_n_random", e.random.at_n},
                         {"recall_at_1_revisit", e.revisit.at_1},
                         {"recall_at_n_revisit", e.revisit.at_n},
                         {"bytes_per_keyframe", e.bytes_per_keyframe}});
    }
    nlohmann::json entry = {{"keyframes", s.size}, {"engines", engines}};
    if (s.engines.size() == 2) entry["faiss_over_int8_cpu_p50"] = s.engines[1].cpu.p50_ms / s.engines[0].cpu.p50_ms;
    j["sizes"].push_back(std::move(entry));
  }
  return j;
}

}  // namespace

void add_bench_database_command(CLI::App& bench, int& exit_code) {
  auto options = std::make_shared<DatabaseBenchOptions>();
  auto* cmd = bench.add_subcommand(
      "database", "Keyframe database search latency (int8, SIMD) against FAISS IndexFlatL2 (fp32), and int8 recall");
  cmd->add_option("--dim", options->dim, "descriptor dimension")->capture_default_str();
  cmd->add_option("--sizes", options->sizes,
                  "database sizes, comma separated (1000000 at 4096-d needs about 20 GiB with FAISS)")
      ->delimiter(',')
      ->capture_default_str();
  cmd->add_option("--queries", options->queries, "queries per size and set")->capture_default_str();
  cmd->add_option("--top", options->top, "neighbours per query (N of recall@N)")->capture_default_str();
  cmd->add_option("--seed", options->seed, "seed of the random vectors")->capture_default_str();
  cmd->add_option("--revisit-noise", options->revisit_noise,
                  "norm of the noise added to a stored vector to make a revisit query")
      ->capture_default_str();
  cmd->add_option("--threads", options->threads, "OpenMP threads for FAISS (the int8 search uses one)")
      ->capture_default_str();
  cmd->add_option("--json", options->json, "also write the results as JSON to this file");
  cmd->callback([options, &exit_code] {
    const DatabaseBenchOptions& o = *options;
    fmt::print("bench database: {}-d, sizes {}, {} random + {} revisit queries, top {}, seed {}, kernel {}, faiss {}\n",
               o.dim, fmt::join(o.sizes, ","), o.queries, o.queries, o.top, o.seed,
               pipeline::KeyframeDatabase::kernel_name(),
#ifdef RETRACE_HAVE_FAISS
               fmt::format("IndexFlatL2 on {} thread(s)", o.threads)
#else
               std::string("absent")
#endif
    );
    auto result = run_database_bench(o);
    if (!result) {
      fmt::print(stderr, "{}\n", result.message());
      exit_code = 1;
      return;
    }
    fmt::print("{}", format_results(*result, o));
    if (!o.json.empty()) {
      const std::string command =
          fmt::format("retrace bench database --dim {} --sizes {} --queries {} --top {} --seed {} --threads {}", o.dim,
                      fmt::join(o.sizes, ","), o.queries, o.top, o.seed, o.threads);
      if (auto s = platform::write_file_atomically(o.json, results_json(*result, o, command).dump(2) + "\n");
          !s) {
        fmt::print(stderr, "{}\n", s.message());
        exit_code = 1;
        return;
      }
    }
    exit_code = 0;
  });
}

}  // namespace retrace::tools
