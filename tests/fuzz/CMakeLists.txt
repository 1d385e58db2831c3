# libFuzzer targets for the parsers of outside input (docs/fuzzing.md lists them and what each
# asserts). Built only when fuzzing is enabled (the `fuzz` preset, clang); tools/setup/fuzz.sh
# builds and runs them all, or run one with e.g.
#   build/fuzz/tests/fuzz/fuzz_candump -max_total_time=30 tests/fuzz/corpus/candump
if(NOT RETRACE_FUZZ_ENABLED)
  return()
endif()

# The parsers are compiled again with coverage instrumentation: libFuzzer only learns from code built
# with -fsanitize=fuzzer(-no-link), and retrace_drivers itself is built without it.
retrace_fuzz_library(retrace_fuzz_parsers
  SOURCES ${PROJECT_SOURCE_DIR}/drivers/can/candump/candump.cpp
  ${PROJECT_SOURCE_DIR}/drivers/recording/recording.cpp
  ${PROJECT_SOURCE_DIR}/drivers/recording/recording_writer.cpp
  LIBS retrace_platform opencv_core opencv_imgcodecs yaml-cpp)

retrace_fuzz_target(fuzz_candump fuzz_candump.cpp retrace_fuzz_parsers)
retrace_fuzz_target(fuzz_frames_csv fuzz_frames_csv.cpp retrace_fuzz_parsers)
retrace_fuzz_target(fuzz_tum fuzz_tum.cpp retrace_fuzz_parsers)
retrace_fuzz_target(fuzz_recording_yaml fuzz_recording_yaml.cpp retrace_fuzz_parsers)

# Model file header (safetensors structure, metadata, network description, tensor checks). The
# loader's sources are compiled again with coverage instrumentation, as above.
retrace_fuzz_library(retrace_fuzz_model_loader
  SOURCES ${PROJECT_SOURCE_DIR}/models/json_util.cpp
  ${PROJECT_SOURCE_DIR}/models/network.cpp
  ${PROJECT_SOURCE_DIR}/models/backbone_graph.cpp
  ${PROJECT_SOURCE_DIR}/models/pose_scaling.cpp
  ${PROJECT_SOURCE_DIR}/models/model_file.cpp
  ${PROJECT_SOURCE_DIR}/models/quantization.cpp
  LIBS retrace_platform Eigen3::Eigen nlohmann_json::nlohmann_json)
retrace_fuzz_target(fuzz_model_header fuzz_model_header.cpp retrace_fuzz_model_loader)

# CAN parsers of the vehicle drivers: DBC files and SLCAN messages (with the bit-field code).
retrace_fuzz_library(retrace_fuzz_can_parsers
  SOURCES ${PROJECT_SOURCE_DIR}/drivers/can/dbc/dbc.cpp
  ${PROJECT_SOURCE_DIR}/drivers/can/bit_field.cpp
  ${PROJECT_SOURCE_DIR}/drivers/can/slcan/slcan.cpp
  LIBS retrace_platform)
retrace_fuzz_target(fuzz_dbc fuzz_dbc.cpp retrace_fuzz_can_parsers)
retrace_fuzz_target(fuzz_slcan fuzz_slcan.cpp retrace_fuzz_can_parsers)

# The TOML reader (platform/config.cpp) with toml++ compiled in header-only: Debian's toml++ is a
# shared library built without coverage, and libFuzzer can only learn TOML's syntax from code it
# sees. Only config.cpp includes toml++, so this copy replaces retrace_platform's config.o.
retrace_fuzz_library(retrace_fuzz_toml
  SOURCES ${PROJECT_SOURCE_DIR}/platform/config.cpp
  LIBS retrace_platform)
target_compile_definitions(retrace_fuzz_toml PRIVATE TOML_HEADER_ONLY=1)

# The pipeline config (pipeline_config.cpp and the option loaders of its sections) and the map's
# geometry blob (verification.cpp: parse_geometry). These are compiled here, with what they call,
# rather than linking retrace_pipeline: clang 14 cannot build all of it (pipeline/half.h's _Float16
# is not supported on x86-64 before clang 15), and the parsers need only these files, with the
# [odometry] section's reader (drivers/can/odometry/signals.cpp). The models (engine kinds), the
# rest of the drivers (DBC, the odometry decoder) and OpenCV are linked normally.
retrace_fuzz_library(retrace_fuzz_pipeline_parsers
  SOURCES ${PROJECT_SOURCE_DIR}/pipeline/pipeline_config.cpp
  ${PROJECT_SOURCE_DIR}/pipeline/verification.cpp
  ${PROJECT_SOURCE_DIR}/pipeline/keyframe_selector.cpp
  ${PROJECT_SOURCE_DIR}/pipeline/confidence_sharing.cpp
  ${PROJECT_SOURCE_DIR}/pipeline/opposite_evidence.cpp
  ${PROJECT_SOURCE_DIR}/pipeline/ground_check.cpp
  ${PROJECT_SOURCE_DIR}/pipeline/structure_check.cpp
  ${PROJECT_SOURCE_DIR}/drivers/can/odometry/signals.cpp
  LIBS retrace_fuzz_toml retrace_models retrace_drivers
  opencv_core opencv_calib3d opencv_features2d opencv_imgproc)
