#include "pipeline/map_store.h"

#include <chrono>
#include <cstring>
#include <utility>

#include <sqlite3.h>

namespace retrace::pipeline {

using platform::make_error;
using platform::Result;
using platform::Status;

namespace {

// Each entry brings the schema from version i to i + 1; open() applies the missing ones in one
// transaction. A future version appends an ALTER/CREATE step here and never edits an old one.
constexpr const char* kMigrations[] = {
    // 0 -> 1
    R"sql(
CREATE TABLE schema_version (version INTEGER NOT NULL);
INSERT INTO schema_version (version) VALUES (0);
-- AUTOINCREMENT: SQLite then never reuses an id, even of a deleted session or after a crash, so a
-- new session's id is above every earlier one and "sessions before the current one" is id < current.
CREATE TABLE sessions (
  id INTEGER PRIMARY KEY AUTOINCREMENT,
  started_unix_ns INTEGER NOT NULL,
  name TEXT NOT NULL,
  config_hash TEXT NOT NULL,
  notes TEXT NOT NULL
);
CREATE TABLE keyframes (
  row INTEGER PRIMARY KEY,
  session INTEGER NOT NULL REFERENCES sessions(id),
  keyframe INTEGER NOT NULL,
  t_ns INTEGER NOT NULL,
  s_m REAL NOT NULL,
  descriptor BLOB NOT NULL,
  scale REAL NOT NULL,
  branch BLOB NOT NULL,
  thumbnail BLOB NOT NULL,
  UNIQUE (session, keyframe)
);
CREATE TABLE loop_closures (
  id INTEGER PRIMARY KEY,
  query_session INTEGER NOT NULL REFERENCES sessions(id),
  query_keyframe INTEGER NOT NULL,
  query_t_ns INTEGER NOT NULL,
  query_s_m REAL NOT NULL,
  match_session INTEGER NOT NULL,
  match_keyframe INTEGER NOT NULL,
  match_t_ns INTEGER NOT NULL,
  match_s_m REAL NOT NULL,
  score REAL NOT NULL,
  direction TEXT NOT NULL CHECK (direction IN ('unknown', 'same', 'opposite')),
  accepted INTEGER NOT NULL,
  reason TEXT NOT NULL,
  tx REAL, ty REAL, tz REAL, qw REAL, qx REAL, qy REAL, qz REAL
);
CREATE INDEX loop_closures_by_query ON loop_closures (query_session);
)sql",
    // 1 -> 2: what geometric verification needs of a keyframe (docs/verification.md), so a later
    // session can verify against it; where a closure's pose came from. Empty for older rows.
    R"sql(
ALTER TABLE keyframes ADD COLUMN geometry BLOB NOT NULL DEFAULT x'';
ALTER TABLE loop_closures ADD COLUMN pose_source TEXT NOT NULL DEFAULT '';
)sql",
    // 2 -> 3: camera rigs (docs/rigs.md). Which camera took a keyframe, the further views of a rig's
    // keyframe (their descriptors and geometry, one row each), and the cameras of a closure's two
    // views. Rows of older versions are the keyframe camera 0's, with no further views.
    R"sql(
ALTER TABLE keyframes ADD COLUMN camera INTEGER NOT NULL DEFAULT 0;
CREATE TABLE keyframe_views (
  session INTEGER NOT NULL,
  keyframe INTEGER NOT NULL,
  camera INTEGER NOT NULL,
  descriptor BLOB NOT NULL,
  scale REAL NOT NULL,
  geometry BLOB NOT NULL,
  PRIMARY KEY (session, keyframe, camera),
  FOREIGN KEY (session, keyframe) REFERENCES keyframes (session, keyframe)
);
ALTER TABLE loop_closures ADD COLUMN query_camera INTEGER NOT NULL DEFAULT 0;
ALTER TABLE loop_closures ADD COLUMN match_camera INTEGER NOT NULL DEFAULT 0;
)sql",
    // 3 -> 4: each keyframe's dead-reckoned pose in its session's odometry frame (the pose prior's
    // candidates across sessions, docs/verification.md). NULL for older rows: those sessions are
    // searched by their descriptors alone, as before.
    R"sql(
