# libFuzzer targets for the parsers of outside input (candump logs, frames.csv, TUM trajectories,
# recording.yaml). Built only when fuzzing is enabled (the `fuzz` preset, clang); run one with e.g.
#   build/fuzz/tests/fuzz/fuzz_candump -max_total_time=30
if(NOT RETRACE_FUZZ_ENABLED)
  return()
endif()

# The parsers are compiled again with coverage instrumentation: libFuzzer only learns from code built
# with -fsanitize=fuzzer(-no-link), and retrace_drivers itself is built without it.
add_library(retrace_fuzz_parsers STATIC
  ${PROJECT_SOURCE_DIR}/drivers/can/candump/candump.cpp
  ${PROJECT_SOURCE_DIR}/drivers/recording/recording.cpp
  ${PROJECT_SOURCE_DIR}/drivers/recording/recording_writer.cpp
)
target_compile_options(retrace_fuzz_parsers PRIVATE -fsanitize=fuzzer-no-link,address,undefined)
target_link_libraries(retrace_fuzz_parsers PUBLIC retrace_platform opencv_core opencv_imgcodecs yaml-cpp)

retrace_fuzz_target(fuzz_candump fuzz_candump.cpp retrace_fuzz_parsers)
retrace_fuzz_target(fuzz_frames_csv fuzz_frames_csv.cpp retrace_fuzz_parsers)
retrace_fuzz_target(fuzz_tum fuzz_tum.cpp retrace_fuzz_parsers)
retrace_fuzz_target(fuzz_recording_yaml fuzz_recording_yaml.cpp retrace_fuzz_parsers)

# Model file header (safetensors structure, metadata, network description, tensor checks). The
# loader's sources are compiled again with coverage instrumentation, as above.
add_library(retrace_fuzz_model_loader STATIC
  ${PROJECT_SOURCE_DIR}/models/json_util.cpp
  ${PROJECT_SOURCE_DIR}/models/network.cpp
  ${PROJECT_SOURCE_DIR}/models/pose_scaling.cpp
  ${PROJECT_SOURCE_DIR}/models/model_file.cpp
  ${PROJECT_SOURCE_DIR}/models/quantization.cpp
)
target_compile_options(retrace_fuzz_model_loader PRIVATE -fsanitize=fuzzer-no-link,address,undefined)
target_link_libraries(retrace_fuzz_model_loader PUBLIC retrace_platform Eigen3::Eigen nlohmann_json::nlohmann_json)
retrace_fuzz_target(fuzz_model_header fuzz_model_header.cpp retrace_fuzz_model_loader)

# CAN parsers of the vehicle drivers: DBC files and SLCAN messages (with the bit-field code).
add_library(retrace_fuzz_can_parsers STATIC
  ${PROJECT_SOURCE_DIR}/drivers/can/dbc/dbc.cpp
  ${PROJECT_SOURCE_DIR}/drivers/can/bit_field.cpp
  ${PROJECT_SOURCE_DIR}/drivers/can/slcan/slcan.cpp
)
target_compile_options(retrace_fuzz_can_parsers PRIVATE -fsanitize=fuzzer-no-link,address,undefined)
target_link_libraries(retrace_fuzz_can_parsers PUBLIC retrace_platform)
retrace_fuzz_target(fuzz_dbc fuzz_dbc.cpp retrace_fuzz_can_parsers)
retrace_fuzz_target(fuzz_slcan fuzz_slcan.cpp retrace_fuzz_can_parsers)
