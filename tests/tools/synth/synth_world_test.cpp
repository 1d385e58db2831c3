// The synthetic world without rendering: world-file parsing and its error messages, the presets, the
// out-and-back route geometry, speeds and stops, determinism of generation, and the CAN odometry.
#include <cmath>
#include <cstring>
#include <filesystem>
#include <numbers>
#include <set>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "drivers/can/odometry/j1939.h"
#include "tests/support/test_support.h"
#include "tools/synth/sensors.h"
#include "tools/synth/world.h"
#include "tools/synth/world_params.h"

namespace retrace::tools::synth {
namespace {

using ::testing::HasSubstr;
constexpr double kPi = std::numbers::pi;

double heading_difference(double a, double b) { return std::abs(std::remainder(a - b, 2 * kPi)); }

// ------------------------------------------------------------------------------------------ parsing

TEST(SynthWorldFile, DefaultsApplyAndValuesAreRead) {
  auto w = parse_world_text("name = \"tiny\"\n[road]\nmain_length_m = 55\n[camera]\nwidth = 320\n", "w.toml");
  ASSERT_TRUE(w.ok()) << w.message();
  EXPECT_EQ(w->name, "tiny");
  EXPECT_DOUBLE_EQ(w->road.main_length_m, 55.0);
  EXPECT_EQ(w->camera.width, 320);
  EXPECT_EQ(w->camera.height, 480);                 // default
  EXPECT_DOUBLE_EQ(w->camera.baseline_m, 0.3);      // default
  EXPECT_DOUBLE_EQ(w->camera.hfov_deg, 90.0);       // default
}

TEST(SynthWorldFile, UnknownKeyNamesFileLineAndKey) {
  auto w = parse_world_text("[road]\nmain_length_m = 50\nwidht_m = 3\n", "w.toml");
  ASSERT_FALSE(w.ok());
  EXPECT_THAT(w.message(), HasSubstr("w.toml:3"));
  EXPECT_THAT(w.message(), HasSubstr("road.widht_m"));
}

TEST(SynthWorldFile, UnknownTableIsAnError) {
  auto w = parse_world_text("name = \"x\"\n\n[weather]\nrain = true\n", "w.toml");
  ASSERT_FALSE(w.ok());
  EXPECT_THAT(w.message(), HasSubstr("w.toml:3"));
  EXPECT_THAT(w.message(), HasSubstr("weather"));
}

TEST(SynthWorldFile, OutOfRangeValueNamesFileLineAndKey) {
  auto w = parse_world_text("[camera]\nwidth = 640\nfps = -1\n", "w.toml");
  ASSERT_FALSE(w.ok());
  EXPECT_THAT(w.message(), HasSubstr("w.toml:3"));
  EXPECT_THAT(w.message(), HasSubstr("camera.fps"));
  EXPECT_THAT(w.message(), HasSubstr("-1"));
}

TEST(SynthWorldFile, WrongTypeNamesKeyAndTypes) {
  auto w = parse_world_text("[forest]\ntree_density = \"many\"\n", "w.toml");
  ASSERT_FALSE(w.ok());
  EXPECT_THAT(w.message(), HasSubstr("w.toml:2"));
  EXPECT_THAT(w.message(), HasSubstr("forest.tree_density"));
  EXPECT_THAT(w.message(), HasSubstr("expected a number, got a string"));
}

TEST(SynthWorldFile, BadRangePairIsAnError) {
  auto w = parse_world_text("[environment]\nexposure = [2.0, 1.0]\n", "w.toml");
  ASSERT_FALSE(w.ok());
  EXPECT_THAT(w.message(), HasSubstr("w.toml:2"));
  EXPECT_THAT(w.message(), HasSubstr("environment.exposure"));
}

TEST(SynthWorldFile, BadRouteLegsAreErrors) {
  auto unknown = parse_world_text("[route]\nlegs = [\"start\", \"moon\"]\n", "w.toml");
  ASSERT_FALSE(unknown.ok());
  EXPECT_THAT(unknown.message(), HasSubstr("w.toml:2"));
  EXPECT_THAT(unknown.message(), HasSubstr("route.legs"));
  EXPECT_THAT(unknown.message(), HasSubstr("moon"));
  auto no_branch = parse_world_text("[route]\nlegs = [\"start\", \"branch\"]\n", "w.toml");
  ASSERT_FALSE(no_branch.ok());
  EXPECT_THAT(no_branch.message(), HasSubstr("branch_length_m"));
  auto repeated = parse_world_text("[route]\nlegs = [\"start\", \"start\"]\n", "w.toml");
  ASSERT_FALSE(repeated.ok());
  auto sharp = parse_world_text("[road]\nbranch_length_m = 60\n[route]\nlegs = [\"start\", \"end\", \"branch\"]\n", "w.toml");
  ASSERT_FALSE(sharp.ok());
  EXPECT_THAT(sharp.message(), HasSubstr("w.toml:4"));
}

TEST(SynthWorldFile, MissingFileIsNamed) {
  auto w = load_world_file("/nonexistent/world.toml");
  ASSERT_FALSE(w.ok());
  EXPECT_THAT(w.message(), HasSubstr("/nonexistent/world.toml"));
}

TEST(SynthWorldFile, SyntaxErrorNamesLine) {
  auto w = parse_world_text("[road\nmain_length_m = 3\n", "w.toml");
  ASSERT_FALSE(w.ok());
  EXPECT_THAT(w.message(), HasSubstr("w.toml:1"));
}

// ------------------------------------------------------------------------------ randomised worlds

constexpr const char* kRandomized = R"(name = "drawn"
[road]
main_length_m = 60
[randomize]
terrain.relief_m = [2, 16]
road.curviness = [0.2, 0.9]
forest.birch = { values = [0.1, 0.5, 0.9] }
forest.tree_height_min_m = [6, 14]
forest.tree_height_max_m = [12, 26]
camera.height_m = [2.0, 3.2]
)";

double drawn_value(const WorldParams& w, const std::string& key) {
  for (const auto& [k, v] : w.drawn) {
    if (k == key) return v;
  }
  ADD_FAILURE() << "nothing drawn for " << key;
  return NAN;
}

TEST(SynthRandomize, DrawsAreDeterministicPerSeedInsideTheirRangesAndPassTheFilesChecks) {
  auto base = parse_world_text(kRandomized, "r.toml");
  ASSERT_TRUE(base.ok()) << base.message();
  ASSERT_EQ(base->randomize.size(), 6u);
  auto a = draw_world(*base, 7);
  auto again = draw_world(*base, 7);
  auto other = draw_world(*base, 8);
  ASSERT_TRUE(a.ok() && again.ok() && other.ok()) << a.message() << again.message() << other.message();
  EXPECT_EQ(a->drawn, again->drawn);
  EXPECT_EQ(describe(*a), describe(*again));
  EXPECT_NE(a->drawn, other->drawn);
  std::set<double> birch;
  for (std::uint64_t seed = 1; seed <= 60; ++seed) {
    auto w = draw_world(*base, seed);
    ASSERT_TRUE(w.ok()) << w.message();
    ASSERT_EQ(w->drawn.size(), 6u);
    EXPECT_GE(w->terrain.relief_m, 2.0);
    EXPECT_LE(w->terrain.relief_m, 16.0);
    EXPECT_EQ(w->terrain.relief_m, drawn_value(*w, "terrain.relief_m")) << "the drawn value is the world's";
    EXPECT_GE(w->road.curviness, 0.2);
    EXPECT_LE(w->road.curviness, 0.9);
    EXPECT_GE(w->camera.height_m, 2.0);
    EXPECT_LE(w->camera.height_m, 3.2);
    EXPECT_LE(w->forest.tree_height_min_m, w->forest.tree_height_max_m)
        << "a draw breaking the check is redrawn";
    birch.insert(w->forest.birch);
    EXPECT_DOUBLE_EQ(w->road.main_length_m, 60.0) << "keys not in [randomize] keep the file's value";
  }
  EXPECT_EQ(birch, (std::set<double>{0.1, 0.5, 0.9}));

  auto plain = parse_world_text("[road]\nmain_length_m = 60\n", "p.toml");
  ASSERT_TRUE(plain.ok());
  auto same = draw_world(*plain, 7);
  ASSERT_TRUE(same.ok());
  EXPECT_TRUE(same->drawn.empty());
  EXPECT_EQ(describe(*same), describe(*plain));
}

TEST(SynthRandomize, BadRangesAndKeysAreNamed) {
  struct Case {
    const char* line;
    const char* expected;
  };
  for (const Case& c :
       {Case{"camera.hfov_deg = [60, 200]", "randomize.camera.hfov_deg': 200"},
        Case{"terrain.relif_m = [1, 2]", "relif_m"}, Case{"terrain.relief_m = [3]", "expected [min, max]"},
        Case{"terrain.relief_m = [5, 2]", "min <= max"},
        Case{"terrain.relief_m = { values = [] }", "values = [a, b, ...]"},
        Case{"relief_m = [1, 2]", "expected a table of world keys"}}) {
    const std::string text = std::string("[randomize]\n") + c.line + "\n";
    auto parsed = parse_world_text(text, "bad.toml");
    platform::Result<WorldParams> drawn = parsed.ok() ? draw_world(*parsed, 1) : parsed;
    ASSERT_FALSE(drawn.ok()) << c.line;
    EXPECT_THAT(drawn.message(), HasSubstr(c.expected)) << c.line;
    EXPECT_THAT(drawn.message(), HasSubstr("bad.toml:2")) << c.line;
  }
}

// Log piles that come and go between passes: each pile is missing from a pass with the chance
// 1 - log_pile_presence, drawn with the seed; at the default 1 every pile is always there.
TEST(SynthWorld, LogPilesComeAndGoBetweenPassesWithTheirPresence) {
  const std::string text = "[road]\nmain_length_m = 150\n[forest]\nlog_pile_spacing_m = 5\n";
  auto always = parse_world_text(text, "w.toml");
  auto sometimes = parse_world_text(text + "log_pile_presence = 0.5\n", "w.toml");
  ASSERT_TRUE(always.ok() && sometimes.ok()) << always.message() << sometimes.message();
  auto a = World::generate(*always, 3);
  auto b = World::generate(*sometimes, 3);
  auto b_again = World::generate(*sometimes, 3);
  ASSERT_TRUE(a.ok() && b.ok() && b_again.ok());
  ASSERT_EQ(a->objects.size(), b->objects.size()) << "presence does not move or add objects";
  const int passes = static_cast<int>(b->environments.size());
  ASSERT_GE(passes, 2);
  int piles = 0, absent = 0, absent_somewhere = 0;
  for (std::size_t i = 0; i < b->objects.size(); ++i) {
    const ObjectInstance& o = b->objects[i];
    EXPECT_EQ(a->objects[i].absent_passes, 0u);
    EXPECT_EQ(o.absent_passes, b_again->objects[i].absent_passes) << "deterministic per seed";
    if (o.kind != ObjectKind::kLogPile) {
      EXPECT_EQ(o.absent_passes, 0u) << "only log piles come and go";
      continue;
    }
    ++piles;
    for (int k = 0; k < passes; ++k) absent += o.present_on(k) ? 0 : 1;
    absent_somewhere += o.absent_passes != 0 ? 1 : 0;
    EXPECT_TRUE(o.present_on(passes + 40)) << "passes beyond the mask count as present";
  }
  ASSERT_GE(piles, 8);
  const double share = static_cast<double>(absent) / (piles * passes);
  EXPECT_GT(share, 0.25);
  EXPECT_LT(share, 0.75);
  EXPECT_GT(absent_somewhere, 0);
  for (int k = 0; k < passes; ++k) EXPECT_EQ(b->environments[static_cast<std::size_t>(k)].pass, k);
}

TEST(SynthPresets, AllParseAndUnknownIsAnError) {
  const auto names = preset_names();
  EXPECT_THAT(names, ::testing::Contains("forest-small"));
  EXPECT_THAT(names, ::testing::Contains("forest-run"));
  for (const auto& name : names) {
    auto w = load_preset(name);
    ASSERT_TRUE(w.ok()) << name << ": " << w.message();
    EXPECT_EQ(w->name, name);
  }
  auto unknown = load_preset("forest-huge");
  ASSERT_FALSE(unknown.ok());
  EXPECT_THAT(unknown.message(), HasSubstr("forest-small"));
}

// ------------------------------------------------------------------------------------------- worlds

const World& small_world() {
  static const World world = [] {
    auto w = World::generate(*load_preset("forest-small"), 7);
    if (!w.ok()) throw std::runtime_error(w.message());
    return std::move(*w);
  }();
  return world;
}

const World& run_world() {
  static const World world = [] {
    auto w = World::generate(*load_preset("forest-run"), 7);
    if (!w.ok()) throw std::runtime_error(w.message());
    return std::move(*w);
  }();
  return world;
}

TEST(SynthPresets, SmallFitsInThreeHundredFrames) {
  const World& w = small_world();
  const int frames = static_cast<int>(std::floor(w.route.duration_s() * w.params.camera.fps)) + 1;
  EXPECT_LE(std::min(frames, w.params.camera.max_frames), 300);
  EXPECT_GT(w.params.camera.max_frames, 0);
  // The cap must not cut off the way back: the whole route fits.
  EXPECT_LE(frames, w.params.camera.max_frames) << "route lasts " << w.route.duration_s() << " s";
  EXPECT_EQ(w.route.passes().size(), 2u);
}

TEST(SynthPresets, RunIsLongWithSeveralPasses) {
  const World& w = run_world();
  EXPECT_GE(w.route.length_m(), 2000.0);
  EXPECT_GE(w.route.passes().size(), 4u);
  EXPECT_TRUE(w.roads.has_branch());
}

TEST(SynthWorld, HasEverySpeciesAndObjectKind) {
  const World& w = small_world();
  std::array<int, kObjectKinds> counts{};
  for (const ObjectInstance& o : w.objects) ++counts[static_cast<std::size_t>(o.kind)];
  for (ObjectKind kind : {ObjectKind::kSpruce, ObjectKind::kPine, ObjectKind::kBirch, ObjectKind::kBush,
                          ObjectKind::kFern, ObjectKind::kGrass, ObjectKind::kRock, ObjectKind::kStump,
                          ObjectKind::kLogPile}) {
    EXPECT_GT(counts[static_cast<std::size_t>(kind)], 0) << "kind " << static_cast<int>(kind);
  }
  EXPECT_GT(counts[static_cast<int>(ObjectKind::kCabin)] + counts[static_cast<int>(ObjectKind::kSignPost)] +
                counts[static_cast<int>(ObjectKind::kTower)],
            0);
  EXPECT_EQ(counts[static_cast<int>(ObjectKind::kMarker)], 0);
}

TEST(SynthWorld, LandmarksCanBeSwitchedOff) {
  auto params = *load_preset("forest-small");
  params.forest.landmark_spacing_m = 0;
  auto w = World::generate(params, 7);
  ASSERT_TRUE(w.ok()) << w.message();
  for (const ObjectInstance& o : w->objects) {
    EXPECT_TRUE(o.kind != ObjectKind::kCabin && o.kind != ObjectKind::kSignPost && o.kind != ObjectKind::kTower);
  }
}

TEST(SynthWorld, TreesKeepClearOfTheRoad) {
  const World& w = small_world();
  for (const ObjectInstance& o : w.objects) {
    if (!is_tree(o.kind)) continue;
    const NearestRoad near = w.roads.nearest(Eigen::Vector2d(o.position.x(), o.position.y()));
    if (near.road < 0) continue;
    EXPECT_GT(near.distance, w.params.road.width_m * 0.5 + w.params.forest.clearance_m - 1e-6);
  }
}

bool same_objects(const World& a, const World& b) {
  if (a.objects.size() != b.objects.size()) return false;
  for (std::size_t i = 0; i < a.objects.size(); ++i) {
    const ObjectInstance &x = a.objects[i], &y = b.objects[i];
    if (x.kind != y.kind || x.variant != y.variant || x.position != y.position || x.yaw != y.yaw ||
        x.scale_xy != y.scale_xy || x.scale_z != y.scale_z || x.tint != y.tint) {
      return false;
    }
  }
  return true;
}

TEST(SynthWorld, SameSeedSameWorldOtherSeedOtherWorld) {
  const auto params = *load_preset("forest-small");
  auto a = World::generate(params, 11);
  auto b = World::generate(params, 11);
  auto c = World::generate(params, 12);
  ASSERT_TRUE(a.ok() && b.ok() && c.ok());
  EXPECT_TRUE(same_objects(*a, *b));
  EXPECT_FALSE(same_objects(*a, *c));
  EXPECT_EQ(a->route.length_m(), b->route.length_m());
  EXPECT_NE(a->route.path()[500].p, c->route.path()[500].p);
}

// -------------------------------------------------------------------------------------------- route

// For every sample of pass `a` on the main road (away from the loops and the junction), the nearest
// sample of pass `b` and the heading difference there.
std::vector<double> heading_differences_at_same_place(const World& w, int a, int b, double max_distance) {
  const auto& path = w.route.path();
  std::vector<double> out;
  const Pass& pa = w.route.passes()[static_cast<std::size_t>(a)];
  const Pass& pb = w.route.passes()[static_cast<std::size_t>(b)];
  for (double s = pa.s_begin; s <= pa.s_end; s += 2.0) {
    const PathSample sa = w.route.sample_at(s);
    const NearestRoad road = w.roads.nearest(sa.p);
    const double end_zone = std::min(15.0, 0.2 * w.roads.main().length());  // the loops' stems
    if (road.road != 0 || road.s < end_zone || road.s > w.roads.main().length() - end_zone) continue;
    if (w.roads.has_branch() && std::abs(road.s - w.roads.branch_at_s()) < 25.0) continue;
    double best = 1e9;
    double heading = 0;
    for (std::size_t i = static_cast<std::size_t>(pb.s_begin / kPathStep); i < static_cast<std::size_t>(pb.s_end / kPathStep) && i < path.size(); ++i) {
      const double d = (path[i].p - sa.p).norm();
      if (d < best) {
        best = d;
        heading = path[i].heading;
      }
    }
    if (best < max_distance) out.push_back(heading_difference(sa.heading, heading));
  }
  return out;
}

TEST(SynthRoute, OppositePassesHeadOppositeWays) {
  const World& w = small_world();
  const auto diffs = heading_differences_at_same_place(w, 0, 1, 1.0);
  ASSERT_GE(diffs.size(), 5u);
  for (double d : diffs) EXPECT_NEAR(d, kPi, 20.0 * kPi / 180.0);
}

TEST(SynthRoute, RunHasOppositeAndSameDirectionRevisits) {
  const World& w = run_world();
  ASSERT_GE(w.route.passes().size(), 4u);
  const auto opposite = heading_differences_at_same_place(w, 0, 1, 1.0);
  const auto same = heading_differences_at_same_place(w, 0, 2, 1.0);
  ASSERT_GE(opposite.size(), 50u);
  ASSERT_GE(same.size(), 20u);
  for (double d : opposite) EXPECT_NEAR(d, kPi, 20.0 * kPi / 180.0);
  for (double d : same) EXPECT_LT(d, 20.0 * kPi / 180.0);
}

TEST(SynthRoute, GroundTruthHeadingsOfOppositeFramesDifferByHalfATurn) {
  // The same check on the poses the recording's ground truth is made of, sampled at frame times.
  const World& w = small_world();
  const StereoRig rig = make_rig(w.params.camera);
  struct Sample {
    Eigen::Vector3d p;
    Eigen::Vector3d forward;
    int pass;
  };
  std::vector<Sample> samples;
  for (double t = 0; t < w.route.duration_s(); t += 1.0 / w.params.camera.fps) {
    const VehicleState st = w.route.state_at(t);
    const platform::Pose cam = st.T_world_vehicle * rig.T_vehicle_left;
    samples.push_back({cam.t, cam.rotation().col(2), st.pass});
  }
  int pairs = 0;
  for (const Sample& a : samples) {
    if (a.pass != 0) continue;
    const NearestRoad road = w.roads.nearest(a.p.head<2>());
    if (road.road != 0 || road.s < 10 || road.s > w.roads.main().length() - 10) continue;
    for (const Sample& b : samples) {
      if (b.pass != 1 || (b.p - a.p).head<2>().norm() > 0.5) continue;
      const double angle = std::acos(std::clamp(a.forward.head<2>().normalized().dot(b.forward.head<2>().normalized()), -1.0, 1.0));
      EXPECT_NEAR(angle, kPi, 20.0 * kPi / 180.0);
      ++pairs;
    }
  }
  EXPECT_GE(pairs, 3);
}

TEST(SynthRoute, SpeedsStayInRangeAndTheVehicleStops) {
  const World& w = run_world();
  double max_speed = 0;
  int stopped_samples = 0, moving_samples = 0;
  for (double t = 1.0; t < w.route.duration_s() - 1.0; t += 0.25) {
    const VehicleState st = w.route.state_at(t);
    max_speed = std::max(max_speed, st.speed);
    EXPECT_GE(st.speed, -1e-9);
    (st.speed < 0.01 ? stopped_samples : moving_samples)++;
  }
  EXPECT_LE(max_speed, w.params.route.speed_max_mps + 1e-6);
  EXPECT_GT(max_speed, 2.0);
  EXPECT_GT(stopped_samples, 0) << "no stops along " << w.route.length_m() << " m";
  EXPECT_GT(moving_samples, 10 * stopped_samples);  // stops are occasional
}

TEST(SynthRoute, PosesAreContinuous) {
  const World& w = small_world();
  VehicleState prev = w.route.state_at(0);
  for (double t = 0.05; t < w.route.duration_s(); t += 0.05) {
    const VehicleState st = w.route.state_at(t);
    EXPECT_LT((st.T_world_vehicle.t - prev.T_world_vehicle.t).norm(), 0.05 * 3.5);
    EXPECT_LT(platform::rotation_angle(st.T_world_vehicle.q, prev.T_world_vehicle.q), 0.05 * 1.5);
    prev = st;
  }
}

// -------------------------------------------------------------------------------------------- rig

TEST(SynthRig, CameraLooksForwardAndSlightlyDown) {
  CameraParams params;
  const StereoRig rig = make_rig(params);
  EXPECT_NEAR(rig.intrinsics.fx, 320.0, 1e-9);  // 640 px over 90 degrees
  EXPECT_NEAR(rig.intrinsics.cx, 319.5, 1e-12);
  EXPECT_NEAR(rig.intrinsics.cy, 239.5, 1e-12);
  const Eigen::Matrix3d R = rig.T_vehicle_left.rotation();
  EXPECT_GT(R.col(2).x(), 0.99);           // z (optical axis) forward
  EXPECT_LT(R.col(2).z(), -0.05);          // pitched down
  EXPECT_NEAR(R.col(0).y(), -1.0, 1e-9);   // x to the right (vehicle -y)
  EXPECT_GT(-R.col(1).z(), 0.99);          // y down
  EXPECT_NEAR(rig.T_vehicle_left.t.z(), 2.5, 1e-12);
  EXPECT_NEAR((rig.T_vehicle_left.t - rig.T_vehicle_right.t).norm(), 0.3, 1e-12);
  EXPECT_GT(rig.T_vehicle_left.t.y(), rig.T_vehicle_right.t.y());  // left is left
}

TEST(SynthWorldFile, ExtraCamerasAreReadInOrderAndBadOnesNamed) {
  auto w = parse_world_text(
      "[[cameras]]\nname = \"rear\"\nyaw_deg = 180\n[[cameras]]\nname = \"side\"\nyaw_deg = 90\nhfov_deg = "
      "120\n",
      "w.toml");
  ASSERT_TRUE(w.ok()) << w.message();
  ASSERT_EQ(w->extra_cameras.size(), 2u);
  EXPECT_EQ(w->extra_cameras[0].name, "rear");
  EXPECT_DOUBLE_EQ(w->extra_cameras[0].forward_m, -1.0);  // default: behind the vehicle origin
  EXPECT_EQ(w->extra_cameras[1].name, "side");
  EXPECT_DOUBLE_EQ(w->extra_cameras[1].hfov_deg, 120.0);

  auto taken = parse_world_text("[[cameras]]\nname = \"left\"\n", "w.toml");
  ASSERT_FALSE(taken.ok());
  EXPECT_THAT(taken.message(), HasSubstr("w.toml:2"));
  EXPECT_THAT(taken.message(), HasSubstr("name"));
  auto twice = parse_world_text("[[cameras]]\nname = \"rear\"\n[[cameras]]\nname = \"rear\"\n", "w.toml");
  EXPECT_FALSE(twice.ok());
  auto wide = parse_world_text("[[cameras]]\nname = \"rear\"\nhfov_deg = 200\n", "w.toml");
  ASSERT_FALSE(wide.ok());
  EXPECT_THAT(wide.message(), HasSubstr("hfov_deg"));
  auto unknown = parse_world_text("[[cameras]]\nname = \"rear\"\nroll_deg = 3\n", "w.toml");
  ASSERT_FALSE(unknown.ok());
  EXPECT_THAT(unknown.message(), HasSubstr("roll_deg"));
}

TEST(SynthRig, ARearCameraLooksBackAndDownAndRidesOnTheSameMount) {
  CameraParams params;
  ExtraCameraParams rear;
  rear.name = "rear";
  rear.hfov_deg = 120;
  const StereoRig rig = make_rig(params, {rear});
  ASSERT_EQ(rig.extra.size(), 1u);
  const RigCamera& c = rig.extra[0];
  const Eigen::Matrix3d R = c.T_vehicle_cam.rotation();
  EXPECT_LT(R.col(2).x(), -0.99);        // optical axis backward
  EXPECT_LT(R.col(2).z(), -0.05);        // pitched down
  EXPECT_NEAR(R.col(0).y(), 1.0, 1e-9);  // x to the right of a camera looking back: vehicle +y
  EXPECT_GT(-R.col(1).z(), 0.99);        // y down
  EXPECT_NEAR(c.T_vehicle_cam.t.x(), -1.0, 1e-12);
  EXPECT_NEAR(c.intrinsics.fx, 0.5 * 640 / std::tan(60.0 * kPi / 180.0), 1e-9);
  // The left camera's pose times T_left_cam is the rear camera's.
  EXPECT_LT(((rig.T_vehicle_left * c.T_left_cam).t - c.T_vehicle_cam.t).norm(), 1e-12);
  EXPECT_LT(platform::rotation_angle((rig.T_vehicle_left * c.T_left_cam).q, c.T_vehicle_cam.q), 1e-12);
  // Forward cameras are as they always were (no rig camera changes the stereo pair).
  EXPECT_EQ(make_rig(params).T_vehicle_left.q.coeffs(), rig.T_vehicle_left.q.coeffs());
  const auto calibration = calibrations(rig);
  ASSERT_EQ(calibration.size(), 3u);
  EXPECT_EQ(calibration[2].name, "rear");
  EXPECT_NEAR(calibration[2].fx, c.intrinsics.fx, 1e-12);
}

TEST(SynthRig, JitterIsSmallAndDeterministic) {
  CameraParams params;
  const Jitter a(params, Rng(3, kStreamJitter)), b(params, Rng(3, kStreamJitter));
  double max_angle = 0;
  for (double t = 0; t < 20; t += 0.1) {
    const platform::Pose pa = a.at(t, 2.0), pb = b.at(t, 2.0);
    EXPECT_EQ(pa.t, pb.t);
    max_angle = std::max(max_angle, 2 * std::acos(std::min(1.0, std::abs(pa.q.w()))));
    EXPECT_LT(pa.t.norm(), 0.05);
  }
  EXPECT_GT(max_angle, 0.0);
  EXPECT_LT(max_angle, 1.0 * kPi / 180.0);
}

// -------------------------------------------------------------------------------------- odometry

TEST(SynthOdometry, CanCarriesScaledNoisySpeedAndBiasedYawRate) {
  const World& w = run_world();
  OdometryParams params = w.params.odometry;
  params.slip_per_km = 0;
  const double duration = 300.0;
  const auto frames = simulate_odometry(w.route, params, duration, Rng(5, kStreamOdometry));
  int ccvs = 0, vdc2 = 0;
  double ratio_sum = 0, ratio_n = 0, yaw_error_sum = 0;
  platform::TimeNs last = -1;
  for (const auto& f : frames) {
    EXPECT_GE(f.t_ns, last);
    last = f.t_ns;
    const VehicleState st = w.route.state_at(static_cast<double>(f.t_ns) * 1e-9);
    if (auto v = drivers::j1939::decode_ccvs_speed_mps(f)) {
      ++ccvs;
      EXPECT_EQ(drivers::j1939::source_of(f.id), params.ccvs_source);
      if (st.speed > 1.0) {
        ratio_sum += *v / st.speed;
        ++ratio_n;
      }
    } else if (auto y = drivers::j1939::decode_vdc2_yaw_rate(f)) {
      ++vdc2;
      EXPECT_EQ(drivers::j1939::source_of(f.id), params.vdc2_source);
      yaw_error_sum += *y - st.yaw_rate;
    } else {
      ADD_FAILURE() << "a frame that is neither CCVS nor VDC2";
    }
  }
  EXPECT_NEAR(ccvs, duration * params.rate_hz, 2);
  EXPECT_NEAR(vdc2, duration * params.rate_hz, 2);
  ASSERT_GT(ratio_n, 100);
  EXPECT_NEAR(ratio_sum / ratio_n, params.speed_scale, 0.01);
  EXPECT_NEAR(yaw_error_sum / vdc2, params.yaw_rate_bias_rad_s, 0.002);
}

TEST(SynthOdometry, SlipMakesTheWheelsReadFast) {
  const World& w = run_world();
  OdometryParams params = w.params.odometry;
  params.slip_per_km = 50;
  params.slip_max = 0.3;
  params.speed_noise_mps = 0;
  params.speed_scale = 1.0;
  const auto frames = simulate_odometry(w.route, params, 400.0, Rng(5, kStreamOdometry));
  double worst = 0;
  for (const auto& f : frames) {
    if (auto v = drivers::j1939::decode_ccvs_speed_mps(f)) {
      const double truth = w.route.state_at(static_cast<double>(f.t_ns) * 1e-9).speed;
      if (truth > 0.5) worst = std::max(worst, *v / truth - 1.0);
    }
  }
  EXPECT_GT(worst, 0.1);
  EXPECT_LT(worst, 0.31);
}

// Every world file in config/worlds loads and draws its seed-3 world (the evaluation scripts render
// each at seed 3), so a held-out world cannot be committed broken and found so only at evaluation.
TEST(WorldFiles, EveryCommittedWorldLoadsAndDraws) {
  int files = 0;
  for (const auto& entry :
       std::filesystem::directory_iterator(std::string(RETRACE_SOURCE_DIR) + "/config/worlds")) {
    if (entry.path().extension() != ".toml") continue;
    ++files;
    auto world = load_world_file(entry.path().string());
    ASSERT_TRUE(world) << world.message();
    auto drawn = draw_world(*world, 3);
    EXPECT_TRUE(drawn) << entry.path() << ": " << drawn.message();
  }
  EXPECT_GE(files, 3);
}

}  // namespace
}  // namespace retrace::tools::synth