ALTER TABLE keyframes ADD COLUMN odometry_x REAL;
ALTER TABLE keyframes ADD COLUMN odometry_y REAL;
ALTER TABLE keyframes ADD COLUMN odometry_yaw REAL;
)sql",
};
constexpr int kMigrationCount = static_cast<int>(std::size(kMigrations));
static_assert(kMigrationCount == MapStore::kSchemaVersion, "one migration per schema version");

struct StatementDeleter {
  void operator()(sqlite3_stmt* statement) const { sqlite3_finalize(statement); }
};
using StatementPtr = std::unique_ptr<sqlite3_stmt, StatementDeleter>;

Direction direction_from(std::string_view text) {
  if (text == "same") return Direction::kSame;
  if (text == "opposite") return Direction::kOpposite;
  return Direction::kUnknown;
}

std::string column_text(sqlite3_stmt* statement, int column) {
  const auto* text = reinterpret_cast<const char*>(sqlite3_column_text(statement, column));
  return text == nullptr ? std::string() : std::string(text, static_cast<std::size_t>(sqlite3_column_bytes(statement, column)));
}

template <typename T>
std::vector<T> column_blob(sqlite3_stmt* statement, int column) {
  const void* data = sqlite3_column_blob(statement, column);
  const auto bytes = static_cast<std::size_t>(sqlite3_column_bytes(statement, column));
  std::vector<T> values(bytes / sizeof(T));
  if (data != nullptr && !values.empty()) std::memcpy(values.data(), data, values.size() * sizeof(T));
  return values;
}

}  // namespace

struct MapState {
  sqlite3* db = nullptr;
  std::string path;
  bool in_batch = false;
  // Prepared once at open: the real-time path only binds and steps.
  StatementPtr insert_session, insert_keyframe, insert_view, insert_loop_closure, begin, commit, rollback;

  ~MapState() {
    // Statements first: sqlite3_close refuses a connection with live statements.
    insert_session.reset();
    insert_keyframe.reset();
    insert_view.reset();
    insert_loop_closure.reset();
    begin.reset();
    commit.reset();
    rollback.reset();
    if (db != nullptr) sqlite3_close(db);
  }

  platform::Error error(std::string_view what) const {
    return make_error("{}: {}: {}", path, what, db != nullptr ? sqlite3_errmsg(db) : "out of memory");
  }

  Status exec(const char* sql, std::string_view what) {
    char* message = nullptr;
    if (sqlite3_exec(db, sql, nullptr, nullptr, &message) != SQLITE_OK) {
      const std::string text = message != nullptr ? message : sqlite3_errmsg(db);
      sqlite3_free(message);
      return make_error("{}: {}: {}", path, what, text);
    }
    return {};
  }

  Result<StatementPtr> prepare(const char* sql, std::string_view what) {
    sqlite3_stmt* statement = nullptr;
    if (sqlite3_prepare_v3(db, sql, -1, SQLITE_PREPARE_PERSISTENT, &statement, nullptr) != SQLITE_OK) {
      return error(what);
    }
    return StatementPtr(statement);
  }

  // Steps a statement that returns no rows (or whose rows are ignored) and resets it for reuse.
  Status run(sqlite3_stmt* statement, std::string_view what) {
    int rc = sqlite3_step(statement);
    while (rc == SQLITE_ROW) rc = sqlite3_step(statement);
    Status status;
    if (rc != SQLITE_DONE) status = error(what);
    sqlite3_reset(statement);
    sqlite3_clear_bindings(statement);
    return status;
  }

  // One integer (or text) from a query of one row, for pragmas and counts.
  Result<std::int64_t> query_int(const char* sql, std::string_view what) {
    auto statement = prepare(sql, what);
    if (!statement) return statement.error();
    if (sqlite3_step(statement->get()) != SQLITE_ROW) return error(what);
    return sqlite3_column_int64(statement->get(), 0);
  }
};

