#include "models/model_file.h"

#include <cstring>
#include <fstream>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "models/random_model.h"
#include "tests/models/tiny_networks.h"
#include "tests/support/test_support.h"

namespace retrace::models {
namespace {

using ::testing::HasSubstr;

std::vector<std::byte> to_bytes(std::string_view s) {
  std::vector<std::byte> out(s.size());
  std::memcpy(out.data(), s.data(), s.size());
  return out;
}

// A file image from a raw header text and data bytes, for structurally broken files.
std::vector<std::byte> raw_file(const std::string& header, std::size_t data_bytes) {
  std::vector<std::byte> out(8);
  const std::uint64_t n = header.size();
  for (int i = 0; i < 8; ++i) out[i] = static_cast<std::byte>((n >> (8 * i)) & 0xFF);
  const auto h = to_bytes(header);
  out.insert(out.end(), h.begin(), h.end());
  out.resize(out.size() + data_bytes, std::byte{0x5A});
  return out;
}

struct Fixture {
  NetworkDescription network;
  ModelMetadata metadata;
  std::vector<TensorData> tensors;
};

Fixture make_fixture(const NetworkDescription& network, std::uint64_t seed) {
  Fixture f{network, default_metadata(network), {}};
  RandomInitOptions options;
  options.seed = seed;
  options.random_biases = true;
  f.tensors = to_tensor_data(network, random_weights(network, options));
  return f;
}

std::string load_error(const Fixture& f) {
  auto image = serialise_safetensors(f.tensors, metadata_to_strings(f.metadata));
  if (!image) return "serialise: " + image.message();
  auto model = ModelFile::from_bytes(std::move(*image), "broken.safetensors");
  return model ? std::string("(accepted)") : model.message();
}

TEST(ModelFileTest, WriteReadRoundTripIsBitExact) {
  retrace::testing::ScratchDir dir("model_file_round_trip");
  const std::uint64_t seed = retrace::testing::test_seed(11);
  for (const NetworkDescription& network :
       {testing::tiny_netvlad(), testing::tiny_fc(true), testing::tiny_pose()}) {
    Fixture f = make_fixture(network, seed);
    f.metadata.provenance = {
        "synth forest seed 3", "train --epochs 2", "abc123", "2024-05-01T12:00:00Z", {{"host", "ci"}}};
    f.metadata.extra["format"] = "pt";
    f.metadata.preprocessing.colour_order = ColourOrder::kBgr;
    f.metadata.preprocessing.mean = {0.1F, 0.2F, 0.30000001F};
    if (f.metadata.pose_scaling) {
      f.metadata.pose_scaling->min = {-3.25, -0.1, -1e-3, -0.7071067811865476, -1.0, -0.3, 0.2};
      f.metadata.pose_scaling->max = {4.5, 0.1, 2e-3, 0.7071067811865476, 1.0, 0.3, 1.0};
    }
    const std::string path = dir.file(network.name + ".safetensors");
    ASSERT_TRUE(write_model_file(path, f.metadata, f.tensors)) << network.name;

    auto model = ModelFile::open(path);
    ASSERT_TRUE(model) << model.message();
    EXPECT_EQ(model->tensors().size(), f.tensors.size());
    for (const TensorData& t : f.tensors) {
      const TensorEntry* e = model->find(t.name);
      ASSERT_NE(e, nullptr) << t.name;
      EXPECT_EQ(e->shape, t.shape);
      EXPECT_EQ(e->dtype, DType::kF32);
      const auto bytes = model->data(*e);
      ASSERT_EQ(bytes.size(), t.bytes.size()) << t.name;
      EXPECT_EQ(std::memcmp(bytes.data(), t.bytes.data(), bytes.size()), 0) << t.name;
    }
    const ModelMetadata& m = model->metadata();
    EXPECT_EQ(to_json(m.network), to_json(f.metadata.network));
    EXPECT_EQ(m.preprocessing, f.metadata.preprocessing);
    EXPECT_EQ(m.pose_scaling, f.metadata.pose_scaling);  // doubles bit-exact through JSON
    EXPECT_EQ(m.provenance, f.metadata.provenance);
    EXPECT_EQ(m.quantization, "{}");
    EXPECT_EQ(m.extra, f.metadata.extra);
    EXPECT_EQ(model->raw_metadata(), metadata_to_strings(f.metadata));
    // Data section starts 8-byte aligned, as safetensors' own writer does.
    std::ifstream in(path, std::ios::binary);
    std::uint64_t header_length = 0;
    in.read(reinterpret_cast<char*>(&header_length), 8);
    EXPECT_EQ((8 + header_length) % 8, 0U);

    auto values = model->read_f32(f.tensors.front().name);
    ASSERT_TRUE(values);
    EXPECT_EQ(values->size() * 4, f.tensors.front().bytes.size());
  }
}

TEST(ModelFileTest, SafetensorsStructureWithOtherDtypes) {
  nlohmann::json h = {{"a", {{"dtype", "U8"}, {"shape", {3}}, {"data_offsets", {0, 3}}}},
                      {"b", {{"dtype", "F16"}, {"shape", {2, 1}}, {"data_offsets", {3, 7}}}},
                      {"c", {{"dtype", "I32"}, {"shape", {1}}, {"data_offsets", {7, 11}}}},
                      {"d", {{"dtype", "I8"}, {"shape", {0, 4}}, {"data_offsets", {11, 11}}}},
                      {"__metadata__", {{"k", "v"}}}};
  auto parsed = parse_safetensors(raw_file(h.dump(), 11));
  ASSERT_TRUE(parsed) << parsed.message();
  ASSERT_EQ(parsed->tensors.size(), 4U);
  EXPECT_EQ(parsed->tensors[0].name, "a");
  EXPECT_EQ(parsed->tensors[1].dtype, DType::kF16);
  EXPECT_EQ(parsed->tensors[3].element_count(), 0);
  EXPECT_EQ(parsed->metadata.at("k"), "v");
}

TEST(ModelFileTest, WrongShapeIsRefusedWithTheTensorName) {
  Fixture f = make_fixture(testing::tiny_netvlad(), 1);
  for (TensorData& t : f.tensors) {
    if (t.name == "backbone.conv1_1.weight") t.shape = {4, 3, 9};  // same byte count, wrong shape
  }
  const std::string e = load_error(f);
  EXPECT_THAT(e, HasSubstr("broken.safetensors"));
  EXPECT_THAT(e, HasSubstr("\"backbone.conv1_1.weight\": expected shape [4, 3, 3, 3], found [4, 3, 9]"));
}

TEST(ModelFileTest, MissingAndUnexpectedTensorsAreRefused) {
  Fixture missing = make_fixture(testing::tiny_netvlad(), 2);
  std::erase_if(missing.tensors, [](const TensorData& t) { return t.name == "netvlad.centroids"; });
  EXPECT_THAT(load_error(missing), HasSubstr("tensor \"netvlad.centroids\" missing"));
  EXPECT_THAT(load_error(missing), HasSubstr("[3, 6]"));

  Fixture extra = make_fixture(testing::tiny_netvlad(), 2);
  const std::vector<float> v(4, 1.0F);
  extra.tensors.push_back(TensorData::from_f32("backbone.conv9_9.weight", {4}, v));
  EXPECT_THAT(load_error(extra), HasSubstr("tensor \"backbone.conv9_9.weight\" is not part of"));

  // write_model_file applies the same checks before writing anything.
  retrace::testing::ScratchDir dir("model_file_refuse");
  auto s = write_model_file(dir.file("x.safetensors"), missing.metadata, missing.tensors);
  ASSERT_FALSE(s);
  EXPECT_THAT(s.message(), HasSubstr("netvlad.centroids"));
}

TEST(ModelFileTest, NonF32TensorInAnFp32ModelIsRefused) {
  Fixture f = make_fixture(testing::tiny_netvlad(), 3);
  for (TensorData& t : f.tensors) {
    if (t.name == "netvlad.assign.bias") {
      t.dtype = DType::kI32;  // 3 elements * 4 bytes, structurally fine
    }
  }
  EXPECT_THAT(load_error(f),
              HasSubstr("\"netvlad.assign.bias\": expected dtype F32 in an fp32 model, found I32"));
}

TEST(ModelFileTest, TruncatedDataNamesTheTensor) {
  Fixture f = make_fixture(testing::tiny_netvlad(), 4);
  auto image = serialise_safetensors(f.tensors, metadata_to_strings(f.metadata));
  ASSERT_TRUE(image);
  image->erase(image->end() - 3, image->end());  // erase, not resize: GCC 12 warns falsely on resize
  auto model = ModelFile::from_bytes(std::move(*image), "cut.safetensors");
  ASSERT_FALSE(model);
  // The last tensor in data order is the projection bias.
  EXPECT_THAT(model.message(), HasSubstr("tensor \"projection.bias\""));
  EXPECT_THAT(model.message(), HasSubstr("truncated"));
}

TEST(ModelFileTest, BadHeaderLengthIsRefused) {
  Fixture f = make_fixture(testing::tiny_netvlad(), 5);
  auto image = serialise_safetensors(f.tensors, metadata_to_strings(f.metadata));
  ASSERT_TRUE(image);
  std::vector<std::byte> huge = *image;
  huge[5] = std::byte{0x7F};
  auto a = ModelFile::from_bytes(huge, "huge.safetensors");
  ASSERT_FALSE(a);
  EXPECT_THAT(a.message(), HasSubstr("header length"));

  std::vector<std::byte> zero = *image;
  std::fill(zero.begin(), zero.begin() + 8, std::byte{0});
  EXPECT_FALSE(ModelFile::from_bytes(zero, "zero"));
  EXPECT_THAT(parse_safetensors(std::vector<std::byte>(5)).message(), HasSubstr("shorter than the 8-byte"));

  retrace::testing::ScratchDir dir("model_file_empty");
  retrace::testing::write_text(dir.path() / "empty.safetensors", "");
  EXPECT_FALSE(ModelFile::open(dir.file("empty.safetensors")));
  EXPECT_THAT(ModelFile::open(dir.file("absent.safetensors")).message(), HasSubstr("cannot open"));
}

TEST(ModelFileTest, UnknownOrMissingVersionIsRefused) {
  Fixture f = make_fixture(testing::tiny_netvlad(), 6);
  auto strings = metadata_to_strings(f.metadata);
  strings["retrace_model_format"] = "2";
  auto image = serialise_safetensors(f.tensors, strings);
  ASSERT_TRUE(image);
  auto model = ModelFile::from_bytes(std::move(*image));
  ASSERT_FALSE(model);
  EXPECT_THAT(model.message(), HasSubstr("\"retrace_model_format\" is \"2\""));

  strings.erase("retrace_model_format");
  auto bare = serialise_safetensors(f.tensors, strings);
  ASSERT_TRUE(bare);
  EXPECT_THAT(ModelFile::from_bytes(std::move(*bare)).message(), HasSubstr("not a Retrace model file"));
}

TEST(ModelFileTest, UnknownDtypeIsRefused) {
  const std::string h = R"({"w":{"dtype":"BF16","shape":[2],"data_offsets":[0,4]}})";
  auto parsed = parse_safetensors(raw_file(h, 4), "bf16.safetensors");
  ASSERT_FALSE(parsed);
  EXPECT_THAT(parsed.message(), HasSubstr("bf16.safetensors: tensor \"w\": unknown dtype \"BF16\""));
}

TEST(ModelFileTest, OffsetProblemsAreRefused) {
  const auto error = [](const std::string& header, std::size_t data) {
    auto r = parse_safetensors(raw_file(header, data));
    return r ? std::string("(accepted)") : r.message();
  };
  EXPECT_THAT(error(R"({"a":{"dtype":"U8","shape":[4],"data_offsets":[0,4]},
                        "b":{"dtype":"U8","shape":[4],"data_offsets":[2,6]}})",
                    6),
              HasSubstr("tensor \"b\" data_offsets [2, 6) overlap tensor \"a\""));
  EXPECT_THAT(error(R"({"a":{"dtype":"U8","shape":[4],"data_offsets":[0,4]},
                        "b":{"dtype":"U8","shape":[4],"data_offsets":[5,9]}})",
                    9),
              HasSubstr("tensor \"b\" starts at byte 5"));
  EXPECT_THAT(error(R"({"a":{"dtype":"U8","shape":[4],"data_offsets":[0,4]}})", 6),
              HasSubstr("trailing bytes"));
  EXPECT_THAT(error(R"({"a":{"dtype":"F32","shape":[4],"data_offsets":[0,4]}})", 4),
              HasSubstr("F32 [4] needs 16 bytes"));
  EXPECT_THAT(error(R"({"a":{"dtype":"U8","shape":[4],"data_offsets":[4,0]}})", 4), HasSubstr("end before"));
  EXPECT_THAT(error(R"({"a":{"dtype":"U8","shape":[-4],"data_offsets":[0,4]}})", 4), HasSubstr("dimension"));
  EXPECT_THAT(error(R"({"a":{"dtype":"U8","shape":[65536,65536,65536,65536],"data_offsets":[0,4]}})", 4),
              HasSubstr("more than 2^48"));
  EXPECT_THAT(error(R"({"a":{"dtype":"U8","shape":[4],"data_offsets":[0,4]},
                        "a":{"dtype":"U8","shape":[4],"data_offsets":[4,8]}})",
                    8),
              HasSubstr("duplicate key \"a\""));
  EXPECT_THAT(error(R"({"a":{"dtype":"U8","shape":[4],"data_offsets":[0,4],"x":1}})", 4),
              HasSubstr("unknown field"));
  EXPECT_THAT(error(R"({"__metadata__":{"k":1}})", 0), HasSubstr("expected a string value"));
  EXPECT_THAT(error(R"([{"a":1}])", 0), HasSubstr("does not start with"));
  EXPECT_THAT(error(R"({"a":{"b":{"c":[[1]]}}})", 0), HasSubstr("nested"));
  EXPECT_THAT(error(R"({"a":)", 0), HasSubstr("invalid JSON"));
}

