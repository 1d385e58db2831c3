cmake_minimum_required(VERSION 3.25)
project(retrace VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(RETRACE_WERROR "Treat compiler warnings as errors" OFF)
# ON: every subcommand (synth, mine, eval, quantize, bench, train). OFF: the vehicle build, `retrace`
# with the on-vehicle subcommands only (run, record, replay, model), no EGL/GLES, no tool libraries.
option(RETRACE_TOOLS "Build the development tools (synth, eval, bench, ...) into retrace" ON)
set(RETRACE_FUZZ AUTO CACHE STRING "Build libFuzzer targets: AUTO (when the compiler is clang), ON or OFF")
set(RETRACE_SANITIZE "" CACHE STRING "Sanitizers to build with: '', 'address,undefined' or 'thread'")

include(cmake/RetraceOptions.cmake)
# The install layout (bin/, share/retrace/, share/doc/retrace/); tools/retrace reads it to find its data.
include(GNUInstallDirs)

find_package(Threads REQUIRED)
find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(spdlog REQUIRED)
find_package(fmt REQUIRED)
find_package(tomlplusplus REQUIRED)
find_package(CLI11 REQUIRED)
find_package(yaml-cpp REQUIRED)
find_package(nlohmann_json 3.10 REQUIRED)
# The map store (pipeline/map_store.cpp) and its tests use SQLite's C API.
find_package(SQLite3 REQUIRED)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs features2d calib3d)
find_package(PkgConfig REQUIRED)
if(RETRACE_TOOLS)
  # The synthetic renderer (tools/synth) only.
  pkg_check_modules(EGL REQUIRED IMPORTED_TARGET egl)
  pkg_check_modules(GLES REQUIRED IMPORTED_TARGET glesv2)
endif()

# Optional libraries: RETRACE_WITH_<LIB> = AUTO (use if found), ON (fail if missing) or OFF.
list(APPEND CMAKE_MODULE_PATH ${PROJECT_SOURCE_DIR}/cmake)
include(RetraceOptional)
if(RETRACE_TOOLS)
  retrace_optional_begin(TORCH "libtorch for the training tool retrace-train")
  if(RETRACE_LOOK_FOR)
    find_package(Torch QUIET)
  endif()
  retrace_optional_end(TORCH Torch_FOUND "libtorch" "libtorch-dev" "retrace-train is left out")
else()
  set(RETRACE_TORCH_ENABLED OFF)  # retrace-train is a tool
endif()

# oneDNN (libdnnl-dev) for the fast inference engines in models/onednn/ and the bench floor.
retrace_optional_begin(DNNL "oneDNN for the fast inference engines")
if(RETRACE_LOOK_FOR)
  # Found by hand: Debian's dnnl-config.cmake insists on the OpenCL headers (its GPU runtime),
  # which the CPU engines never include.
  find_path(RETRACE_DNNL_INCLUDE oneapi/dnnl/dnnl.hpp)
  find_library(RETRACE_DNNL_LIBRARY dnnl)
  if(RETRACE_DNNL_INCLUDE AND RETRACE_DNNL_LIBRARY)
    set(RETRACE_DNNL_FOUND TRUE)
    add_library(DNNL::dnnl UNKNOWN IMPORTED)
    set_target_properties(DNNL::dnnl PROPERTIES IMPORTED_LOCATION ${RETRACE_DNNL_LIBRARY}
      INTERFACE_INCLUDE_DIRECTORIES ${RETRACE_DNNL_INCLUDE})
  endif()
endif()
retrace_optional_end(DNNL RETRACE_DNNL_FOUND "oneDNN" "libdnnl-dev" "the onednn engines are left out")

# ONNX (libonnx-dev + protobuf) for `retrace model export-onnx / import-onnx` (models/onnx/).
retrace_optional_begin(ONNX "ONNX export/import")
if(RETRACE_LOOK_FOR)
  find_package(ONNX QUIET)
  find_package(Protobuf QUIET)
  if(ONNX_FOUND AND Protobuf_FOUND)
    set(RETRACE_ONNX_FOUND TRUE)
  endif()
endif()
retrace_optional_end(ONNX RETRACE_ONNX_FOUND "ONNX/protobuf" "libonnx-dev libprotobuf-dev"
  "ONNX export/import is left out")

# Include paths start at the repo root: #include "drivers/camera/camera.h".
include_directories(${PROJECT_SOURCE_DIR})

add_subdirectory(platform)
add_subdirectory(drivers)
add_subdirectory(models)
add_subdirectory(pipeline)
add_subdirectory(tools)
# Fuzz targets live under tests/ but must build when the fuzz preset turns BUILD_TESTING off.
add_subdirectory(tests/fuzz)

include(CTest)
if(BUILD_TESTING AND NOT RETRACE_TOOLS)
  message(FATAL_ERROR "The tests need the tools build (they make their recordings with `retrace synth`): "
    "configure with -DRETRACE_TOOLS=ON, or -DBUILD_TESTING=OFF for the vehicle build (the `vehicle` preset)")
endif()
if(BUILD_TESTING)
  find_package(GTest REQUIRED)
  include(GoogleTest)
  add_subdirectory(tests)
endif()

# install() rules (bin/, share/retrace, the systemd unit, docs) and the Debian package (cpack -G DEB).
include(RetraceInstall)
include(RetracePackaging)

message(STATUS "retrace: build type ${CMAKE_BUILD_TYPE}, tools=${RETRACE_TOOLS}, werror=${RETRACE_WERROR}, sanitize='${RETRACE_SANITIZE}', fuzz=${RETRACE_FUZZ_ENABLED}, torch=${RETRACE_TORCH_ENABLED}, dnnl=${RETRACE_DNNL_ENABLED}, onnx=${RETRACE_ONNX_ENABLED}")
