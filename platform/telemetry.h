// Latency telemetry: HDR-style histograms of nanosecond latencies, a per-stage table with deadline
// misses, drops and queue depths (printed as text or JSON), a Chrome trace-event writer whose
// files open in Perfetto (ui.perfetto.dev) and chrome://tracing, and resident-memory sampling.
#pragma once

#include <cstdint>
#include <cstdio>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "platform/clock.h"
#include "platform/result.h"

namespace retrace::platform {

// Log-linear buckets like HdrHistogram at 3 significant digits: values below 2048 ns have a bucket
// each; above, every power of two is split into 1024 equal buckets, so a reported value is at most
// 1/1024 (0.1 %) below the true one. Values up to 2^36 ns (68.7 s) are bucketed; larger ones land in
// the top bucket, while max() stays exact. Mean, min and max are exact.
//
// Memory is fixed at construction (27 648 buckets, 216 KiB), so record() never allocates.
// Thread-safety: none; LatencyProfile guards its histograms.
class LatencyHistogram {
 public:
  static constexpr int kSubBucketBits = 10;
  static constexpr int kHighestBit = 36;
  static constexpr double kRelativeError = 1.0 / (1 << kSubBucketBits);

  LatencyHistogram();

  void record(TimeNs value);  // negative values count as 0
  void merge(const LatencyHistogram& other);

  std::uint64_t count() const { return count_; }
  TimeNs min() const { return count_ == 0 ? 0 : min_; }
  TimeNs max() const { return max_; }
  double mean() const;
  // The nearest-rank percentile: the smallest recorded value v (to bucket precision) with at least
  // p % of the values <= v. p in [0, 100]; 0 for an empty histogram.
  TimeNs percentile(double p) const;

  static std::size_t bucket_of(TimeNs value);
  static TimeNs bucket_lowest(std::size_t bucket);

 private:
  std::vector<std::uint64_t> counts_;
  std::uint64_t count_ = 0;
  TimeNs min_ = 0;
  TimeNs max_ = 0;
  long double sum_ = 0;
};

struct LatencySummary {
  std::uint64_t count = 0;
  double mean_ms = 0;
  double p50_ms = 0;
  double p90_ms = 0;
  double p99_ms = 0;
  double max_ms = 0;
};
LatencySummary summarise(const LatencyHistogram& histogram);

struct QueueStats {
  std::uint64_t dropped = 0;
  std::uint64_t depth_samples = 0;
  std::uint64_t depth_sum = 0;
  std::uint64_t depth_max = 0;
  std::uint64_t depth_last = 0;
  double depth_mean() const { return depth_samples == 0 ? 0 : static_cast<double>(depth_sum) / depth_samples; }
};

// A copy of a LatencyProfile at one moment, for printing.
struct LatencyReport {
  std::vector<std::pair<std::string, LatencySummary>> stages;  // in first-recorded order
  TimeNs budget_ns = 0;
  std::uint64_t events = 0;
  std::uint64_t deadline_misses = 0;
  std::map<std::string, QueueStats> queues;
};

// Per-stage latency histograms keyed by stage name, plus the end-to-end "capture_to_event" one,
// against which deadline misses are counted; and per-queue drop and depth counters.
//
// Thread-safety: every member may be called from any thread; one mutex guards all state. A record
// holds it for well under a microsecond and stages record a few times per frame, so contention is
// negligible at camera rates. Recording a stage name for the first time allocates; after that the
// real-time path allocates nothing.
class LatencyProfile {
 public:
  static constexpr std::string_view kCaptureToEvent = "capture_to_event";

  explicit LatencyProfile(TimeNs budget_ns = 0) : budget_ns_(budget_ns) {}

  void record(std::string_view stage, TimeNs latency_ns);
  // Records capture_to_event and counts a deadline miss when it exceeds the budget (budget 0: none).
  void record_event(TimeNs capture_to_event_ns);
  void count_drop(std::string_view queue, std::uint64_t n = 1);
  void record_queue_depth(std::string_view queue, std::uint64_t depth);

  // The full histogram of one stage (empty if never recorded), e.g. to merge across runs.
  LatencyHistogram histogram(std::string_view stage) const;
  LatencyReport report() const;

 private:
  LatencyHistogram& stage_locked(std::string_view stage);