TEST(ModelFileTest, MetadataConsistencyIsChecked) {
  Fixture f = make_fixture(testing::tiny_netvlad(), 7);
  f.metadata.preprocessing.input_width = 224;
  EXPECT_THAT(load_error(f), HasSubstr("\"preprocessing\": input 224x12"));

  Fixture pose = make_fixture(testing::tiny_pose(), 7);
  pose.metadata.pose_scaling.reset();
  EXPECT_THAT(load_error(pose), HasSubstr("\"pose_scaling\" missing"));

  Fixture not_pose = make_fixture(testing::tiny_fc(false), 7);
  not_pose.metadata.pose_scaling = PoseScaling{};
  EXPECT_THAT(load_error(not_pose), HasSubstr("\"pose_scaling\" present"));

  Fixture bad_net = make_fixture(testing::tiny_fc(false), 7);
  auto strings = metadata_to_strings(bad_net.metadata);
  strings["network"] = R"({"head":"fc"})";
  auto image = serialise_safetensors(bad_net.tensors, strings);
  ASSERT_TRUE(image);
  EXPECT_THAT(ModelFile::from_bytes(std::move(*image)).message(), HasSubstr("network.backbone: missing"));
}

TEST(ModelFileTest, WriterRefusesInconsistentTensors) {
  const std::vector<float> v(3, 0.0F);
  EXPECT_FALSE(serialise_safetensors({TensorData::from_f32("a", {4}, v)}, {}));
  EXPECT_FALSE(
      serialise_safetensors({TensorData::from_f32("a", {3}, v), TensorData::from_f32("a", {3}, v)}, {}));
  EXPECT_FALSE(serialise_safetensors({TensorData::from_f32("__metadata__", {3}, v)}, {}));
  EXPECT_TRUE(serialise_safetensors({TensorData::from_f32("a", {3}, v)}, {}));
}

TEST(ModelFileTest, RandomModelOfAPresetLoads) {
  retrace::testing::ScratchDir dir("random_model");
  auto n = network_preset("pose_regressor:vgg16-w1/8@64");
  ASSERT_TRUE(n) << n.message();
  ASSERT_TRUE(write_random_model(dir.file("p.safetensors"), *n, {42, false}));
  auto model = ModelFile::open(dir.file("p.safetensors"));
  ASSERT_TRUE(model) << model.message();
  EXPECT_EQ(model->network().head_kind, HeadKind::kPoseRegressor);
  EXPECT_THAT(model->metadata().provenance.training_data, HasSubstr("seed 42"));
  // Same seed, same weights.
  EXPECT_EQ(random_weights(*n, {42, false}), random_weights(*n, {42, false}));
  EXPECT_NE(random_weights(*n, {42, false}), random_weights(*n, {43, false}));
}

}  // namespace
}  // namespace retrace::models
