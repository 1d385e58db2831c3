#include "platform/telemetry.h"

#include <algorithm>
#include <bit>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <iterator>

#include <fcntl.h>
#include <unistd.h>

#include <nlohmann/json.hpp>

namespace retrace::platform {
namespace {

constexpr std::size_t kSubBuckets = std::size_t{1} << LatencyHistogram::kSubBucketBits;
// Values below 2·kSubBuckets are exact; each further power of two adds kSubBuckets buckets.
constexpr std::size_t kBucketCount =
    (LatencyHistogram::kHighestBit - LatencyHistogram::kSubBucketBits) * kSubBuckets + kSubBuckets;
constexpr TimeNs kHighestTrackable = (TimeNs{1} << LatencyHistogram::kHighestBit) - 1;

// Writes events once this much is buffered: a few hundred events, one write(2) for them.
constexpr std::size_t kTraceFlushBytes = 64 * 1024;

// Appends to the trace buffer in place: after warm-up the buffer has its capacity and an event
// costs no allocation.
void append_escaped(std::string& out, std::string_view text) {
  for (const char c : text) {
    if (c == '"' || c == '\\') {
      out += '\\';
      out += c;
    } else if (static_cast<unsigned char>(c) < 0x20) {
      fmt::format_to(std::back_inserter(out), "\\u{:04x}", static_cast<unsigned>(c));
    } else {
      out += c;
    }
  }
}

// Trace timestamps are microseconds; ns/1000 with three decimals keeps full ns precision without
// going through a double. Callers pass non-negative values.
void append_micros(std::string& out, TimeNs ns) { fmt::format_to(std::back_inserter(out), "{}.{:03}", ns / 1000, ns % 1000); }

int current_tid() {
  thread_local const int tid = static_cast<int>(::gettid());
  return tid;
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// LatencyHistogram

LatencyHistogram::LatencyHistogram() : counts_(kBucketCount, 0) {}

std::size_t LatencyHistogram::bucket_of(TimeNs value) {
  const auto v = static_cast<std::uint64_t>(std::clamp<TimeNs>(value, 0, kHighestTrackable));
  if (v < 2 * kSubBuckets) return static_cast<std::size_t>(v);
  const int top_bit = 63 - std::countl_zero(v);
  const int shift = top_bit - kSubBucketBits;  // >= 1
  return static_cast<std::size_t>(shift) * kSubBuckets + static_cast<std::size_t>(v >> shift);
}

TimeNs LatencyHistogram::bucket_lowest(std::size_t bucket) {
  if (bucket < 2 * kSubBuckets) return static_cast<TimeNs>(bucket);
  const std::size_t shift = bucket / kSubBuckets - 1;
  const std::size_t mantissa = bucket - shift * kSubBuckets;  // in [kSubBuckets, 2·kSubBuckets)
  return static_cast<TimeNs>(mantissa << shift);
}

void LatencyHistogram::record(TimeNs value) {
  value = std::max<TimeNs>(value, 0);
  ++counts_[bucket_of(value)];
  min_ = count_ == 0 ? value : std::min(min_, value);
  max_ = std::max(max_, value);
  sum_ += static_cast<long double>(value);
  ++count_;
}

void LatencyHistogram::merge(const LatencyHistogram& other) {
  if (other.count_ == 0) return;
  for (std::size_t i = 0; i < counts_.size(); ++i) counts_[i] += other.counts_[i];
  min_ = count_ == 0 ? other.min_ : std::min(min_, other.min_);
  max_ = std::max(max_, other.max_);
  sum_ += other.sum_;
  count_ += other.count_;
}

double LatencyHistogram::mean() const { return count_ == 0 ? 0 : static_cast<double>(sum_ / count_); }

TimeNs LatencyHistogram::percentile(double p) const {
  if (count_ == 0) return 0;
  p = std::clamp(p, 0.0, 100.0);
  // p·count first, then /100: exact for integer p (99·1000/100 = 990), where p/100·count is not.
  // The small epsilon keeps 99.9·1000 (= 99899.99…) from rounding the rank up.
  const auto rank = std::max<std::uint64_t>(
      1, static_cast<std::uint64_t>(std::ceil(p * static_cast<double>(count_) / 100.0 - 1e-9)));
  if (rank >= count_) return max_;
  std::uint64_t seen = 0;
  for (std::size_t b = 0; b < counts_.size(); ++b) {
    seen += counts_[b];
    if (seen >= rank) return std::clamp(bucket_lowest(b), min_, max_);
  }
  return max_;
}

LatencySummary summarise(const LatencyHistogram& h) {
  return {h.count(),
          h.mean() * 1e-6,
          ns_to_ms(h.percentile(50)),
          ns_to_ms(h.percentile(90)),
          ns_to_ms(h.percentile(99)),
          ns_to_ms(h.max())};
}

// ---------------------------------------------------------------------------------------------
// LatencyProfile

LatencyHistogram& LatencyProfile::stage_locked(std::string_view stage) {
  for (auto& [name, histogram] : stages_) {
    if (name == stage) return histogram;
  }
  return stages_.emplace_back(std::string(stage), LatencyHistogram()).second;
}

void LatencyProfile::record(std::string_view stage, TimeNs latency_ns) {
  const std::lock_guard lock(mutex_);
  stage_locked(stage).record(latency_ns);
}

void LatencyProfile::record_event(TimeNs capture_to_event_ns) {
  const std::lock_guard lock(mutex_);
  stage_locked(kCaptureToEvent).record(capture_to_event_ns);
  if (budget_ns_ > 0 && capture_to_event_ns > budget_ns_) ++deadline_misses_;
}

void LatencyProfile::count_drop(std::string_view queue, std::uint64_t n) {
  const std::lock_guard lock(mutex_);
  auto it = queues_.find(queue);
  if (it == queues_.end()) it = queues_.emplace(std::string(queue), QueueStats{}).first;
  it->second.dropped += n;
}

void LatencyProfile::record_queue_depth(std::string_view queue, std::uint64_t depth) {
  const std::lock_guard lock(mutex_);
  auto it = queues_.find(queue);
  if (it == queues_.end()) it = queues_.emplace(std::string(queue), QueueStats{}).first;
  QueueStats& q = it->second;
  ++q.depth_samples;
  q.depth_sum += depth;
  q.depth_max = std::max(q.depth_max, depth);
  q.depth_last = depth;
}

LatencyHistogram LatencyProfile::histogram(std::string_view stage) const {
  const std::lock_guard lock(mutex_);
  for (const auto& [name, histogram] : stages_) {
    if (name == stage) return histogram;
  }
  return {};
}

LatencyReport LatencyProfile::report() const {
  const std::lock_guard lock(mutex_);
  LatencyReport report;
  report.budget_ns = budget_ns_;
  report.deadline_misses = deadline_misses_;
  for (const auto& [name, histogram] : stages_) {
    report.stages.emplace_back(name, summarise(histogram));
    if (name == kCaptureToEvent) report.events = histogram.count();
  }
  report.queues.insert(queues_.begin(), queues_.end());
  return report;
}

std::string format_table(const LatencyReport& report) {
  std::size_t width = 16;
  for (const auto& [name, s] : report.stages) width = std::max(width, name.size());
  std::string out = fmt::format("{:<{}} {:>8} {:>9} {:>9} {:>9} {:>9} {:>9}\n", "stage", width, "count", "mean ms",
                                "p50 ms", "p90 ms", "p99 ms", "max ms");
  for (const auto& [name, s] : report.stages) {
    out += fmt::format("{:<{}} {:>8} {:>9.2f} {:>9.2f} {:>9.2f} {:>9.2f} {:>9.2f}\n", name, width, s.count, s.mean_ms,
                       s.p50_ms, s.p90_ms, s.p99_ms, s.max_ms);
  }
  if (report.budget_ns > 0) {
    out += fmt::format("deadline misses: {} of {} events over the {:.1f} ms budget\n", report.deadline_misses,
                       report.events, ns_to_ms(report.budget_ns));
  }
  if (!report.queues.empty()) {
    out += fmt::format("{:<{}} {:>8} {:>9} {:>10}\n", "queue", width, "dropped", "depth max", "depth mean");
    for (const auto& [name, q] : report.queues) {
      out += fmt::format("{:<{}} {:>8} {:>9} {:>10.2f}\n", name, width, q.dropped, q.depth_max, q.depth_mean());
    }
  }
  return out;
}

std::string to_json(const LatencyReport& report) {
  nlohmann::json stages = nlohmann::json::object();
  for (const auto& [name, s] : report.stages) {
    stages[name] = {{"count", s.count}, {"mean_ms", s.mean_ms}, {"p50_ms", s.p50_ms},
                    {"p90_ms", s.p90_ms}, {"p99_ms", s.p99_ms}, {"max_ms", s.max_ms}};
  }
  nlohmann::json queues = nlohmann::json::object();
  for (const auto& [name, q] : report.queues) {
    queues[name] = {{"dropped", q.dropped}, {"depth_max", q.depth_max}, {"depth_mean", q.depth_mean()}};
  }
  return nlohmann::json{{"budget_ms", ns_to_ms(report.budget_ns)},
                        {"events", report.events},
                        {"deadline_misses", report.deadline_misses},
                        {"stages", stages},
                        {"queues", queues}}
      .dump();
}

// ---------------------------------------------------------------------------------------------
// Resident memory

std::optional<std::uint64_t> resident_bytes() {
  // statm: "size resident shared text lib data dt", in pages.
  const int fd = ::open("/proc/self/statm", O_RDONLY | O_CLOEXEC);
  if (fd < 0) return std::nullopt;
  char text[128];
  const ssize_t n = ::read(fd, text, sizeof(text) - 1);
  ::close(fd);
  if (n <= 0) return std::nullopt;
  text[n] = '\0';
  char* end = nullptr;
  std::strtoull(text, &end, 10);  // size
  if (end == text) return std::nullopt;
  const char* resident = end;
  const unsigned long long pages = std::strtoull(resident, &end, 10);
  if (end == resident) return std::nullopt;
  const long page = ::sysconf(_SC_PAGESIZE);
  return static_cast<std::uint64_t>(pages) * static_cast<std::uint64_t>(page > 0 ? page : 4096);
}

bool MemorySampler::sample(std::uint64_t count) {
  const auto bytes = resident_bytes();
  if (!bytes) return false;
  add(count, *bytes);
  return true;
}

void MemorySampler::add(std::uint64_t count, std::uint64_t bytes) {
  if (report_.samples == 0) {
    report_.start_bytes = bytes;
    first_count_ = count;
  }
  ++report_.samples;
  report_.peak_bytes = std::max(report_.peak_bytes, bytes);
  report_.end_bytes = bytes;
  const double x = static_cast<double>(count) - static_cast<double>(first_count_);
  const double y = static_cast<double>(bytes) - static_cast<double>(report_.start_bytes);
  sum_x_ += x;
  sum_y_ += y;
  sum_xx_ += x * x;
  sum_xy_ += x * y;
}

MemoryReport MemorySampler::report() const {
  MemoryReport out = report_;
  const auto n = static_cast<double>(report_.samples);
  const double spread = n * sum_xx_ - sum_x_ * sum_x_;
  out.growth_bytes_per_count =
      report_.samples >= 2 && spread > 0 ? (n * sum_xy_ - sum_x_ * sum_y_) / spread : 0;
  return out;
}

// ---------------------------------------------------------------------------------------------
// TraceWriter

Result<std::unique_ptr<TraceWriter>> TraceWriter::open(const std::string& path) {
  std::FILE* file = std::fopen(path.c_str(), "w");
  if (file == nullptr) return make_error("{}: cannot write the trace: {}", path, std::strerror(errno));
  return std::unique_ptr<TraceWriter>(new TraceWriter(file, path));
}

TraceWriter::TraceWriter(std::FILE* file, std::string path)
    : file_(file), path_(std::move(path)), pid_(static_cast<int>(::getpid())) {
  buffer_.reserve(kTraceFlushBytes + 1024);
  buffer_ = "[\n";
}

TraceWriter::~TraceWriter() { (void)close(); }

bool TraceWriter::begin_event_locked() {
  if (file_ == nullptr) return false;
  if (!first_) buffer_ += ",\n";
  first_ = false;
  return true;
}

void TraceWriter::end_event_locked() {
  if (buffer_.size() >= kTraceFlushBytes) (void)flush_locked();
}

Status TraceWriter::flush_locked() {
  if (!buffer_.empty() && !failed_) {
    if (std::fwrite(buffer_.data(), 1, buffer_.size(), file_) != buffer_.size() || std::fflush(file_) != 0) {
      failed_ = true;
      error_ = fmt::format("{}: writing the trace: {}", path_, std::strerror(errno));
    }
  }
  buffer_.clear();
  if (failed_) return Error{error_};
  return {};
}

void TraceWriter::complete(std::string_view name, TimeNs start_ns, TimeNs duration_ns,
                           std::optional<std::uint64_t> keyframe) {
  const int tid = current_tid();
  const std::lock_guard lock(mutex_);
  if (!begin_event_locked()) return;
  buffer_ += R"({"name":")";
  append_escaped(buffer_, name);
  buffer_ += R"(","cat":"retrace","ph":"X","ts":)";
  append_micros(buffer_, std::max<TimeNs>(start_ns, 0));
  buffer_ += R"(,"dur":)";
  append_micros(buffer_, std::max<TimeNs>(duration_ns, 0));
  fmt::format_to(std::back_inserter(buffer_), R"(,"pid":{},"tid":{})", pid_, tid);
  if (keyframe) fmt::format_to(std::back_inserter(buffer_), R"(,"args":{{"keyframe":{}}})", *keyframe);
  buffer_ += '}';
  end_event_locked();
}

void TraceWriter::name_thread(std::string_view name) {
  const int tid = current_tid();
  const std::lock_guard lock(mutex_);
  if (!begin_event_locked()) return;
  fmt::format_to(std::back_inserter(buffer_), R"({{"name":"thread_name","ph":"M","pid":{},"tid":{},"args":{{"name":")",
                 pid_, tid);
  append_escaped(buffer_, name);
  buffer_ += "\"}}";
  end_event_locked();
}

Status TraceWriter::close() {
  const std::lock_guard lock(mutex_);
  if (file_ == nullptr) return failed_ ? Status{Error{error_}} : Status{};
  buffer_ += "\n]\n";
  Status status = flush_locked();
  if (std::fclose(file_) != 0 && status) {
    failed_ = true;
    error_ = fmt::format("{}: closing the trace: {}", path_, std::strerror(errno));
    status = Error{error_};
  }
  file_ = nullptr;
  return status;
}

TraceSpan::~TraceSpan() {
  if (trace_ == nullptr && profile_ == nullptr) return;
  const TimeNs duration = now_ns() - start_ns_;
  if (profile_ != nullptr) profile_->record(name_, duration);
  if (trace_ != nullptr) trace_->complete(name_, start_ns_, duration, keyframe_);
}

}  // namespace retrace::platform
