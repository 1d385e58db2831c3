// The map store: one SQLite file holding every session a vehicle has driven, its keyframes (time,
// travelled distance, int8 place descriptor, regressor branch features, JPEG thumbnail) and the loop
// closures found, so that the next session relocalises against earlier ones (`--map FILE`).
//
// Durability: the file is in WAL mode with synchronous=FULL, and add_keyframe() returns only after
// its transaction has committed and the WAL has been fsync'ed. A keyframe that was acknowledged
// (add_keyframe() returned ok, or MapBatch::commit() did for a batch) survives a SIGKILL of the
// process and a power cut; one that was not is either entirely present or entirely absent, and the
// file is never corrupt (tests/pipeline/map_store_kill_test.cpp kills a writer at random moments).
//
// Layout (schema version 4, docs/map-format.md):
//   descriptor  int8 codes, exactly `dimension` bytes, plus the REAL `scale` — the same quantization
//               as KeyframeDatabase (quantize_int8), so loading needs no float round trip and search
//               results equal those of the in-memory database that saw the float descriptors.
//   branch      the siamese regressor's keyframe branch vector as little-endian fp32: kept exact,
//               so a pose regressed from the map equals one regressed in the session that made it.
//               fp16 would halve it; at the 1/4-width regressor it is small next to the thumbnail.
//   thumbnail   the caller's JPEG bytes, stored as they are (never decoded here).
//   odometry    the keyframe vehicle's dead-reckoned planar pose in its session's odometry frame
//               (x, y, yaw; NULL where none was known, and in maps older than version 4): what the
//               pose prior needs to name a later session's candidates once a closure tied the two.
//
// Thread-safety: none; callers serialise every call. In a pipeline run two threads write one
// MapStore under one mutex (pipeline.cpp, Run::attach_map): the match thread commits each keyframe
// (MatchStage::on_keyframe_added) and the regress+sinks thread stores the loop closures. Other
// processes may read the file concurrently (WAL readers never block the writer).
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "pipeline/events.h"
#include "pipeline/keyframe_database.h"
#include "pipeline/verification.h"
#include "platform/clock.h"
#include "platform/planar_pose.h"
#include "platform/result.h"

namespace retrace::pipeline {

// A rig's further view of a keyframe (docs/rigs.md): another camera's descriptor and geometry.
struct ViewRecord {
  int camera = 0;
  std::span<const std::int8_t> codes;  // descriptor codes, `dimension` of them
  float scale = 0;
  std::span<const std::uint8_t> geometry;  // serialise(KeyframeGeometry) (may be empty)
};

// What add_keyframe() stores; the spans are borrowed for the call only.
struct KeyframeRecord {
  KeyframeInfo info;                       // id, session, s_m, t_ns, the keyframe camera
  std::span<const std::int8_t> codes;      // descriptor codes, `dimension` of them
  float scale = 0;                         // quantization scale of the codes
  std::span<const float> branch;           // regressor branch vector (may be empty)
  std::span<const std::uint8_t> thumbnail; // JPEG bytes (may be empty)
  std::span<const std::uint8_t> geometry;  // serialise(KeyframeGeometry) (may be empty)
  std::span<const ViewRecord> views{};     // the rig's other cameras' views (none: one camera)
  std::optional<platform::PlanarPose> odometry{};  // dead-reckoned pose in the session's frame
};

struct StoredView {
  int camera = 0;
  std::vector<std::int8_t> codes;
  float scale = 0;
  std::vector<std::uint8_t> geometry;
};

// One keyframe as read back from the file.
struct StoredKeyframe {
  KeyframeInfo info;
  std::vector<std::int8_t> codes;
  float scale = 0;
  std::vector<float> branch;
  std::vector<std::uint8_t> thumbnail;
  std::vector<std::uint8_t> geometry;  // serialised KeyframeGeometry (may be empty)
  std::vector<StoredView> views;       // the rig's further views, by camera
  std::optional<platform::PlanarPose> odometry;
  // A record borrowing this keyframe's data, without its views, e.g. to copy it into another map.
  KeyframeRecord record() const { return {info, codes, scale, branch, thumbnail, geometry, {}, odometry}; }
};

struct SessionInfo {
  std::uint32_t id = 0;
  std::int64_t started_unix_ns = 0;  // wall clock (CLOCK_REALTIME): when the session began
  std::string name;
  std::string config_hash;
  std::string notes;
  std::uint64_t keyframes = 0;
  std::uint64_t loop_closures = 0;
};

// Which sessions load_keyframes() reads: those with an id below `before_session` (0 = all).
struct MapLoadFilter {
  std::uint32_t before_session = 0;
};

struct MapLoadSummary {
  std::map<std::uint32_t, std::uint64_t> keyframes_per_session;
  std::uint64_t total = 0;
  std::uint64_t views = 0;  // further views of a rig's keyframes, a database row each beside `total`
};

struct MapState;  // the connection and its cached prepared statements (map_store.cpp)

// An explicit transaction: keyframes and loop closures added while it is open are committed together
// by commit() (one fsync for all of them), and none of them is acknowledged before commit() returns
// ok. Destroying it uncommitted rolls everything back. Batching trades latency of acknowledgement
// for throughput, e.g. when importing a recording; the pipeline commits each keyframe on its own.
class MapBatch {
 public:
  MapBatch(MapBatch&& other) noexcept;
  MapBatch& operator=(MapBatch&&) = delete;
  MapBatch(const MapBatch&) = delete;
  ~MapBatch();
  platform::Status commit();