retrace_fuzz_target(fuzz_pipeline_config fuzz_pipeline_config.cpp retrace_fuzz_pipeline_parsers)
retrace_fuzz_target(fuzz_geometry fuzz_geometry.cpp retrace_fuzz_pipeline_parsers)

# The synthetic world file (tools/synth/world_params.cpp), with the presets embedded as
# tools/synth/CMakeLists.txt embeds them, so that the renderer (retrace_synth) is not needed.
set(RETRACE_FUZZ_PRESETS_CPP ${CMAKE_CURRENT_BINARY_DIR}/embedded_presets.cpp)
file(GLOB RETRACE_FUZZ_PRESETS ${PROJECT_SOURCE_DIR}/tools/synth/presets/*.toml)
add_custom_command(
  OUTPUT ${RETRACE_FUZZ_PRESETS_CPP}
  COMMAND ${CMAKE_COMMAND} -DPRESET_DIR=${PROJECT_SOURCE_DIR}/tools/synth/presets -DOUT=${RETRACE_FUZZ_PRESETS_CPP}
          -P ${PROJECT_SOURCE_DIR}/tools/synth/embed_presets.cmake
  DEPENDS ${RETRACE_FUZZ_PRESETS} ${PROJECT_SOURCE_DIR}/tools/synth/embed_presets.cmake
  COMMENT "Embedding the synth presets (fuzz_world)")
retrace_fuzz_library(retrace_fuzz_world
  SOURCES ${PROJECT_SOURCE_DIR}/tools/synth/world_params.cpp
  ${RETRACE_FUZZ_PRESETS_CPP}
  LIBS retrace_fuzz_toml)
retrace_fuzz_target(fuzz_world fuzz_world.cpp retrace_fuzz_world)

# The event log of `retrace eval loop` (tools/eval/loop_eval.cpp, with platform/text.cpp's line
# reader); the ground-truth code beside it comes from retrace_closure_truth, linked normally (it
# needs no pipeline library, see tools/eval/CMakeLists.txt).
retrace_fuzz_library(retrace_fuzz_event_log
  SOURCES ${PROJECT_SOURCE_DIR}/tools/eval/loop_eval.cpp
  ${PROJECT_SOURCE_DIR}/platform/text.cpp
  LIBS retrace_closure_truth nlohmann_json::nlohmann_json)
retrace_fuzz_target(fuzz_event_log fuzz_event_log.cpp retrace_fuzz_event_log)

# Model importers beside the model file loader above: the ORB-VLAD vocabulary file and the TF.js
# layers format, all instrumented (they need nothing of retrace_models but the loader's sources and
# OpenCV's ORB, which is linked normally).
retrace_fuzz_library(retrace_fuzz_model_importers
  SOURCES ${PROJECT_SOURCE_DIR}/models/orb_vlad/orb_vlad.cpp
  ${PROJECT_SOURCE_DIR}/models/tfjs/tfjs_model.cpp
  LIBS retrace_fuzz_model_loader
  opencv_core opencv_features2d opencv_imgproc)
retrace_fuzz_target(fuzz_orb_vlad fuzz_orb_vlad.cpp retrace_fuzz_model_importers)
retrace_fuzz_target(fuzz_tfjs fuzz_tfjs.cpp retrace_fuzz_model_importers)

# The ONNX import (models/onnx/), only where the ONNX/protobuf option is on (RETRACE_ONNX_ENABLED);
# with random_model.cpp for the weights a file may leave out.
if(RETRACE_ONNX_ENABLED)
  add_library(retrace_fuzz_onnx STATIC
    ${PROJECT_SOURCE_DIR}/models/onnx/onnx_model.cpp
    ${PROJECT_SOURCE_DIR}/models/random_model.cpp
  )
  target_compile_options(retrace_fuzz_onnx PRIVATE -fsanitize=fuzzer-no-link,address,undefined)
  target_link_libraries(retrace_fuzz_onnx PUBLIC retrace_fuzz_model_loader
    PRIVATE onnx_proto protobuf::libprotobuf)
  retrace_fuzz_target(fuzz_onnx fuzz_onnx.cpp retrace_fuzz_onnx)
endif()