namespace {

// The three columns of a planar pose from `first` on; NULL for none.
int bind_odometry(sqlite3_stmt* statement, int first, const std::optional<platform::PlanarPose>& pose) {
  if (!pose) {
    return sqlite3_bind_null(statement, first) | sqlite3_bind_null(statement, first + 1) |
           sqlite3_bind_null(statement, first + 2);
  }
  return sqlite3_bind_double(statement, first, pose->x) | sqlite3_bind_double(statement, first + 1, pose->y) |
         sqlite3_bind_double(statement, first + 2, pose->yaw_rad);
}

std::optional<platform::PlanarPose> column_odometry(sqlite3_stmt* statement, int first) {
  for (int c = first; c < first + 3; ++c) {
    if (sqlite3_column_type(statement, c) == SQLITE_NULL) return std::nullopt;
  }
  return platform::PlanarPose{sqlite3_column_double(statement, first), sqlite3_column_double(statement, first + 1),
                              sqlite3_column_double(statement, first + 2)};
}

Status bind_ok(MapState& state, int rc, std::string_view what) {
  return rc == SQLITE_OK ? Status{} : Status{state.error(what)};
}

// Binds a span as a blob; an empty span binds an empty (not NULL) blob for the NOT NULL columns.
template <typename T>
int bind_blob(sqlite3_stmt* statement, int index, std::span<const T> values) {
  if (values.empty()) return sqlite3_bind_zeroblob(statement, index, 0);
  return sqlite3_bind_blob64(statement, index, values.data(), values.size_bytes(), SQLITE_STATIC);
}

Status create_or_migrate(MapState& state) {
  // IMMEDIATE takes the write lock before reading the version, so two processes opening a new file
  // at once cannot both create the schema.
  if (auto s = state.exec("BEGIN IMMEDIATE", "starting the schema transaction"); !s) return s;
  auto rollback = [&](Status status) {
    sqlite3_exec(state.db, "ROLLBACK", nullptr, nullptr, nullptr);
    return status;
  };
  auto has_table = state.query_int("SELECT count(*) FROM sqlite_schema WHERE type = 'table' AND name = 'schema_version'",
                                   "reading the schema");
  if (!has_table) return rollback(has_table.error());
  std::int64_t version = 0;
  if (*has_table != 0) {
    auto v = state.query_int("SELECT version FROM schema_version", "reading the schema version");
    if (!v) return rollback(make_error("{}: a Retrace map without a schema version row", state.path));
    version = *v;
  }
  if (version > MapStore::kSchemaVersion || version < 0) {
    return rollback(make_error("{}: map schema version {} is not supported (this Retrace reads versions up to {})",
                               state.path, version, MapStore::kSchemaVersion));
  }
  for (auto v = version; v < MapStore::kSchemaVersion; ++v) {
    if (auto s = state.exec(kMigrations[v], fmt::format("migrating the map schema from version {}", v)); !s) {
      return rollback(s);
    }
  }
  if (version < MapStore::kSchemaVersion) {
    const std::string set_version = fmt::format("UPDATE schema_version SET version = {}", MapStore::kSchemaVersion);
    const std::string set_id = fmt::format("PRAGMA application_id = {}", MapStore::kApplicationId);
    if (auto s = state.exec(set_version.c_str(), "writing the schema version"); !s) return rollback(s);
    if (auto s = state.exec(set_id.c_str(), "writing the application id"); !s) return rollback(s);
  }
  return state.exec("COMMIT", "committing the schema");
}

}  // namespace

// ---------------------------------------------------------------------------------------------

