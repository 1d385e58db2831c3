#!/usr/bin/env bash
# Cross-builds Retrace for aarch64 (arm64) Linux and runs its unit tests under qemu-user
# (docs/cross-build.md):
#   cross-arm64.sh [--no-test] [--sysroot-only] [CTEST ARGS...]
# 1. installs the host tools (crossbuild-essential-arm64, qemu-user, mmdebstrap) — refusing any apt
#    plan that would remove a host package;
# 2. makes an arm64 sysroot with the -dev libraries in out/arm64-sysroot (mmdebstrap's extract
#    variant: the packages are unpacked, nothing of them runs, the host's packages are untouched);
# 3. configures build/arm64 with cmake/toolchains/aarch64-linux-gnu.cmake and builds it;
# 4. runs ctest, every test binary under `qemu-aarch64 -L out/arm64-sysroot`.
# Environment: RETRACE_ARM64_SYSROOT (default out/arm64-sysroot), RETRACE_ARM64_BUILD (default
# build/arm64), DEBIAN_MIRROR (default: the first deb.debian.org-style URI in the host's sources).
set -euo pipefail
start=$(date +%s)
cd "$(dirname "$0")/../.."
root=$(pwd)
sysroot="${RETRACE_ARM64_SYSROOT:-$root/out/arm64-sysroot}"
build="${RETRACE_ARM64_BUILD:-$root/build/arm64}"
run_tests=1
sysroot_only=0
while [ $# -gt 0 ]; do
  case "$1" in
    --no-test) run_tests=0; shift ;;
    --sysroot-only) sysroot_only=1; shift ;;
    *) break ;;
  esac
done

elapsed() { local s=$(($(date +%s) - start)); printf '%dm%02ds' $((s / 60)) $((s % 60)); }
trap 'echo "cross-arm64: stopped after $(elapsed)"' ERR

