#!/usr/bin/env bash
# Installs every Debian 12 package Retrace needs to build, test and run its demo.
# Idempotent: packages already present are skipped, and `apt-get update` runs at most once.
set -euo pipefail

packages=(
  # toolchain
  build-essential cmake ninja-build pkg-config git clang libclang-rt-14-dev
  # compiler cache: tools/setup/build.sh uses it when installed, so a second clone rebuilds in minutes
  ccache
  # platform
  libeigen3-dev libspdlog-dev libfmt-dev libtomlplusplus-dev libcli11-dev libyaml-cpp-dev
  nlohmann-json3-dev
  # the map store (pipeline/map_store.cpp)
  libsqlite3-dev
  # images
  libopencv-dev
  # headless rendering for the synthetic world (EGL surfaceless + GLES 3 on Mesa)
  libegl-dev libgles-dev libgl1-mesa-dri libegl1-mesa
  # training (libtorch, the tools only) with a fast BLAS, plots
  libtorch-dev libopenblas0-openmp python3-matplotlib
  # drift evaluation's pose graph (`retrace eval drift`; optional in CMake)
  libceres-dev
  # live camera drivers (optional in CMake): MJPEG decoding, GigE/USB3 Vision, CSI cameras; aravis-tools
  # provides arv-fake-gv-camera-0.8 for the GigE Vision test
  libturbojpeg0-dev libaravis-dev libusb-1.0-0-dev aravis-tools libcamera-dev
  # `retrace run` as a systemd service: sd_notify readiness and watchdog (optional in CMake)
  libsystemd-dev
  # fast inference engines (oneDNN, OpenMP) and ONNX export/import (optional in CMake)
  libdnnl-dev libonnx-dev libprotobuf-dev protobuf-compiler
  # tests and benchmarks; faketime steps the wall clock under `retrace run` (a clock-step fault test)
  libgtest-dev libgmock-dev libbenchmark-dev faketime
  # the peer of `retrace bench database` (optional in CMake)
  libfaiss-dev
)

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "install-deps: all ${#packages[@]} packages present"
  exit 0
fi

SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
echo "install-deps: installing ${#missing[@]} packages: ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