 private:
  friend class MapStore;
  explicit MapBatch(MapState* state) : state_(state) {}
  MapState* state_;  // borrowed from the MapStore, which must outlive the batch; null once ended
};

class MapStore {
 public:
  static constexpr int kSchemaVersion = 4;
  // PRAGMA application_id of a Retrace map ("RTRC"): tells our file from any other SQLite file.
  static constexpr std::int32_t kApplicationId = 0x52545243;

  // Opens `path`, creating it (or an empty file) as a new map, or migrating an older schema.
  // Refuses a file that is not SQLite, a SQLite file of another application, and a schema version
  // newer than kSchemaVersion, naming the file.
  static platform::Result<MapStore> open(const std::string& path);

  MapStore(MapStore&&) noexcept;
  MapStore& operator=(MapStore&&) noexcept;
  ~MapStore();

  const std::string& path() const;

  // Starts a session; its id is above every id ever handed out in this file, also across crashes
  // and deleted sessions. `started_unix_ns` 0 takes the wall clock now.
  platform::Result<std::uint32_t> begin_session(const std::string& name, const std::string& config_hash = "",
                                                const std::string& notes = "", std::int64_t started_unix_ns = 0);

  // Stores one keyframe of an existing session; returns after the commit is durable (unless a
  // MapBatch is open, then at its commit). Fails on a duplicate (session, id).
  platform::Status add_keyframe(const KeyframeRecord& record);
  // Stores a loop closure (query/match refs, score, direction, verdict and reason, relative pose
  // if present). The latency fields are not stored: they are the events' business.
  platform::Status add_loop_closure(const LoopClosureEvent& event);

  // Opens a batch (see MapBatch). Fails if one is already open.
  platform::Result<MapBatch> begin_batch();

  // Appends the keyframes of the filtered sessions to `database` (in session, id order), and their
  // branch vectors to `branches`, their geometry to `geometries` and their dead-reckoned poses to
  // `odometry` when given (one per database row, same order; a further view takes its keyframe's
  // pose). Fails, naming the keyframe, if a descriptor's length differs from database.dimension().
  platform::Result<MapLoadSummary> load_keyframes(
      KeyframeDatabase& database, const MapLoadFilter& filter, std::vector<std::vector<float>>* branches = nullptr,
      std::vector<KeyframeGeometry>* geometries = nullptr,
      std::vector<std::optional<platform::PlanarPose>>* odometry = nullptr);

  platform::Result<std::vector<SessionInfo>> sessions();
  platform::Result<std::optional<StoredKeyframe>> read_keyframe(std::uint32_t session, std::uint64_t id);
  // All loop closures whose query is in `session`, in insertion order (latency_ms left empty).
  platform::Result<std::vector<LoopClosureEvent>> loop_closures(std::uint32_t session);

  // PRAGMA integrity_check: "ok" or SQLite's list of problems.
  platform::Result<std::string> integrity_check();

 private:
  explicit MapStore(std::unique_ptr<MapState> state);
  std::unique_ptr<MapState> state_;
};

}  // namespace retrace::pipeline
