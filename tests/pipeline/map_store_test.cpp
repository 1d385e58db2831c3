#include "pipeline/map_store.h"

#include <cmath>
#include <fstream>
#include <numeric>

#include <fmt/format.h>
#include <gtest/gtest.h>
#include <sqlite3.h>

#include "platform/text.h"
#include "tests/pipeline/map_store_fixture.h"
#include "tests/support/test_support.h"

namespace retrace::pipeline {
namespace {

using map_test::expect_same;
using map_test::synthetic_keyframe;

MapStore open_or_die(const std::string& path) {
  auto store = MapStore::open(path);
  if (!store) ADD_FAILURE() << store.message();
  return std::move(store).value();
}

// Runs SQL on the file behind the map's back, as another program (or a damaged disk) would.
void raw_sql(const std::string& path, const char* sql) {
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
  char* message = nullptr;
  const int rc = sqlite3_exec(db, sql, nullptr, nullptr, &message);
  EXPECT_EQ(rc, SQLITE_OK) << (message != nullptr ? message : "");
  sqlite3_free(message);
  sqlite3_close(db);
}

TEST(MapStore, KeyframeGeometryRoundTripsAndAVersionOneMapIsMigrated) {
  testing::ScratchDir dir("map_geometry");
  const std::string path = dir.file("map.db");
  KeyframeGeometry geometry;
  geometry.pixels = {{10.5F, 20.25F}, {300.0F, 400.0F}};
  geometry.points = {{0.5F, -0.25F, 6.0F}, {0, 0, 0}};
  geometry.with_depth = 1;
  geometry.descriptors = cv::Mat(2, 32, CV_8U, cv::Scalar(0xA5));
  const auto blob = serialise(geometry);
  {
    MapStore store = open_or_die(path);
    auto session = store.begin_session("s", "", "");
    ASSERT_TRUE(session) << session.message();
    auto k = synthetic_keyframe(7, *session, 0);
    k.geometry = blob;
    ASSERT_TRUE(store.add_keyframe(k.record()));
    auto plain = synthetic_keyframe(7, *session, 1);
    ASSERT_TRUE(store.add_keyframe(plain.record()));
  }
  {
    MapStore store = open_or_die(path);
    KeyframeDatabase database(static_cast<int>(synthetic_keyframe(7, 1, 0).codes.size()));
    std::vector<KeyframeGeometry> loaded;
    auto summary = store.load_keyframes(database, {}, nullptr, &loaded);
    ASSERT_TRUE(summary) << summary.message();
    ASSERT_EQ(loaded.size(), 2u);
    EXPECT_EQ(loaded[0].pixels, geometry.pixels);
    EXPECT_EQ(loaded[0].points, geometry.points);
    EXPECT_EQ(loaded[0].with_depth, 1);
    EXPECT_TRUE(loaded[1].empty()) << "a keyframe stored without geometry has none";
  }
  // A damaged blob is an error that names the file and the keyframe, not a silent empty geometry.
  raw_sql(path, "UPDATE keyframes SET geometry = x'52474530' WHERE keyframe = 0");
  {
    MapStore store = open_or_die(path);
    KeyframeDatabase database(static_cast<int>(synthetic_keyframe(7, 1, 0).codes.size()));
    std::vector<KeyframeGeometry> loaded;
    auto summary = store.load_keyframes(database, {}, nullptr, &loaded);
    ASSERT_FALSE(summary);
    EXPECT_NE(summary.message().find("keyframe 0"), std::string::npos) << summary.message();
    EXPECT_NE(summary.message().find(path), std::string::npos) << summary.message();
  }
  // A version-1 map (no geometry or pose_source columns) opens, gains them, and keeps its rows.
  const std::string old_path = dir.file("v1.db");
  {
    MapStore store = open_or_die(old_path);
    auto session = store.begin_session("old", "", "");
    ASSERT_TRUE(session);
    ASSERT_TRUE(store.add_keyframe(synthetic_keyframe(7, *session, 0).record()));
  }
  raw_sql(old_path,
          "ALTER TABLE keyframes DROP COLUMN odometry_x; ALTER TABLE keyframes DROP COLUMN odometry_y; "
          "ALTER TABLE keyframes DROP COLUMN odometry_yaw; "
          "ALTER TABLE keyframes DROP COLUMN camera; DROP TABLE keyframe_views; "
          "ALTER TABLE loop_closures DROP COLUMN query_camera; ALTER TABLE loop_closures DROP COLUMN "
          "match_camera; "
          "ALTER TABLE keyframes DROP COLUMN geometry; ALTER TABLE loop_closures DROP COLUMN pose_source; "
          "UPDATE schema_version SET version = 1");
  {
    MapStore store = open_or_die(old_path);
    KeyframeDatabase database(static_cast<int>(synthetic_keyframe(7, 1, 0).codes.size()));
    std::vector<KeyframeGeometry> loaded;
    auto summary = store.load_keyframes(database, {}, nullptr, &loaded);
    ASSERT_TRUE(summary) << summary.message();
    ASSERT_EQ(loaded.size(), 1u);
    EXPECT_TRUE(loaded[0].empty());
  }
}

TEST(MapStore, ARigsViewsAndClosureCamerasRoundTripAndAVersionTwoMapKeepsItsRows) {
  testing::ScratchDir dir("map_views");
  const std::string path = dir.file("map.db");
  const int dim = 64;
  KeyframeGeometry rear_geometry;
  rear_geometry.pixels = {{1.5F, 2.5F}};
  rear_geometry.points = {{0, 0, 0}};
  rear_geometry.descriptors = cv::Mat(1, 32, CV_8U, cv::Scalar(0x3C));
  const auto rear_blob = serialise(rear_geometry);
  const StoredKeyframe front = synthetic_keyframe(9, 1, 0, dim);
  const StoredKeyframe rear = synthetic_keyframe(9, 1, 100, dim);  // another descriptor for the rear view
  {
    MapStore store = open_or_die(path);
    auto session = store.begin_session("rig", "", "");
    ASSERT_TRUE(session) << session.message();
    const ViewRecord views[] = {{2, rear.codes, rear.scale, rear_blob}};
    KeyframeRecord record = front.record();
    record.info.session = *session;
    record.views = views;
    ASSERT_TRUE(store.add_keyframe(record));
    const StoredKeyframe second = synthetic_keyframe(9, 1, 1, dim);
    KeyframeRecord plain = second.record();
    plain.info.session = *session;
    ASSERT_TRUE(store.add_keyframe(plain));
    // A view whose keyframe is a duplicate: the whole keyframe is refused and nothing of it stays.
    KeyframeRecord again = record;
    EXPECT_FALSE(store.add_keyframe(again));
    LoopClosureEvent e;
    e.query = {1, 1, 0.75, *session, 2};
    e.match = {0, 0, 0.25, *session, 0};
    e.accepted = true;
    ASSERT_TRUE(store.add_loop_closure(e));
  }
  {
    MapStore store = open_or_die(path);
    KeyframeDatabase database(dim);
    std::vector<KeyframeGeometry> loaded;
    std::vector<std::vector<float>> branches;
    auto summary = store.load_keyframes(database, {}, &branches, &loaded);
    ASSERT_TRUE(summary) << summary.message();
    EXPECT_EQ(summary->total, 2u);
    EXPECT_EQ(summary->views, 1u);
    // Keyframe 0's front row, its rear view, keyframe 1.
    ASSERT_EQ(database.size(), 3u);
    EXPECT_EQ(database.info(0).camera, 0);
    EXPECT_EQ(database.info(1).camera, 2);
    EXPECT_EQ(database.info(1).id, 0u);
    EXPECT_EQ(database.info(2).id, 1u);
    EXPECT_EQ(std::vector<std::int8_t>(database.codes(1).begin(), database.codes(1).end()), rear.codes);
    EXPECT_EQ(loaded[1].pixels, rear_geometry.pixels);
    EXPECT_TRUE(branches[1].empty()) << "a view has no branch vector";
    EXPECT_EQ(branches[0], front.branch);
    EXPECT_EQ(std::vector<std::int8_t>(database.codes(0).begin(), database.codes(0).end()), front.codes);
    auto read = store.read_keyframe(1, 0);
    ASSERT_TRUE(read && *read);
    ASSERT_EQ((*read)->views.size(), 1u);
    EXPECT_EQ((*read)->views[0].camera, 2);
    EXPECT_EQ((*read)->views[0].geometry, rear_blob);
    auto closures = store.loop_closures(1);
    ASSERT_TRUE(closures);
    ASSERT_EQ(closures->size(), 1u);
    EXPECT_EQ((*closures)[0].query.camera, 2);
    EXPECT_EQ((*closures)[0].match.camera, 0);
  }
  // A version-2 map (one camera, no views table): it migrates, keeps its keyframes and closures,
  // and they read as camera 0's.
  const std::string v2 = dir.file("v2.db");
  {
    MapStore store = open_or_die(v2);
    auto session = store.begin_session("old", "", "");
    ASSERT_TRUE(session);
    const StoredKeyframe only = synthetic_keyframe(9, 1, 0, dim);
    KeyframeRecord record = only.record();
    record.info.session = *session;
    ASSERT_TRUE(store.add_keyframe(record));
    LoopClosureEvent e;
    e.query = {0, 0, 0.25, *session};
    e.match = {0, 0, 0.25, *session};
    ASSERT_TRUE(store.add_loop_closure(e));
  }
  raw_sql(v2,
          "ALTER TABLE keyframes DROP COLUMN odometry_x; ALTER TABLE keyframes DROP COLUMN odometry_y; "
          "ALTER TABLE keyframes DROP COLUMN odometry_yaw; "
          "ALTER TABLE keyframes DROP COLUMN camera; DROP TABLE keyframe_views; "
          "ALTER TABLE loop_closures DROP COLUMN query_camera; ALTER TABLE loop_closures DROP COLUMN "
          "match_camera; "
          "UPDATE schema_version SET version = 2");
  {
    MapStore store = open_or_die(v2);
    KeyframeDatabase database(dim);
    auto summary = store.load_keyframes(database, {});
    ASSERT_TRUE(summary) << summary.message();
    ASSERT_EQ(database.size(), 1u);
    EXPECT_EQ(database.info(0).camera, 0);
    EXPECT_EQ(std::vector<std::int8_t>(database.codes(0).begin(), database.codes(0).end()),
              synthetic_keyframe(9, 1, 0, dim).codes);
    auto closures = store.loop_closures(1);
    ASSERT_TRUE(closures);
    EXPECT_EQ(closures->size(), 1u);
    auto integrity = store.integrity_check();
    ASSERT_TRUE(integrity);
    EXPECT_EQ(*integrity, "ok");
  }
}

TEST(MapStore, DeadReckonedPosesRoundTripPerRowAndAVersionThreeMapHasNone) {
  testing::ScratchDir dir("map_odometry");
  const std::string path = dir.file("map.db");
  const int dim = static_cast<int>(synthetic_keyframe(5, 1, 0).codes.size());
  const platform::PlanarPose pose{12.5, -3.25, 2.5};
  // The poses of every database row the map loads.
  auto load_poses = [&](MapStore& store) {
    KeyframeDatabase database(dim);
    std::vector<std::optional<platform::PlanarPose>> odometry;
    auto summary = store.load_keyframes(database, {}, nullptr, nullptr, &odometry);
    EXPECT_TRUE(summary) << summary.message();
    EXPECT_EQ(odometry.size(), database.size());
    return odometry;
  };
  {
    MapStore store = open_or_die(path);
    auto session = store.begin_session("s", "", "");
    ASSERT_TRUE(session);
    const StoredKeyframe with = synthetic_keyframe(5, *session, 0, dim);
    KeyframeRecord record = with.record();
    record.odometry = pose;
    const StoredView rear{2, synthetic_keyframe(6, *session, 0, dim).codes, 0.5F, {}};
    const std::vector<ViewRecord> views{{rear.camera, rear.codes, rear.scale, rear.geometry}};
    record.views = views;
    ASSERT_TRUE(store.add_keyframe(record));
    ASSERT_TRUE(store.add_keyframe(synthetic_keyframe(5, *session, 1, dim).record()));  // none known
  }
  {
    MapStore store = open_or_die(path);
    const auto odometry = load_poses(store);
    // Three database rows: keyframe 0's camera, its rear view (the keyframe's pose too), keyframe 1.
    ASSERT_EQ(odometry.size(), 3u);
    for (std::size_t row : {0u, 1u}) {
      ASSERT_TRUE(odometry[row]) << "row " << row;
      EXPECT_EQ(odometry[row]->x, pose.x);
      EXPECT_EQ(odometry[row]->y, pose.y);
      EXPECT_EQ(odometry[row]->yaw_rad, pose.yaw_rad);
    }
    EXPECT_FALSE(odometry[2]) << "a keyframe stored without a pose reads back without one";
    auto read = store.read_keyframe(1, 0);
    ASSERT_TRUE(read && *read);
    ASSERT_TRUE((*read)->odometry);
    EXPECT_EQ((*read)->odometry->y, pose.y);
  }
  // A version-3 map: it migrates, and its keyframes have no pose (searched by descriptor alone).
  raw_sql(path,
          "ALTER TABLE keyframes DROP COLUMN odometry_x; ALTER TABLE keyframes DROP COLUMN odometry_y; "
          "ALTER TABLE keyframes DROP COLUMN odometry_yaw; UPDATE schema_version SET version = 3");
  {
    MapStore store = open_or_die(path);
    const auto odometry = load_poses(store);
    ASSERT_EQ(odometry.size(), 3u);
    for (const auto& o : odometry) EXPECT_FALSE(o);
    auto integrity = store.integrity_check();
    ASSERT_TRUE(integrity);
    EXPECT_EQ(*integrity, "ok");
  }
}

TEST(MapStore, KeyframesSessionsAndLoopClosuresRoundTrip) {
  const std::uint64_t seed = testing::test_seed(51);
  testing::ScratchDir dir("map_roundtrip");
  const std::string path = dir.file("map.db");
  std::uint32_t session = 0;
  LoopClosureEvent accepted;
  LoopClosureEvent rejected;
  {
    MapStore store = open_or_die(path);
    auto s = store.begin_session("shift 1", "cfg-abc", "north block", 1'700'000'000'000'000'000);
    ASSERT_TRUE(s) << s.message();
    session = *s;
    for (std::uint64_t id = 0; id < 20; ++id) {
      const auto k = synthetic_keyframe(seed, session, id);
      ASSERT_TRUE(store.add_keyframe(k.record()));
    }
    accepted.query = {12, 12'000'000, 6.25, session};
    accepted.match = {3, 3'000'000, 1.75, session};
    accepted.score = 0.83;
    accepted.direction = Direction::kOpposite;
    accepted.accepted = true;
    accepted.reason = "agrees with 3 neighbours";
    platform::Pose pose;
    pose.t = {1.5, -0.25, 0.125};
    pose.q = Eigen::Quaterniond(Eigen::AngleAxisd(3.0, Eigen::Vector3d::UnitZ()));
    accepted.relative_pose = pose;
    rejected = accepted;
    rejected.query.keyframe = 13;
    rejected.direction = Direction::kSame;
    rejected.accepted = false;
    rejected.reason = "contradicts neighbour 12";
    rejected.relative_pose.reset();
    ASSERT_TRUE(store.add_loop_closure(accepted));
    ASSERT_TRUE(store.add_loop_closure(rejected));
  }
  MapStore store = open_or_die(path);
  for (std::uint64_t id = 0; id < 20; ++id) {
    auto k = store.read_keyframe(session, id);
    ASSERT_TRUE(k) << k.message();
    ASSERT_TRUE(k->has_value()) << "keyframe " << id;
    expect_same(**k, synthetic_keyframe(seed, session, id));
  }
  auto absent = store.read_keyframe(session, 20);
  ASSERT_TRUE(absent);
  EXPECT_FALSE(absent->has_value());

  auto sessions = store.sessions();
  ASSERT_TRUE(sessions) << sessions.message();
  ASSERT_EQ(sessions->size(), 1u);
  EXPECT_EQ((*sessions)[0].id, session);
  EXPECT_EQ((*sessions)[0].name, "shift 1");
  EXPECT_EQ((*sessions)[0].config_hash, "cfg-abc");
  EXPECT_EQ((*sessions)[0].notes, "north block");
  EXPECT_EQ((*sessions)[0].started_unix_ns, 1'700'000'000'000'000'000);
  EXPECT_EQ((*sessions)[0].keyframes, 20u);
  EXPECT_EQ((*sessions)[0].loop_closures, 2u);

  auto closures = store.loop_closures(session);
  ASSERT_TRUE(closures) << closures.message();
  ASSERT_EQ(closures->size(), 2u);
  const LoopClosureEvent& a = (*closures)[0];
  EXPECT_EQ(a.query.keyframe, 12u);
  EXPECT_EQ(a.query.t_ns, 12'000'000);
  EXPECT_EQ(a.match.keyframe, 3u);
  EXPECT_EQ(a.match.s_m, 1.75);
  EXPECT_EQ(a.match.session, session);
  EXPECT_EQ(a.score, 0.83);
  EXPECT_EQ(a.direction, Direction::kOpposite);
  EXPECT_TRUE(a.accepted);
  EXPECT_EQ(a.reason, accepted.reason);
  ASSERT_TRUE(a.relative_pose.has_value());
  EXPECT_EQ(a.relative_pose->t, accepted.relative_pose->t);
  EXPECT_EQ(a.relative_pose->q.coeffs(), accepted.relative_pose->q.coeffs());
  const LoopClosureEvent& r = (*closures)[1];
  EXPECT_EQ(r.query.keyframe, 13u);
  EXPECT_EQ(r.direction, Direction::kSame);
  EXPECT_FALSE(r.accepted);
  EXPECT_EQ(r.reason, rejected.reason);
  EXPECT_FALSE(r.relative_pose.has_value());

  auto check = store.integrity_check();
  ASSERT_TRUE(check);
  EXPECT_EQ(*check, "ok");
}

TEST(MapStore, NewSessionIdsAreAboveEveryEarlierOneEvenAfterDeletion) {
  testing::ScratchDir dir("map_sessions");
  const std::string path = dir.file("map.db");
  std::uint32_t last = 0;
  {
    MapStore store = open_or_die(path);
    for (int i = 0; i < 3; ++i) {
      // fmt, not "s" + std::to_string(i): GCC 12 warns falsely (-Wrestrict) on that operator+ inlined here.
      auto s = store.begin_session(fmt::format("s{}", i));
      ASSERT_TRUE(s) << s.message();
      EXPECT_GT(*s, last);
      last = *s;
    }
  }
  // A plain INTEGER PRIMARY KEY would hand the deleted id out again; the map must not.
  raw_sql(path, fmt::format("DELETE FROM sessions WHERE id = {}", last).c_str());
  MapStore store = open_or_die(path);
  auto next = store.begin_session("after the deletion");
  ASSERT_TRUE(next) << next.message();
  EXPECT_GT(*next, last);
  auto sessions = store.sessions();
  ASSERT_TRUE(sessions);
  ASSERT_EQ(sessions->size(), 3u);
  for (std::size_t i = 1; i < sessions->size(); ++i) EXPECT_LT((*sessions)[i - 1].id, (*sessions)[i].id);
}

TEST(MapStore, RefusesAFileThatIsNotADatabaseNamingIt) {
  testing::ScratchDir dir("map_garbage");
  const std::string path = dir.file("garbage.db");
  auto rng = testing::seeded_rng(52);
  std::string bytes(8192, '\0');
  for (char& c : bytes) c = static_cast<char>(rng());
  testing::write_text(path, bytes);
  auto store = MapStore::open(path);
  ASSERT_FALSE(store);
  EXPECT_NE(store.message().find(path), std::string::npos) << store.message();
  EXPECT_NE(store.message().find("not a Retrace map"), std::string::npos) << store.message();
  // Refusing must not have touched it.
  EXPECT_EQ(platform::read_file(path).value_or(""), bytes);
}

TEST(MapStore, RefusesAnotherApplicationsSqliteFile) {
  testing::ScratchDir dir("map_foreign");
  const std::string path = dir.file("other.sqlite");
  raw_sql(path, "CREATE TABLE photos (id INTEGER PRIMARY KEY, jpeg BLOB)");
  auto store = MapStore::open(path);
  ASSERT_FALSE(store);
  EXPECT_NE(store.message().find(path), std::string::npos) << store.message();
  EXPECT_NE(store.message().find("not a Retrace map"), std::string::npos) << store.message();
}

TEST(MapStore, RefusesANewerSchemaVersionNamingBoth) {
  testing::ScratchDir dir("map_version");
  const std::string path = dir.file("map.db");
  { open_or_die(path); }
  raw_sql(path, "UPDATE schema_version SET version = 7");
  auto store = MapStore::open(path);
  ASSERT_FALSE(store);
  EXPECT_NE(store.message().find(path), std::string::npos) << store.message();
  EXPECT_NE(store.message().find("schema version 7"), std::string::npos) << store.message();
  EXPECT_NE(store.message().find(std::to_string(MapStore::kSchemaVersion)), std::string::npos) << store.message();
}

TEST(MapStore, AnEmptyFileBecomesAMapInWalMode) {
  testing::ScratchDir dir("map_empty");
  const std::string path = dir.file("map.db");
  testing::write_text(path, "");
  MapStore store = open_or_die(path);
  ASSERT_TRUE(store.begin_session("first"));
  EXPECT_TRUE(std::filesystem::exists(path + "-wal")) << "no write-ahead log beside " << path;
}

TEST(MapStore, RefusesADuplicateKeyframeNamingIt) {
  testing::ScratchDir dir("map_duplicate");
  MapStore store = open_or_die(dir.file("map.db"));
  auto session = store.begin_session("s");
  ASSERT_TRUE(session);
  const auto k = synthetic_keyframe(53, *session, 5, 64, 4);
  ASSERT_TRUE(store.add_keyframe(k.record()));
  auto again = store.add_keyframe(k.record());
  ASSERT_FALSE(again);
  EXPECT_NE(again.message().find("keyframe 5 of session " + std::to_string(*session)), std::string::npos)
      << again.message();
  EXPECT_NE(again.message().find("UNIQUE"), std::string::npos) << again.message();
  // A keyframe of a session that was never begun violates the foreign key.
  auto orphan = synthetic_keyframe(53, *session + 100, 1, 64, 4);
  EXPECT_FALSE(store.add_keyframe(orphan.record()));
}

TEST(MapStore, ABatchIsAcknowledgedOnlyByItsCommit) {
  testing::ScratchDir dir("map_batch");
  const std::string path = dir.file("map.db");
  std::uint32_t session = 0;
  {
    MapStore store = open_or_die(path);
    session = store.begin_session("s").value();
    {
      auto batch = store.begin_batch();
      ASSERT_TRUE(batch) << batch.message();
      EXPECT_FALSE(store.begin_batch()) << "a second batch while one is open";
      for (std::uint64_t id = 0; id < 3; ++id) ASSERT_TRUE(store.add_keyframe(synthetic_keyframe(54, session, id).record()));
    }  // destroyed uncommitted: rolled back
    auto batch = store.begin_batch();
    ASSERT_TRUE(batch) << batch.message();
    for (std::uint64_t id = 10; id < 13; ++id) ASSERT_TRUE(store.add_keyframe(synthetic_keyframe(54, session, id).record()));
    auto committed = batch->commit();
    ASSERT_TRUE(committed) << committed.message();
    EXPECT_FALSE(batch->commit()) << "committing twice";
  }
  MapStore store = open_or_die(path);
  for (std::uint64_t id = 0; id < 3; ++id) EXPECT_FALSE(store.read_keyframe(session, id)->has_value()) << id;
  for (std::uint64_t id = 10; id < 13; ++id) {
    auto k = store.read_keyframe(session, id);
    ASSERT_TRUE(k && k->has_value()) << id;
    expect_same(**k, synthetic_keyframe(54, session, id));
  }
}

std::vector<float> random_unit(std::mt19937_64& rng, int dimension) {
  std::normal_distribution<float> n(0.0f, 1.0f);
  std::vector<float> v(static_cast<std::size_t>(dimension));
  for (float& x : v) x = n(rng);
  const float norm = std::sqrt(std::inner_product(v.begin(), v.end(), v.begin(), 0.0f));
  for (float& x : v) x /= norm;
  return v;
}

TEST(MapStore, LoadedDatabaseSearchesExactlyLikeTheInMemoryOne) {
  auto rng = testing::seeded_rng(55);
  constexpr int kDim = 512;
  testing::ScratchDir dir("map_load");
  MapStore store = open_or_die(dir.file("map.db"));
  KeyframeDatabase in_memory(kDim);
  std::vector<std::vector<float>> descriptors;
  std::vector<std::uint32_t> sessions;
  std::vector<std::vector<float>> branches_written;
  for (int s = 0; s < 3; ++s) {
    const std::uint32_t session = store.begin_session(fmt::format("s{}", s)).value();
    sessions.push_back(session);
    auto batch = store.begin_batch();
    ASSERT_TRUE(batch);
    for (std::uint64_t id = 0; id < 100; ++id) {
      descriptors.push_back(random_unit(rng, kDim));
      const KeyframeInfo info{id, session, 2.0 * static_cast<double>(id), static_cast<platform::TimeNs>(id) * 100};
      in_memory.add(info, descriptors.back());
      std::vector<std::int8_t> codes(kDim);
      const float scale = quantize_int8(descriptors.back(), codes);
      branches_written.push_back({static_cast<float>(id), static_cast<float>(session)});
      ASSERT_TRUE(store.add_keyframe({info, codes, scale, branches_written.back(), {}, {}}));
    }
    ASSERT_TRUE(batch->commit());
  }
  const std::uint32_t current = store.begin_session("now").value();

  KeyframeDatabase loaded(kDim);
  std::vector<std::vector<float>> branches;
  auto summary = store.load_keyframes(loaded, {current}, &branches);
  ASSERT_TRUE(summary) << summary.message();
  EXPECT_EQ(summary->total, 300u);
  ASSERT_EQ(loaded.size(), in_memory.size());
  EXPECT_EQ(branches, branches_written);
  for (std::uint32_t s : sessions) EXPECT_EQ(summary->keyframes_per_session.at(s), 100u);

  for (int q = 0; q < 20; ++q) {
    std::vector<float> query = descriptors[static_cast<std::size_t>(q * 13)];
    std::normal_distribution<float> noise(0.0f, 0.01f);
    for (float& x : query) x += noise(rng);
    const SearchFilter filter{current, 0, 0};
    const auto expected = in_memory.search(query, 5, filter);
    const auto got = loaded.search(query, 5, filter);
    ASSERT_EQ(got.size(), expected.size());
    for (std::size_t i = 0; i < got.size(); ++i) {
      EXPECT_EQ(got[i].row, expected[i].row) << "query " << q << " hit " << i;
      EXPECT_EQ(got[i].distance_sq, expected[i].distance_sq) << "query " << q << " hit " << i;
      EXPECT_EQ(loaded.info(got[i].row).id, in_memory.info(expected[i].row).id);
      EXPECT_EQ(loaded.info(got[i].row).session, in_memory.info(expected[i].row).session);
    }
  }

  // Only the sessions before the filter's.
  KeyframeDatabase first_two(kDim);
  auto partial = store.load_keyframes(first_two, {sessions[2]});
  ASSERT_TRUE(partial);
  EXPECT_EQ(partial->total, 200u);
  EXPECT_EQ(partial->keyframes_per_session.count(sessions[2]), 0u);

  // A database of another dimension is refused, naming the keyframe.
  KeyframeDatabase wrong(256);
  auto refused = store.load_keyframes(wrong, {});
  ASSERT_FALSE(refused);
  EXPECT_NE(refused.message().find("512-byte descriptor"), std::string::npos) << refused.message();
  EXPECT_NE(refused.message().find("keyframe 0 of session " + std::to_string(sessions[0])), std::string::npos)
      << refused.message();
}

}  // namespace
}  // namespace retrace::pipeline
