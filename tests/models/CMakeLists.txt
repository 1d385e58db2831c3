retrace_test(models_test
  SOURCES network_test.cpp model_file_test.cpp pose_scaling_test.cpp reference_ops_test.cpp
          reference_engine_test.cpp backbone_graph_test.cpp
  LIBS retrace_models opencv_core)
# Pretrained Keras MobileNetV2 weights from the TF.js layers format (models/tfjs/).
retrace_test(tfjs_model_test SOURCES tfjs_model_test.cpp LIBS retrace_models nlohmann_json::nlohmann_json)
# The shipped models' outputs before and after the backbone graph, bit for bit (x86-64 only).
retrace_test(shipped_outputs_test SOURCES shipped_outputs_test.cpp LIBS retrace_models opencv_core opencv_imgcodecs)
target_compile_definitions(shipped_outputs_test PRIVATE RETRACE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
if(RETRACE_DNNL_ENABLED)
  retrace_test(onednn_fp32_engine_test SOURCES onednn_fp32_engine_test.cpp LIBS retrace_models)
  # The int8 engine against the int8 reference, also on frames of the forest-small recording.
  retrace_test(onednn_int8_engine_test SOURCES onednn_int8_engine_test.cpp
    LIBS retrace_models opencv_core opencv_imgcodecs FOREST_SMALL)
  # The same parity tests with oneDNN capped below VNNI (its int16 pair-sum kernels), so every
  # machine tests the int8 path of CPUs without VNNI; a cap above the machine's ISA runs its own.
  if(CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64|i.86")
    foreach(isa AVX512_CORE AVX2 SSE41)
      add_test(NAME onednn_int8_engine_test.isa_${isa}
        COMMAND onednn_int8_engine_test --gtest_filter=OnednnInt8EngineTest.*)
      set_tests_properties(onednn_int8_engine_test.isa_${isa} PROPERTIES
        ENVIRONMENT "ONEDNN_MAX_CPU_ISA=${isa};RETRACE_ONEDNN_CAPPED=${isa};RETRACE_BIN=${RETRACE_TEST_BIN}"
        FIXTURES_REQUIRED forest_small)
    endforeach()
  endif()
endif()
# The int8 path (docs/quantization.md): fixed point, quantization, the int8 reference, broken files.
retrace_test(int8_test SOURCES int8_test.cpp LIBS retrace_models opencv_core nlohmann_json::nlohmann_json)
retrace_test(quantize_command_test SOURCES quantize_command_test.cpp
  LIBS retrace_models nlohmann_json::nlohmann_json FOREST_SMALL)
if(RETRACE_ONNX_ENABLED AND TARGET opencv_dnn)
  retrace_test(onnx_model_test SOURCES onnx_model_test.cpp LIBS retrace_models_onnx onnx_proto protobuf::libprotobuf opencv_dnn)
endif()
# ORB-VLAD baseline (models/orb_vlad/), with real images from tests/data/rtabmap_loop_samples.
retrace_test(orb_vlad_test SOURCES orb_vlad_test.cpp LIBS retrace_models opencv_core opencv_imgcodecs opencv_imgproc)