Result<MapStore> MapStore::open(const std::string& path) {
  auto state = std::make_unique<MapState>();
  state->path = path;
  // NOMUTEX: one thread owns the connection (see the header), so SQLite's own locking is not needed.
  const int rc = sqlite3_open_v2(path.c_str(), &state->db,
                                 SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOMUTEX, nullptr);
  if (rc != SQLITE_OK) return state->error("cannot open the map");
  sqlite3_extended_result_codes(state->db, 1);
  // A reader's checkpoint can hold the lock briefly; wait for it instead of failing the keyframe.
  sqlite3_busy_timeout(state->db, 2000);

  // SQLite reads the header lazily: a file that is not a database fails here, on the first query.
  auto application_id = state->query_int("PRAGMA application_id", "reading the header");
  if (!application_id) {
    return make_error("{}: not a Retrace map ({})", path, sqlite3_errmsg(state->db));
  }
  auto objects = state->query_int("SELECT count(*) FROM sqlite_schema", "reading the schema");
  if (!objects) return make_error("{}: not a Retrace map ({})", path, sqlite3_errmsg(state->db));
  if (*application_id != kApplicationId && *objects != 0) {
    return make_error("{}: not a Retrace map (a SQLite file with application_id {:#x} and {} schema objects; a "
                      "Retrace map has application_id {:#x})",
                      path, *application_id, *objects, kApplicationId);
  }

  // WAL: a commit appends to the log instead of rewriting pages in place, so a crash mid-write
  // leaves the database as of the last commit and the log is replayed on the next open; readers
  // (a map viewer) do not block the writer.
  auto mode = state->prepare("PRAGMA journal_mode = WAL", "switching to WAL");
  if (!mode) return mode.error();
  if (sqlite3_step(mode->get()) != SQLITE_ROW ||
      std::string_view(reinterpret_cast<const char*>(sqlite3_column_text(mode->get(), 0))) != "wal") {
    return state->error("switching to WAL journal mode");
  }
  mode->reset();
  // FULL, not NORMAL: in WAL mode NORMAL skips the fsync at each commit, which survives a killed
  // process (the page cache keeps the log) but not a power cut, and a forestry machine loses power
  // whenever the ignition key turns. A keyframe is acknowledged only after its commit is durable, so
  // each commit pays one fsync of the log (a few hundred µs to a few ms; keyframes come at ≤ 10 Hz).
  if (auto s = state->exec("PRAGMA synchronous = FULL", "setting synchronous=FULL"); !s) return s.error();
  if (auto s = state->exec("PRAGMA foreign_keys = ON", "enabling foreign keys"); !s) return s.error();
  if (auto s = create_or_migrate(*state); !s) return s.error();

  struct Prepared {
    StatementPtr* slot;
    const char* sql;
    const char* what;
  };
  const Prepared prepared[] = {
      {&state->insert_session,
       "INSERT INTO sessions (started_unix_ns, name, config_hash, notes) VALUES (?1, ?2, ?3, ?4)",
       "preparing the session insert"},
      {&state->insert_keyframe,
       "INSERT INTO keyframes (session, keyframe, t_ns, s_m, descriptor, scale, branch, thumbnail, geometry, "
       "camera, odometry_x, odometry_y, odometry_yaw) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, "
       "?13)",
       "preparing the keyframe insert"},
      {&state->insert_view,
       "INSERT INTO keyframe_views (session, keyframe, camera, descriptor, scale, geometry) "
       "VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
       "preparing the keyframe-view insert"},
      {&state->insert_loop_closure,
       "INSERT INTO loop_closures (query_session, query_keyframe, query_t_ns, query_s_m, match_session, "
       "match_keyframe, match_t_ns, match_s_m, score, direction, accepted, reason, tx, ty, tz, qw, qx, qy, "
       "qz, pose_source, query_camera, match_camera) "
       "VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17, ?18, ?19, ?20, "
       "?21, "
       "?22)",
       "preparing the loop-closure insert"},
      {&state->begin, "BEGIN IMMEDIATE", "preparing BEGIN"},
      {&state->commit, "COMMIT", "preparing COMMIT"},
      {&state->rollback, "ROLLBACK", "preparing ROLLBACK"},
  };
  for (const Prepared& p : prepared) {
    auto statement = state->prepare(p.sql, p.what);
    if (!statement) return statement.error();
    *p.slot = std::move(*statement);
  }
  return MapStore(std::move(state));
}

MapStore::MapStore(std::unique_ptr<MapState> state) : state_(std::move(state)) {}
MapStore::MapStore(MapStore&&) noexcept = default;
MapStore& MapStore::operator=(MapStore&&) noexcept = default;
MapStore::~MapStore() = default;

const std::string& MapStore::path() const { return state_->path; }

Result<std::uint32_t> MapStore::begin_session(const std::string& name, const std::string& config_hash,
                                              const std::string& notes, std::int64_t started_unix_ns) {
  if (started_unix_ns == 0) {
    started_unix_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(
                          std::chrono::system_clock::now().time_since_epoch())
                          .count();
  }
  sqlite3_stmt* s = state_->insert_session.get();
  const int rc = sqlite3_bind_int64(s, 1, started_unix_ns) | sqlite3_bind_text(s, 2, name.c_str(), -1, SQLITE_STATIC) |
                 sqlite3_bind_text(s, 3, config_hash.c_str(), -1, SQLITE_STATIC) |
                 sqlite3_bind_text(s, 4, notes.c_str(), -1, SQLITE_STATIC);
  if (auto b = bind_ok(*state_, rc, "binding the session"); !b) return b.error();
  if (auto r = state_->run(s, fmt::format("inserting session '{}'", name)); !r) return r.error();
  return static_cast<std::uint32_t>(sqlite3_last_insert_rowid(state_->db));
}

