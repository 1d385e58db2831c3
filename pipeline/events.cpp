#include "pipeline/events.h"

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <deque>

#include <fcntl.h>
#include <netdb.h>
#include <sys/socket.h>
#include <unistd.h>

#include <nlohmann/json.hpp>

#include "platform/log.h"

namespace retrace::pipeline {
namespace {

// Both refs carry their session: keyframe ids restart per session, so (session, keyframe) is what
// names a keyframe across a map's sessions.
nlohmann::json ref_json(const KeyframeRef& k) {
  return {{"keyframe", k.keyframe},
          {"t_ns", k.t_ns},
          {"s_m", k.s_m},
          {"session", k.session},
          {"camera", k.camera}};
}

// Lines that could not be written (a full disk) wait in a bounded backlog, in order, and go out
// before the next line; a line partly written is finished first, so the file never holds half a
// line followed by another. When the backlog is over its bytes the oldest waiting whole line is
// dropped and counted (lost()).
class FileSink final : public EventSink {
 public:
  FileSink(int fd, std::string path, std::size_t backlog_bytes)
      : fd_(fd), path_(std::move(path)), backlog_bytes_(backlog_bytes) {}
  ~FileSink() override {
    drain();
    lost_ += waiting_.size();
    ::close(fd_);
  }
  void write(std::string_view line) override {
    waiting_.push_back({std::string(line) + '\n', false});
    waiting_bytes_ += waiting_.back().text.size();
    drain();
    // Never the front line once it is partly written: its rest must follow what is in the file.
    const std::size_t droppable = written_of_front_ > 0 ? 1 : 0;
    while (waiting_bytes_ > backlog_bytes_ && waiting_.size() > droppable + 1) {
      waiting_bytes_ -= waiting_[droppable].text.size();
      waiting_.erase(waiting_.begin() + static_cast<std::ptrdiff_t>(droppable));
      ++lost_;
    }
  }
  void flush() override { drain(); }
  std::uint64_t pending() const override { return waiting_.size(); }
  std::uint64_t written_late() const override { return written_late_; }
  std::uint64_t lost() const override { return lost_; }

 private:
  struct Line {
    std::string text;
    bool waited = false;  // a write of it failed before
  };
  void drain() {
    while (!waiting_.empty()) {
      Line& line = waiting_.front();
      const ssize_t n = ::write(fd_, line.text.data() + written_of_front_, line.text.size() - written_of_front_);
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0) {
        count_failure(path_ + ": " + std::strerror(n < 0 ? errno : EIO));
        for (Line& l : waiting_) l.waited = true;
        return;
      }
      written_of_front_ += static_cast<std::size_t>(n);
      if (written_of_front_ < line.text.size()) continue;
      waiting_bytes_ -= line.text.size();
      if (line.waited) ++written_late_;
      waiting_.pop_front();
      written_of_front_ = 0;
    }
  }

  int fd_;
  std::string path_;
  std::size_t backlog_bytes_;
  std::deque<Line> waiting_;
  std::size_t waiting_bytes_ = 0;
  std::size_t written_of_front_ = 0;
  std::uint64_t written_late_ = 0;
  std::uint64_t lost_ = 0;
};

class StdoutSink final : public EventSink {
 public:
  void write(std::string_view line) override {
    std::fwrite(line.data(), 1, line.size(), stdout);
    std::fputc('\n', stdout);
    std::fflush(stdout);
  }
};

class UdpSink final : public EventSink {
 public:
  UdpSink(int fd, sockaddr_storage address, socklen_t length, std::string target)
      : fd_(fd), address_(address), length_(length), target_(std::move(target)) {}
  ~UdpSink() override { ::close(fd_); }
  void write(std::string_view line) override {
    const ssize_t sent = ::sendto(fd_, line.data(), line.size(), MSG_DONTWAIT,
                                  reinterpret_cast<const sockaddr*>(&address_), length_);
    if (sent != static_cast<ssize_t>(line.size())) count_failure(target_ + ": " + std::strerror(errno));
  }

 private:
  int fd_;
  sockaddr_storage address_;
  socklen_t length_;
  std::string target_;
};

}  // namespace

