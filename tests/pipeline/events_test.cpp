#include "pipeline/events.h"

#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "platform/text.h"
#include "tests/support/test_support.h"

namespace retrace::pipeline {
namespace {

LoopClosureEvent sample_event() {
  LoopClosureEvent e;
  e.query = {42, 123456789, 210.5, 3};
  e.match = {7, 1000, 30.25, 2};
  e.score = 0.81;
  e.direction = Direction::kOpposite;
  e.accepted = true;
  e.reason = "agrees with 2 of 3 localised neighbours";
  platform::Pose pose;
  pose.t = Eigen::Vector3d(1.0, -2.0, 0.5);
  pose.q = Eigen::Quaterniond(Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitY()));
  e.relative_pose = pose;
  e.latency_ms = {{"encode", 21.5}, {"match", 0.4}, {"total", 30.0}};
  return e;
}

TEST(Events, LoopClosureLineHasTheDocumentedSchema) {
  const nlohmann::json j = nlohmann::json::parse(to_json_line(sample_event()));
  EXPECT_EQ(j["type"], "loop_closure");
  EXPECT_EQ(j["query"]["keyframe"], 42);
  EXPECT_EQ(j["query"]["t_ns"], 123456789);
  EXPECT_DOUBLE_EQ(j["query"]["s_m"].get<double>(), 210.5);
  EXPECT_EQ(j["query"]["session"], 3);
  EXPECT_EQ(j["match"]["keyframe"], 7);
  EXPECT_EQ(j["match"]["session"], 2);
  EXPECT_DOUBLE_EQ(j["score"].get<double>(), 0.81);
  EXPECT_EQ(j["direction"], "opposite");
  EXPECT_EQ(j["accepted"], true);
  EXPECT_EQ(j["reason"], "agrees with 2 of 3 localised neighbours");
  ASSERT_EQ(j["relative_pose"]["t"].size(), 3u);
  ASSERT_EQ(j["relative_pose"]["q"].size(), 4u);
  EXPECT_NEAR(j["relative_pose"]["q"][0].get<double>(), 0.0, 1e-12);  // w first
  EXPECT_NEAR(std::abs(j["relative_pose"]["q"][2].get<double>()), 1.0, 1e-12);
  EXPECT_DOUBLE_EQ(j["latency_ms"]["total"].get<double>(), 30.0);
}

TEST(Events, RejectedMatchHasNullPose) {
  LoopClosureEvent e = sample_event();
  e.accepted = false;
  e.relative_pose.reset();
  const nlohmann::json j = nlohmann::json::parse(to_json_line(e));
  EXPECT_TRUE(j["relative_pose"].is_null());
  EXPECT_EQ(j["accepted"], false);
}

TEST(Events, KeyframeAndStatsLines) {
  const nlohmann::json k = nlohmann::json::parse(to_json_line(KeyframeEvent{{5, 99, 10.0, 1}, 0, {{"capture", 1.5}}}));
  EXPECT_EQ(k["type"], "keyframe");
  EXPECT_EQ(k["keyframe"], 5);
  StatsEvent s;
  s.frames = 100;
  s.dropped = 3;
  s.camera_dropped = 2;
  const nlohmann::json st = nlohmann::json::parse(to_json_line(s));
  EXPECT_EQ(st["type"], "stats");
  EXPECT_EQ(st["frames"], 100);
  EXPECT_EQ(st["dropped"], 3);
  EXPECT_EQ(st["camera_dropped"], 2);
}

TEST(FileSink, AppendsOneLinePerEvent) {
  testing::ScratchDir dir("events");
  const std::string path = dir.file("events.jsonl");
  {
    auto sink = open_file_sink(path);
    ASSERT_TRUE(sink.ok()) << sink.message();
    (*sink)->write(to_json_line(sample_event()));
    (*sink)->write(to_json_line(StatsEvent{}));
  }
  auto text = platform::read_file(path);
  ASSERT_TRUE(text.has_value());
  platform::LineReader lines(*text);
  std::string_view line;
  int count = 0;
  while (lines.next(line)) {
    EXPECT_FALSE(nlohmann::json::parse(line, nullptr, false).is_discarded());
    ++count;
  }
  EXPECT_EQ(count, 2);
  EXPECT_FALSE(open_file_sink(dir.file("missing/dir/events.jsonl")).ok());
}

TEST(UdpSink, DeliversDatagramsToALocalReceiver) {
  const int receiver = ::socket(AF_INET, SOCK_DGRAM, 0);
  ASSERT_GE(receiver, 0);
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  ASSERT_EQ(::bind(receiver, reinterpret_cast<sockaddr*>(&address), sizeof address), 0);
  socklen_t length = sizeof address;
  ASSERT_EQ(::getsockname(receiver, reinterpret_cast<sockaddr*>(&address), &length), 0);
  timeval timeout{2, 0};
  ::setsockopt(receiver, SOL_SOCKET, SO_RCVTIMEO, &timeout, sizeof timeout);

  auto sink = open_udp_sink("127.0.0.1", ntohs(address.sin_port));
  ASSERT_TRUE(sink.ok()) << sink.message();
  const std::string line = to_json_line(sample_event());
  (*sink)->write(line);
  char buffer[4096];
  const ssize_t n = ::recv(receiver, buffer, sizeof buffer, 0);
  ::close(receiver);
  ASSERT_EQ(n, static_cast<ssize_t>(line.size()));
  EXPECT_EQ(std::string(buffer, static_cast<std::size_t>(n)), line);
  EXPECT_EQ((*sink)->failures(), 0u);
}

TEST(UdpSink, UnreachablePeerIsCountedNotFatal) {
  // A port nobody listens on: the kernel answers with ICMP port unreachable, which surfaces as
  // ECONNREFUSED on a later send. Every write returns at once (MSG_DONTWAIT); failures are counted.
  const int probe = ::socket(AF_INET, SOCK_DGRAM, 0);
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  ASSERT_EQ(::bind(probe, reinterpret_cast<sockaddr*>(&address), sizeof address), 0);
  socklen_t length = sizeof address;
  ::getsockname(probe, reinterpret_cast<sockaddr*>(&address), &length);
  ::close(probe);  // the port is now closed
  auto sink = open_udp_sink("127.0.0.1", ntohs(address.sin_port));
  ASSERT_TRUE(sink.ok());
  for (int i = 0; i < 50; ++i) (*sink)->write(to_json_line(StatsEvent{}));  // returns: never blocks
  const std::uint64_t before = (*sink)->failures();
  // A datagram larger than UDP allows fails at once (EMSGSIZE): counted, the next event still goes.
  (*sink)->write(std::string(70000, 'x'));
  EXPECT_EQ((*sink)->failures(), before + 1);
  EXPECT_FALSE(open_udp_sink("127.0.0.1", 70000).ok());
  EXPECT_FALSE(open_udp_sink("no.such.host.invalid", 9).ok());
}

}  // namespace
}  // namespace retrace::pipeline