Status MapStore::add_keyframe(const KeyframeRecord& record) {
  const KeyframeInfo& info = record.info;
  auto insert_keyframe = [&]() -> Status {
    sqlite3_stmt* s = state_->insert_keyframe.get();
    // OR of the codes: every bind returns SQLITE_OK (0) or an error code, and which one failed is in
    // sqlite3_errmsg.
    const int rc = sqlite3_bind_int64(s, 1, info.session) |
                   sqlite3_bind_int64(s, 2, static_cast<sqlite3_int64>(info.id)) |
                   sqlite3_bind_int64(s, 3, info.t_ns) | sqlite3_bind_double(s, 4, info.s_m) |
                   bind_blob(s, 5, record.codes) | sqlite3_bind_double(s, 6, record.scale) |
                   bind_blob(s, 7, record.branch) | bind_blob(s, 8, record.thumbnail) |
                   bind_blob(s, 9, record.geometry) | sqlite3_bind_int(s, 10, info.camera) |
                   bind_odometry(s, 11, record.odometry);
    if (auto b =
            bind_ok(*state_, rc, fmt::format("binding keyframe {} of session {}", info.id, info.session));
        !b) {
      sqlite3_clear_bindings(s);
      return b;
    }
    return state_->run(s, fmt::format("inserting keyframe {} of session {}", info.id, info.session));
  };
  auto insert_view = [&](const ViewRecord& view) -> Status {
    sqlite3_stmt* s = state_->insert_view.get();
    const int rc = sqlite3_bind_int64(s, 1, info.session) |
                   sqlite3_bind_int64(s, 2, static_cast<sqlite3_int64>(info.id)) |
                   sqlite3_bind_int(s, 3, view.camera) | bind_blob(s, 4, view.codes) |
                   sqlite3_bind_double(s, 5, view.scale) | bind_blob(s, 6, view.geometry);
    const std::string what = fmt::format("inserting camera {}'s view of keyframe {} of session {}",
                                         view.camera, info.id, info.session);
    if (auto b = bind_ok(*state_, rc, what); !b) {
      sqlite3_clear_bindings(s);
      return b;
    }
    return state_->run(s, what);
  };
  // Outside a batch a lone INSERT is its own transaction: sqlite3_step returns after the commit and
  // the fsync of the log (synchronous=FULL), which is the acknowledgement. A keyframe with views is
  // one transaction of its own, so it is stored whole or not at all.
  if (record.views.empty()) return insert_keyframe();
  const bool own_transaction = !state_->in_batch;
  if (own_transaction) {
    if (auto s = state_->run(state_->begin.get(), "beginning a keyframe's transaction"); !s) return s;
  }
  Status status = insert_keyframe();
  for (const ViewRecord& view : record.views) {
    if (status) status = insert_view(view);
  }
  if (!own_transaction) return status;
  if (!status) {
    (void)state_->run(state_->rollback.get(), "rolling back a keyframe's transaction");
    return status;
  }
  return state_->run(state_->commit.get(),
                     fmt::format("committing keyframe {} of session {}", info.id, info.session));
}

Status MapStore::add_loop_closure(const LoopClosureEvent& e) {
  sqlite3_stmt* s = state_->insert_loop_closure.get();
  const std::string_view direction = to_string(e.direction);
  int rc =
      sqlite3_bind_int64(s, 1, e.query.session) |
      sqlite3_bind_int64(s, 2, static_cast<sqlite3_int64>(e.query.keyframe)) |
      sqlite3_bind_int64(s, 3, e.query.t_ns) | sqlite3_bind_double(s, 4, e.query.s_m) |
      sqlite3_bind_int64(s, 5, e.match.session) |
      sqlite3_bind_int64(s, 6, static_cast<sqlite3_int64>(e.match.keyframe)) |
      sqlite3_bind_int64(s, 7, e.match.t_ns) | sqlite3_bind_double(s, 8, e.match.s_m) |
      sqlite3_bind_double(s, 9, e.score) |
      sqlite3_bind_text(s, 10, direction.data(), static_cast<int>(direction.size()), SQLITE_STATIC) |
      sqlite3_bind_int(s, 11, e.accepted ? 1 : 0) |
      sqlite3_bind_text(s, 12, e.reason.data(), static_cast<int>(e.reason.size()), SQLITE_STATIC) |
      sqlite3_bind_text(s, 20, e.pose_source.data(), static_cast<int>(e.pose_source.size()), SQLITE_STATIC) |
      sqlite3_bind_int(s, 21, e.query.camera) | sqlite3_bind_int(s, 22, e.match.camera);
  if (e.relative_pose) {
    const platform::Pose& p = *e.relative_pose;
    const double values[] = {p.t.x(), p.t.y(), p.t.z(), p.q.w(), p.q.x(), p.q.y(), p.q.z()};
    for (int i = 0; i < 7; ++i) rc |= sqlite3_bind_double(s, 13 + i, values[i]);
  }  // else the pose columns stay NULL (clear_bindings after every run)
  const std::string what = fmt::format("inserting the loop closure of query keyframe {} of session {}",
                                       e.query.keyframe, e.query.session);
  if (auto b = bind_ok(*state_, rc, what); !b) {
    sqlite3_clear_bindings(s);
    return b;
  }
  return state_->run(s, what);
}

