#include "platform/config.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

namespace retrace::platform {
namespace {

using ::testing::HasSubstr;

const char* kVehicle = R"(# a vehicle
name = "harvester-7"

[keyframe]
spacing_m = 2
exclude_recent_m = 50.5

[[cameras]]
name = "left"
size = [640.0, 480.0]
)";

TEST(Config, ReadsValuesAndKeepsDefaultsForAbsentKeys) {
  auto config = Config::parse(kVehicle, "vehicle.toml");
  ASSERT_TRUE(config.ok()) << config.message();
  std::string name;
  ASSERT_TRUE(config->root().require("name", name).ok());
  EXPECT_EQ(name, "harvester-7");
  auto keyframe = config->root().table("keyframe");
  ASSERT_TRUE(keyframe.ok());
  double spacing = 0;
  double tau = 0.7;
  ASSERT_TRUE(keyframe->get("spacing_m", spacing).ok());  // an integer where a number is expected
  ASSERT_TRUE(keyframe->get("tau", tau).ok());
  EXPECT_DOUBLE_EQ(spacing, 2.0);
  EXPECT_DOUBLE_EQ(tau, 0.7);
  auto cameras = config->root().tables("cameras");
  ASSERT_TRUE(cameras.ok());
  ASSERT_EQ(cameras->size(), 1u);
  std::vector<double> size;
  ASSERT_TRUE((*cameras)[0].get("size", size).ok());
  EXPECT_EQ(size, (std::vector<double>{640.0, 480.0}));
}

TEST(Config, WrongTypeNamesFileLineAndKey) {
  auto config = Config::parse("[keyframe]\nspacing_m = \"two\"\n", "vehicle.toml");
  ASSERT_TRUE(config.ok());
  double spacing = 1;
  auto status = config->root().table("keyframe")->get("spacing_m", spacing);
  ASSERT_FALSE(status.ok());
  EXPECT_THAT(status.message(), HasSubstr("vehicle.toml:2"));
  EXPECT_THAT(status.message(), HasSubstr("keyframe.spacing_m"));
  EXPECT_THAT(status.message(), HasSubstr("expected a number, got a string"));
  EXPECT_DOUBLE_EQ(spacing, 1.0);  // untouched on error
}

TEST(Config, UnknownKeyIsAnErrorWithItsLine) {
  auto config = Config::parse("[keyframe]\nspacing_m = 2\nspaceing = 3\n", "vehicle.toml");
  ASSERT_TRUE(config.ok());
  auto status = config->root().table("keyframe")->reject_unknown({"spacing_m", "exclude_recent_m"});
  ASSERT_FALSE(status.ok());
  EXPECT_THAT(status.message(), HasSubstr("vehicle.toml:3"));
  EXPECT_THAT(status.message(), HasSubstr("keyframe.spaceing"));
}

TEST(Config, MissingRequiredKeyIsNamed) {
  auto config = Config::parse("[map]\n", "vehicle.toml");
  ASSERT_TRUE(config.ok());
  std::string file;
  auto status = config->root().table("map")->require("file", file);
  ASSERT_FALSE(status.ok());
  EXPECT_THAT(status.message(), HasSubstr("map.file"));
}

TEST(Config, SyntaxErrorNamesLineAndColumn) {
  auto config = Config::parse("a = 1\nb = = 2\n", "broken.toml");
  ASSERT_FALSE(config.ok());
  EXPECT_THAT(config.message(), HasSubstr("broken.toml:2:"));
}

TEST(Config, MissingFileIsNamed) {
  auto config = Config::load_file("/nonexistent/vehicle.toml");
  ASSERT_FALSE(config.ok());
  EXPECT_THAT(config.message(), HasSubstr("/nonexistent/vehicle.toml"));
}

// tests/fuzz/fuzz_world and fuzz_pipeline_config found "legs115" and a degree sign, and a date
// with a quote and U+FEEF inside it (mutated files): toml++ 3.3's whitespace lookup reaches
// __builtin_unreachable() for such a character where TOML expects a key, a value or whitespace
// (undefined behaviour, which the asan preset makes a failure). Config refuses characters beyond
// ASCII there first, naming the line and column; strings and comments keep them.
TEST(Config, FuzzedCharactersBeyondAsciiOutsideStringsAreRefusedFirst) {
  const std::vector<std::pair<std::string, std::string>> refused = {
      {"[route]\nlegs115\xC2\xB0 = 1\n", "x.toml:2:8:"},
      {"\xCC\xAA", "x.toml:1:1:"},
      {"a = 1 \xC3\xA4\n", "x.toml:1:7:"},
      {"s = \"\"\"\\\n\xC2\xA7\"\"\"\n", "x.toml:2:1:"},  // after a line-ending backslash
      {"s = \"\"\"\\  \r\n  \xC2\xA7\"\"\"\n", "x.toml:2:3:"},
      {"s = \"\"\"\\\xC2\xA7\"\"\"\n", "x.toml:1:9:"},  // an escape
      {"s = \"\\\xC2\xA7\"\n", "x.toml:1:7:"},
      {"s = '''a''''\nb\xC2\xB0 = 1\n", "x.toml:2:2:"},  // the quote after ''' is the string's
      // A quote inside a bare value starts no string; toml++ read the rest as the value's.
      {"a = 1980-11-27T0\"\xEF\xBB\xAF\"\n", "x.toml:1:18:"},
      {"a = [2[r`nn\"\"\"\xEF\xBB\xBB\"\"\"]\n", "x.toml:1:15:"},
      {"a = [2[r`nn\"\".\"\xEF\xBB\xBB#\n", "x.toml:1:16:"},
      {"a= 8*EE['''\"\"\xEF\xBB\xBB# f\n", "x.toml:1:14:"},
  };
  for (const auto& [text, where] : refused) {
    auto config = Config::parse(text, "x.toml");
    ASSERT_FALSE(config.ok()) << text;
    EXPECT_THAT(config.message(), HasSubstr(where + " a character beyond ASCII")) << config.message();
  }
  const std::vector<std::string> parsed = {
      "\xEF\xBB\xBF# \xC2\xB0 in a comment\nname = \"\xC3\xA4 \\\" \xC2\xB0\"  # \xC2\xA7\n",
      "s = '\xC2\xB0'\nt = '''\n\xC2\xB0\n'''\nu = \"\"\"\\\n  a\xC2\xB0\"\"\"\nv = \"\"\"x\"\"\"\"\n",
      "\"k\xC3\xA4y\" = 1\n'k\xC3\xB6' = 2\na.\"b\".c = 3\n",
      "a={b=\"\xC3\xA4\", c=[1,\"\xC3\xB6\"]}\nd = [\n  \"\xC2\xB0\", # \xC2\xB0\n  "
      "1979-05-27T07:32:00Z,\n]\n[t.\"u\"]\nv=\"\xC2\xB0\"\n",
  };
  for (const std::string& text : parsed) {
    auto config = Config::parse(text, "x.toml");
    EXPECT_TRUE(config.ok()) << text << ": " << config.message();
  }
}

TEST(Config, IntegerOutOfRangeForIntIsRefused) {
  auto config = Config::parse("n = 99999999999\n", "x.toml");
  ASSERT_TRUE(config.ok());
  int n = 0;
  EXPECT_FALSE(config->root().get("n", n).ok());
  std::int64_t wide = 0;
  EXPECT_TRUE(config->root().get("n", wide).ok());
  EXPECT_EQ(wide, 99999999999);
}

}  // namespace
}  // namespace retrace::platform
