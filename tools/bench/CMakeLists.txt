# What bench encode and retrace-bench-torch share (timing, the int8 model, the table); torch-free.
add_library(retrace_bench_timing encode_timing.cpp)
target_link_libraries(retrace_bench_timing PUBLIC retrace_models nlohmann_json::nlohmann_json)

# `retrace bench`: benchmark subcommands, each in its own file, grouped by bench_command.cpp.
add_library(retrace_bench bench_command.cpp bench_database.cpp bench_encode.cpp)
target_link_libraries(retrace_bench PRIVATE retrace_bench_timing)
# bench encode: the engines, OpenCV DNN on the ONNX export, and the oneDNN int8 floor.
find_package(OpenMP REQUIRED COMPONENTS CXX)
target_link_libraries(retrace_bench PRIVATE retrace_models OpenMP::OpenMP_CXX)
if(RETRACE_ONNX_ENABLED AND TARGET opencv_dnn)
  target_link_libraries(retrace_bench PRIVATE retrace_models_onnx opencv_dnn)
  target_compile_definitions(retrace_bench PRIVATE RETRACE_ONNX_ENABLED=1)
endif()
if(RETRACE_DNNL_ENABLED)
  target_sources(retrace_bench PRIVATE onednn_int8_floor.cpp)
  target_link_libraries(retrace_bench PRIVATE DNNL::dnnl)
endif()
target_link_libraries(retrace_bench PUBLIC CLI11::CLI11 PRIVATE retrace_pipeline retrace_platform nlohmann_json::nlohmann_json)

# FAISS (Debian libfaiss-dev, a static library needing OpenMP and BLAS) is the peer of the keyframe
# database; without it `bench database` measures the int8 database alone and says so.
retrace_optional_begin(FAISS "FAISS for retrace bench database")
if(RETRACE_LOOK_FOR)
  find_package(OpenMP QUIET COMPONENTS CXX)
  if(OpenMP_CXX_FOUND)
    find_package(faiss QUIET)
  endif()
endif()
retrace_optional_end(FAISS faiss_FOUND "FAISS" "libfaiss-dev" "`retrace bench database` runs without it")
if(RETRACE_FAISS_ENABLED)
  target_link_libraries(retrace_bench PRIVATE faiss OpenMP::OpenMP_CXX)
  target_compile_definitions(retrace_bench PRIVATE RETRACE_HAVE_FAISS=1)
endif()
message(STATUS "retrace: bench database with FAISS: ${RETRACE_FAISS_ENABLED}")

# retrace-bench-torch: the libtorch fp32 peer next to int8-onednn in one process. Built only with
# libtorch (as tools/train, whose TorchNetwork it runs), so `retrace` never links libtorch.
if(RETRACE_TORCH_ENABLED AND RETRACE_DNNL_ENABLED)
  add_executable(retrace-bench-torch torch_bench_main.cpp)
  target_link_libraries(retrace-bench-torch PRIVATE retrace_bench_timing retrace_train_lib CLI11::CLI11
    OpenMP::OpenMP_CXX)
endif()