Result<MapBatch> MapStore::begin_batch() {
  if (state_->in_batch) return make_error("{}: a batch is already open", state_->path);
  if (auto s = state_->run(state_->begin.get(), "beginning a batch"); !s) return s.error();
  state_->in_batch = true;
  return MapBatch(state_.get());
}

MapBatch::MapBatch(MapBatch&& other) noexcept : state_(std::exchange(other.state_, nullptr)) {}

MapBatch::~MapBatch() {
  if (state_ != nullptr) {
    (void)state_->run(state_->rollback.get(), "rolling back a batch");
    state_->in_batch = false;
  }
}

Status MapBatch::commit() {
  if (state_ == nullptr) return make_error("map batch: already committed or rolled back");
  MapState* state = std::exchange(state_, nullptr);
  Status status = state->run(state->commit.get(), "committing a batch");
  // A failed COMMIT (e.g. the disk is full) leaves the transaction open: undo it, nothing is acked.
  if (!status && !sqlite3_get_autocommit(state->db)) (void)state->run(state->rollback.get(), "rolling back a batch");
  state->in_batch = false;
  return status;
}

Result<MapLoadSummary> MapStore::load_keyframes(KeyframeDatabase& database, const MapLoadFilter& filter,
                                                std::vector<std::vector<float>>* branches,
                                                std::vector<KeyframeGeometry>* geometries,
                                                std::vector<std::optional<platform::PlanarPose>>* odometry) {
  auto statement = state_->prepare(
      "SELECT session, keyframe, t_ns, s_m, descriptor, scale, branch, geometry, camera, odometry_x, "
      "odometry_y, odometry_yaw FROM keyframes "
      "WHERE ?1 = 0 OR session < ?1 ORDER BY session, keyframe",
      "preparing the keyframe load");
  if (!statement) return statement.error();
  // A rig's further views, in the same order: each goes in after its keyframe's row.
  auto views = state_->prepare(
      "SELECT session, keyframe, camera, descriptor, scale, geometry FROM keyframe_views "
      "WHERE ?1 = 0 OR session < ?1 ORDER BY session, keyframe, camera",
      "preparing the keyframe-view load");
  if (!views) return views.error();
  sqlite3_stmt* s = statement->get();
  sqlite3_stmt* v = views->get();
  sqlite3_bind_int64(s, 1, filter.before_session);
  sqlite3_bind_int64(v, 1, filter.before_session);
  MapLoadSummary summary;
  const auto dimension = static_cast<std::size_t>(database.dimension());
  // One row of either table into the database: the codes at `codes_column` and the scale after them,
  // the geometry at `geometry_column`, the branch at `branch_column` (-1: none, a view).
  auto add_row = [&](sqlite3_stmt* st, const KeyframeInfo& info, int codes_column, int geometry_column,
                     int branch_column, const std::optional<platform::PlanarPose>& pose) -> Status {
    const auto* codes = static_cast<const std::int8_t*>(sqlite3_column_blob(st, codes_column));
    const auto length = static_cast<std::size_t>(sqlite3_column_bytes(st, codes_column));
    if (length != dimension) {
      return make_error(
          "{}: keyframe {} of session {} (camera {}) has a {}-byte descriptor, the database expects {}",
          state_->path, info.id, info.session, info.camera, length, dimension);
    }
    database.add_quantized(info, std::span<const std::int8_t>(codes, length),
                           static_cast<float>(sqlite3_column_double(st, codes_column + 1)));
    if (branches != nullptr) {
      branches->push_back(branch_column >= 0 ? column_blob<float>(st, branch_column) : std::vector<float>{});
    }
    if (geometries != nullptr) {
      auto geometry = parse_geometry(column_blob<std::uint8_t>(st, geometry_column));
      if (!geometry) {
        return make_error("{}: keyframe {} of session {} (camera {}): {}", state_->path, info.id,
                          info.session, info.camera, geometry.message());
      }
      geometries->push_back(std::move(*geometry));
    }
    if (odometry != nullptr) odometry->push_back(pose);
    return {};
  };
  int view_rc = sqlite3_step(v);
  int rc = SQLITE_ROW;
  while ((rc = sqlite3_step(s)) == SQLITE_ROW) {
    KeyframeInfo info;
    info.session = static_cast<std::uint32_t>(sqlite3_column_int64(s, 0));
    info.id = static_cast<std::uint64_t>(sqlite3_column_int64(s, 1));
    info.t_ns = sqlite3_column_int64(s, 2);
    info.s_m = sqlite3_column_double(s, 3);
    info.camera = sqlite3_column_int(s, 8);
    const std::optional<platform::PlanarPose> pose = column_odometry(s, 9);
    if (auto status = add_row(s, info, 4, 7, 6, pose); !status) return status.error();
    while (view_rc == SQLITE_ROW && static_cast<std::uint32_t>(sqlite3_column_int64(v, 0)) == info.session &&
           static_cast<std::uint64_t>(sqlite3_column_int64(v, 1)) == info.id) {
      KeyframeInfo view = info;
      view.camera = sqlite3_column_int(v, 2);
      if (auto status = add_row(v, view, 3, 5, -1, pose); !status) return status.error();
      ++summary.views;
      view_rc = sqlite3_step(v);
    }
    ++summary.keyframes_per_session[info.session];
    ++summary.total;
  }
  if (rc != SQLITE_DONE) return state_->error("loading keyframes");
  if (view_rc != SQLITE_DONE && view_rc != SQLITE_ROW) return state_->error("loading keyframe views");
  return summary;
}