# --- 1. host tools -------------------------------------------------------------------------------
host_packages=(crossbuild-essential-arm64 qemu-user mmdebstrap cmake ninja-build pkg-config)
missing=()
for p in "${host_packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
if [ ${#missing[@]} -gt 0 ]; then
  echo "cross-arm64: installing ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq
  plan=$(apt-get install -s --no-install-recommends "${missing[@]}")
  if grep -q '^Remv' <<<"$plan"; then
    echo "cross-arm64: refusing: installing ${missing[*]} would remove host packages:" >&2
    grep '^Remv' <<<"$plan" >&2
    exit 1
  fi
  $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

# --- 2. the arm64 sysroot ------------------------------------------------------------------------
# tools/setup/install-deps.sh's libraries, less libtorch (training is not part of the vehicle build),
# ONNX/protobuf (its code generator would have to match the host's protoc), FAISS (the peer of
# `retrace bench database` only) and Ceres (`retrace eval drift` only; found if present).
sysroot_packages=(
  libc6-dev libstdc++-12-dev libgomp1
  libeigen3-dev libspdlog-dev libfmt-dev libtomlplusplus-dev libcli11-dev libyaml-cpp-dev
  nlohmann-json3-dev libsqlite3-dev libopencv-dev
  libegl-dev libgles-dev libgl1-mesa-dri libegl1-mesa
  libturbojpeg0-dev libaravis-dev libusb-1.0-0-dev libcamera-dev libsystemd-dev
  libdnnl-dev
  libgtest-dev libgmock-dev libbenchmark-dev
)
stamp="$sysroot/.retrace-sysroot"
want=$(printf '%s\n' "${sysroot_packages[@]}" | sort | sha1sum | cut -c1-12)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  mirror="${DEBIAN_MIRROR:-}"
  if [ -z "$mirror" ]; then
    mirror=$(grep -rhoE '(URIs:|deb) +https?://[^ ]+/debian/?( |$)' /etc/apt/sources.list /etc/apt/sources.list.d/ \
      2>/dev/null | awk '{print $2}' | head -n1)
  fi
  mirror="${mirror:-http://deb.debian.org/debian}"
  mirror="${mirror%/}"
  echo "cross-arm64: making the arm64 sysroot in $sysroot from $mirror"
  rm -rf "$sysroot"
  mkdir -p "$(dirname "$sysroot")"
  include=$(IFS=,; echo "${sysroot_packages[*]}")
  $SUDO mmdebstrap --quiet --variant=extract --arch=arm64 --include="$include" \
    --aptopt='APT::Install-Recommends "false"' bookworm "$sysroot" \
    "deb $mirror bookworm main" "deb $mirror bookworm-updates main" \
    "deb ${mirror}-security bookworm-security main"
  # Bookworm's -dev symlinks are absolute (libz.so -> /lib/aarch64-linux-gnu/libz.so.1): make each
  # one under lib/ and usr/ relative, so it names the sysroot's file and not the host's.
  find "$sysroot/lib" "$sysroot/usr" -type l -lname '/*' -print0 | while IFS= read -r -d '' link; do
    target=$(readlink "$link")
    ln -sfn "$(realpath -m --relative-to="$(dirname "$link")" "$sysroot$target")" "$link"
  done
  echo "$want" > "$stamp"
fi
# Alternatives: Debian links libblas.so.3 / liblapack.so.3 to an implementation with
# update-alternatives in maintainer scripts, which the extract variant never runs; link the
# reference BLAS/LAPACK that OpenCV's dependencies pulled in (idempotent).
multiarch_lib="$sysroot/usr/lib/aarch64-linux-gnu"
for impl in blas lapack; do
  for so in "$multiarch_lib/$impl"/lib*.so.3; do
    [ -e "$so" ] || continue
    [ -e "$multiarch_lib/$(basename "$so")" ] || ln -s "$impl/$(basename "$so")" "$multiarch_lib/$(basename "$so")"
  done
done
[ "$sysroot_only" -eq 0 ] || { echo "cross-arm64: sysroot ready after $(elapsed)"; exit 0; }

# --- 3. configure and build ----------------------------------------------------------------------
launcher=()
if command -v ccache >/dev/null; then
  export CCACHE_BASEDIR="$root"  # as build.sh: another clone hits the same cache
  launcher=(-DCMAKE_C_COMPILER_LAUNCHER=ccache -DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
fi
cmake -S . -B "$build" -G Ninja \
  -DCMAKE_TOOLCHAIN_FILE="$root/cmake/toolchains/aarch64-linux-gnu.cmake" \
  -DRETRACE_ARM64_SYSROOT="$sysroot" \
  -DCMAKE_BUILD_TYPE=Release -DRETRACE_WERROR=ON \
  -DRETRACE_WITH_TORCH=OFF -DRETRACE_WITH_ONNX=OFF -DRETRACE_WITH_FAISS=OFF \
  "${launcher[@]}"
cmake --build "$build" -j "$(nproc)"
echo "cross-arm64: built after $(elapsed)"

# --- 4. tests under qemu -------------------------------------------------------------------------
if [ "$run_tests" -eq 1 ]; then
  # libgomp spin-waits by default; with tests side by side (and emulated) that starves the others.
  export OMP_WAIT_POLICY=passive
  # The oneDNN ISA caps (AVX512_CORE, AVX2, SSE41) are x86 ISAs: nothing to cap on aarch64.
  # Three driver tests need what qemu-user does not emulate: pseudo-terminals (posix_openpt fails,
  # the slcan fake adapter is a pty), SO_TIMESTAMP control messages (the SocketCan test's kernel
  # timestamps) and Aravis' packet socket (its memory-mapped AF_PACKET ring receives nothing under
  # qemu; the same stream through a UDP socket, packet_socket = false, runs). They run natively on
  # an arm64 board.
  exclude='\.isa_(AVX512_CORE|AVX2|SSE41)$|^vehicle_can_test\.SlcanBus\.|^vehicle_can_test\.SocketCan\.DeliversFramesWithKernelTimestampsOnThePipelineClock$|^vehicle_aravis_test\.AravisGigE\.StreamsFromTheFakeGvCameraOnLoopback$'
  # qemu runs every instruction in software, 5-30x slower than the host: scale the time-outs. The
  # replay_truth tests render their worlds with the emulated llvmpipe and ran past 1500 s on 2 cores.
  ctest --test-dir "$build" -j "$(nproc)" --output-on-failure --timeout 3600 -E "$exclude" "$@"
fi
echo "cross-arm64: done in $(elapsed)"