  mutable std::mutex mutex_;
  TimeNs budget_ns_;
  std::vector<std::pair<std::string, LatencyHistogram>> stages_;  // guarded by mutex_
  std::uint64_t deadline_misses_ = 0;                              // guarded by mutex_
  std::map<std::string, QueueStats, std::less<>> queues_;         // guarded by mutex_
};

// A fixed-width table: one row per stage (count, mean, p50, p90, p99, max in ms), then deadline
// misses and the queues.
std::string format_table(const LatencyReport& report);
// {"budget_ms":..,"events":..,"deadline_misses":..,"stages":{"<name>":{"count":..,"mean_ms":..,
//  "p50_ms":..,"p90_ms":..,"p99_ms":..,"max_ms":..}},"queues":{"<name>":{"dropped":..,
//  "depth_max":..,"depth_mean":..}}}
std::string to_json(const LatencyReport& report);

// The process's resident set size in bytes (/proc/self/statm), or nullopt where it cannot be read.
// Reads into a stack buffer: no allocation, so it may be called on the real-time path.
std::optional<std::uint64_t> resident_bytes();

struct MemoryReport {
  std::uint64_t samples = 0;
  std::uint64_t start_bytes = 0;  // first sample
  std::uint64_t peak_bytes = 0;   // largest sample (not the kernel's high-water mark, which
                                  // includes what happened before the first sample)
  std::uint64_t end_bytes = 0;    // last sample
  // Least-squares slope of resident bytes against the count given with each sample (keyframes):
  // what each one costs once warm-up is spread over the run. 0 with fewer than two counts.
  double growth_bytes_per_count = 0;
};

// Resident memory over a run, sampled against a growing count (keyframes). Running sums only, so
// sampling never allocates. Thread-safety: none; one thread samples.
class MemorySampler {
 public:
  // Samples resident_bytes() at `count`; false (and nothing recorded) where it cannot be read.
  bool sample(std::uint64_t count);
  void add(std::uint64_t count, std::uint64_t bytes);
  MemoryReport report() const;

 private:
  MemoryReport report_;
  // Sums for the slope; x centred on the first count so the products stay well within double precision.
  std::uint64_t first_count_ = 0;
  double sum_x_ = 0, sum_y_ = 0, sum_xx_ = 0, sum_xy_ = 0;
};

// Writes Chrome trace-event JSON (the "JSON Array Format" of the Trace Event Format document):
// complete events ("ph":"X") with ts and dur in microseconds, pid and tid, and the keyframe id in
// args; thread names as metadata events. Events are streamed to the file through a buffer. The
// array format is chosen because its closing ']' is optional: a trace of a run that crashed still
// loads in Perfetto. close() (or the destructor) writes the ']' for strict JSON readers.
//
// Thread-safety: complete() and name_thread() may be called from any thread; a mutex guards the
// buffer and the file.
class TraceWriter {
 public:
  static Result<std::unique_ptr<TraceWriter>> open(const std::string& path);
  ~TraceWriter();
  TraceWriter(const TraceWriter&) = delete;
  TraceWriter& operator=(const TraceWriter&) = delete;

  // One span on the calling thread: start and duration on the monotonic clock (now_ns()).
  void complete(std::string_view name, TimeNs start_ns, TimeNs duration_ns,
                std::optional<std::uint64_t> keyframe = std::nullopt);
  // Names the calling thread in the viewer ("encode", "match", ...).
  void name_thread(std::string_view name);
  // Flushes, closes the array and the file. Idempotent; returns the first write error.
  Status close();

 private:
  TraceWriter(std::FILE* file, std::string path);
  bool begin_event_locked();  // false once closed
  void end_event_locked();
  Status flush_locked();

  std::mutex mutex_;
  std::FILE* file_;          // guarded by mutex_; null once closed
  std::string path_;
  std::string buffer_;       // guarded by mutex_
  bool first_ = true;        // guarded by mutex_
  bool failed_ = false;      // guarded by mutex_
  std::string error_;        // guarded by mutex_
  int pid_;
};

// Times a scope into a trace (when there is one) and a profile stage (when there is one).
class TraceSpan {
 public:
  TraceSpan(TraceWriter* trace, LatencyProfile* profile, std::string_view name,
            std::optional<std::uint64_t> keyframe = std::nullopt)
      : trace_(trace), profile_(profile), name_(name), keyframe_(keyframe), start_ns_(now_ns()) {}
  ~TraceSpan();
  TraceSpan(const TraceSpan&) = delete;
  TraceSpan& operator=(const TraceSpan&) = delete;

 private:
  TraceWriter* trace_;
  LatencyProfile* profile_;
  std::string_view name_;  // must outlive the span (stage names are literals)
  std::optional<std::uint64_t> keyframe_;
  TimeNs start_ns_;
};

}  // namespace retrace::platform