Result<std::vector<SessionInfo>> MapStore::sessions() {
  auto statement = state_->prepare(
      "SELECT id, started_unix_ns, name, config_hash, notes, "
      "(SELECT count(*) FROM keyframes k WHERE k.session = s.id), "
      "(SELECT count(*) FROM loop_closures l WHERE l.query_session = s.id) FROM sessions s ORDER BY id",
      "preparing the session list");
  if (!statement) return statement.error();
  sqlite3_stmt* s = statement->get();
  std::vector<SessionInfo> sessions;
  int rc = SQLITE_ROW;
  while ((rc = sqlite3_step(s)) == SQLITE_ROW) {
    sessions.push_back({static_cast<std::uint32_t>(sqlite3_column_int64(s, 0)), sqlite3_column_int64(s, 1),
                        column_text(s, 2), column_text(s, 3), column_text(s, 4),
                        static_cast<std::uint64_t>(sqlite3_column_int64(s, 5)),
                        static_cast<std::uint64_t>(sqlite3_column_int64(s, 6))});
  }
  if (rc != SQLITE_DONE) return state_->error("listing sessions");
  return sessions;
}

Result<std::optional<StoredKeyframe>> MapStore::read_keyframe(std::uint32_t session, std::uint64_t id) {
  auto statement = state_->prepare(
      "SELECT t_ns, s_m, descriptor, scale, branch, thumbnail, geometry, camera, odometry_x, odometry_y, "
      "odometry_yaw FROM keyframes WHERE session = ?1 AND keyframe = ?2",
      "preparing the keyframe read");
  if (!statement) return statement.error();
  sqlite3_stmt* s = statement->get();
  sqlite3_bind_int64(s, 1, session);
  sqlite3_bind_int64(s, 2, static_cast<sqlite3_int64>(id));
  const int rc = sqlite3_step(s);
  if (rc == SQLITE_DONE) return std::optional<StoredKeyframe>();
  if (rc != SQLITE_ROW) return state_->error(fmt::format("reading keyframe {} of session {}", id, session));
  StoredKeyframe k;
  k.info = {id, session, sqlite3_column_double(s, 1), sqlite3_column_int64(s, 0)};
  k.codes = column_blob<std::int8_t>(s, 2);
  k.scale = static_cast<float>(sqlite3_column_double(s, 3));
  k.branch = column_blob<float>(s, 4);
  k.thumbnail = column_blob<std::uint8_t>(s, 5);
  k.geometry = column_blob<std::uint8_t>(s, 6);
  k.info.camera = sqlite3_column_int(s, 7);
  k.odometry = column_odometry(s, 8);
  auto views = state_->prepare(
      "SELECT camera, descriptor, scale, geometry FROM keyframe_views WHERE session = ?1 AND keyframe = ?2 "
      "ORDER BY camera",
      "preparing the keyframe-view read");
  if (!views) return views.error();
  sqlite3_stmt* v = views->get();
  sqlite3_bind_int64(v, 1, session);
  sqlite3_bind_int64(v, 2, static_cast<sqlite3_int64>(id));
  int view_rc = SQLITE_ROW;
  while ((view_rc = sqlite3_step(v)) == SQLITE_ROW) {
    k.views.push_back({sqlite3_column_int(v, 0), column_blob<std::int8_t>(v, 1),
                       static_cast<float>(sqlite3_column_double(v, 2)), column_blob<std::uint8_t>(v, 3)});
  }
  if (view_rc != SQLITE_DONE) {
    return state_->error(fmt::format("reading the views of keyframe {} of session {}", id, session));
  }
  return std::optional<StoredKeyframe>(std::move(k));
}