std::string to_json_line(const LoopClosureEvent& e) {
  nlohmann::json j = {{"type", "loop_closure"},
                      {"query", ref_json(e.query)},
                      {"match", ref_json(e.match)},
                      {"score", e.score},
                      {"direction", std::string(to_string(e.direction))},
                      {"accepted", e.accepted},
                      {"reason", e.reason}};
  auto pose_json = [](const std::optional<platform::Pose>& pose) -> nlohmann::json {
    if (!pose) return nullptr;
    const auto& p = *pose;
    return {{"t", {p.t.x(), p.t.y(), p.t.z()}}, {"q", {p.q.w(), p.q.x(), p.q.y(), p.q.z()}}};
  };
  j["relative_pose"] = pose_json(e.relative_pose);
  j["relative_pose_vehicle"] = pose_json(e.relative_pose_vehicle);
  j["pose_source"] = e.pose_source.empty() ? "none" : e.pose_source;
  j["vehicle_direction"] = std::string(to_string(e.direction));
  const Direction view = e.view == Direction::kUnknown ? e.direction : e.view;
  j["view_direction"] = std::string(to_string(view));
  j["view"] = std::string(to_string(view));
  const auto& v = e.verification;
  j["verification"] = {{"method", v.method},
                       {"matches", v.matches},
                       {"inliers", v.inliers},
                       {"sequence_m", v.sequence_m},
                       {"sequence_matches", v.sequence_matches}};
  j["latency_ms"] = e.latency_ms;
  return j.dump();
}

std::string to_json_line(const KeyframeEvent& e) {
  nlohmann::json j = {{"type", "keyframe"}, {"keyframe", e.keyframe.keyframe}, {"t_ns", e.keyframe.t_ns},
                      {"s_m", e.keyframe.s_m}, {"session", e.keyframe.session}, {"camera", e.camera},
                      {"latency_ms", e.latency_ms}};
  if (!e.views.empty()) j["views"] = e.views;
  return j.dump();
}

std::string to_json_line(const StatsEvent& e) {
  nlohmann::json j = {{"type", "stats"},
                      {"t_ns", e.t_ns},
                      {"frames", e.frames},
                      {"keyframes", e.keyframes},
                      {"dropped", e.dropped},
                      {"camera_dropped", e.camera_dropped},
                      {"deadline_misses", e.deadline_misses},
                      {"loop_closures_accepted", e.loop_closures_accepted},
                      {"loop_closures_rejected", e.loop_closures_rejected}};
  return j.dump();
}

std::string to_json_line(const DeviceEvent& e) {
  nlohmann::json j = {{"type", "device"}, {"t_ns", e.t_ns},     {"device", e.device},
                      {"camera", e.camera}, {"status", e.status}};
  if (e.status == "lost" || e.status == "changed") {
    j["message"] = e.message;
  } else {
    j["gap_ms"] = e.gap_ms;
    j["errors"] = e.errors;
  }
  return j.dump();
}

std::string to_json_line(const WriterHealth& e) {
  const nlohmann::json j = {{"type", "health"},         {"writer", e.writer},   {"state", e.state},
                            {"failed_writes", e.failed_writes}, {"pending", e.pending},
                            {"written_late", e.written_late},   {"lost", e.lost},   {"message", e.message}};
  return j.dump();
}

void EventSink::count_failure(std::string_view what) {
  if (failures_++ == 0) platform::logger("events")->warn("event sink failed (further failures counted): {}", what);
}

platform::Result<std::unique_ptr<EventSink>> open_file_sink(const std::string& path, std::size_t backlog_bytes) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
  if (fd < 0) return platform::make_error("{}: cannot open events file: {}", path, std::strerror(errno));
  return std::unique_ptr<EventSink>(new FileSink(fd, path, backlog_bytes));
}

std::unique_ptr<EventSink> make_stdout_sink() { return std::make_unique<StdoutSink>(); }

platform::Result<std::unique_ptr<EventSink>> open_udp_sink(const std::string& host, int port) {
  if (port <= 0 || port > 65535) return platform::make_error("udp sink: port {}: expected 1..65535", port);
  addrinfo hints{};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_DGRAM;
  addrinfo* found = nullptr;
  const std::string service = std::to_string(port);
  if (const int rc = ::getaddrinfo(host.c_str(), service.c_str(), &hints, &found); rc != 0) {
    return platform::make_error("udp sink: cannot resolve '{}': {}", host, ::gai_strerror(rc));
  }
  const int fd = ::socket(found->ai_family, SOCK_DGRAM | SOCK_CLOEXEC, 0);
  if (fd < 0) {
    ::freeaddrinfo(found);
    return platform::make_error("udp sink: socket: {}", std::strerror(errno));
  }
  sockaddr_storage address{};
  std::memcpy(&address, found->ai_addr, found->ai_addrlen);
  const socklen_t length = found->ai_addrlen;
  ::freeaddrinfo(found);
  return std::unique_ptr<EventSink>(new UdpSink(fd, address, length, host + ":" + service));
}

}  // namespace retrace::pipeline