Result<std::vector<LoopClosureEvent>> MapStore::loop_closures(std::uint32_t session) {
  auto statement = state_->prepare(
      "SELECT query_session, query_keyframe, query_t_ns, query_s_m, match_session, match_keyframe, "
      "match_t_ns, "
      "match_s_m, score, direction, accepted, reason, tx, ty, tz, qw, qx, qy, qz, pose_source, query_camera, "
      "match_camera FROM loop_closures "
      "WHERE query_session = ?1 ORDER BY id",
      "preparing the loop-closure read");
  if (!statement) return statement.error();
  sqlite3_stmt* s = statement->get();
  sqlite3_bind_int64(s, 1, session);
  std::vector<LoopClosureEvent> events;
  int rc = SQLITE_ROW;
  auto ref = [s](int first) {
    return KeyframeRef{static_cast<std::uint64_t>(sqlite3_column_int64(s, first + 1)), sqlite3_column_int64(s, first + 2),
                       sqlite3_column_double(s, first + 3), static_cast<std::uint32_t>(sqlite3_column_int64(s, first))};
  };
  while ((rc = sqlite3_step(s)) == SQLITE_ROW) {
    LoopClosureEvent e;
    e.query = ref(0);
    e.match = ref(4);
    e.score = sqlite3_column_double(s, 8);
    e.direction = direction_from(column_text(s, 9));
    e.accepted = sqlite3_column_int(s, 10) != 0;
    e.reason = column_text(s, 11);
    if (sqlite3_column_type(s, 12) != SQLITE_NULL) {
      platform::Pose p;
      p.t = {sqlite3_column_double(s, 12), sqlite3_column_double(s, 13), sqlite3_column_double(s, 14)};
      p.q = Eigen::Quaterniond(sqlite3_column_double(s, 15), sqlite3_column_double(s, 16),
                               sqlite3_column_double(s, 17), sqlite3_column_double(s, 18));
      e.relative_pose = p;
    }
    e.pose_source = column_text(s, 19);
    e.query.camera = sqlite3_column_int(s, 20);
    e.match.camera = sqlite3_column_int(s, 21);
    events.push_back(std::move(e));
  }
  if (rc != SQLITE_DONE) return state_->error("reading loop closures");
  return events;
}

Result<std::string> MapStore::integrity_check() {
  auto statement = state_->prepare("PRAGMA integrity_check", "preparing the integrity check");
  if (!statement) return statement.error();
  std::string report;
  int rc = SQLITE_ROW;
  while ((rc = sqlite3_step(statement->get())) == SQLITE_ROW) {
    if (!report.empty()) report += '\n';
    report += column_text(statement->get(), 0);
  }
  if (rc != SQLITE_DONE) return state_->error("checking integrity");
  return report;
}

}  // namespace retrace::pipeline
