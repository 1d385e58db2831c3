#!/usr/bin/env bash
# The Debian package on a clean Debian 12 (docs/deployment.md): builds the `vehicle` preset, makes
# the package (cpack -G DEB), installs it with apt into a fresh bookworm minbase chroot (so its
# dependencies come from the mirror), then runs `retrace --help` and `retrace replay` of a small
# synthetic run there, and purges it. Not part of .ci/run: it takes minutes (a first run also
# bootstraps the chroot, cached under the work folder after that).
#   package-test.sh [amd64|arm64]   the package's architecture (default: this machine's)
# arm64 is cross-built (cmake/toolchains/aarch64-linux-gnu.cmake, the sysroot of cross-arm64.sh) and
# its chroot runs under qemu-user through binfmt_misc (qemu-user-static, binfmt-support); its
# Depends are dpkg-shlibdeps' of an amd64 vehicle build with the same options (RETRACE_PKG_NATIVE_BUILD,
# default build/vehicle-as-arm64), once both binaries are shown to link the same libraries.
#   RETRACE_PKG_BUILD   the vehicle build folder (default build/vehicle; build/arm64-vehicle for arm64)
#   RETRACE_PKG_OUT     work folder: cached debootstrap, the chroot, the run (default out/pkg-test)
#   RETRACE_PKG_MIRROR  Debian mirror (default: the bookworm one in this machine's apt sources)
#   RETRACE_PKG_KEEP    1: keep the chroot after a pass (it is always kept after a failure)
#   RETRACE_TOOLS_BIN   a tools build's retrace, for `retrace synth` outside the chroot (default
#                       build/release/tools/retrace/retrace, built by build.sh when missing)
# Needs root (debootstrap, chroot, mount); installs debootstrap and dpkg-dev when missing.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$PWD
start=$(date +%s)
host_arch=$(dpkg --print-architecture)
arch="${1:-$host_arch}"
case "$arch" in
  "$host_arch") cross=0; default_build=build/vehicle ;;
  arm64) cross=1; default_build=build/arm64-vehicle ;;
  *) echo "package-test: unknown architecture '$arch' (expected $host_arch or arm64)" >&2; exit 2 ;;
esac
build="${RETRACE_PKG_BUILD:-$default_build}"
work="${RETRACE_PKG_OUT:-out/pkg-test}"
step() { echo "package-test: $* ($(($(date +%s) - start)) s)"; }
fail() {
  echo "package-test: FAILED: $*" >&2
  exit 1
}

[ "$(id -u)" = 0 ] || fail "needs root (debootstrap, chroot, mount)"
missing=()
command -v debootstrap >/dev/null || missing+=(debootstrap)
command -v dpkg-shlibdeps >/dev/null || missing+=(dpkg-dev)
if [ "$cross" = 1 ]; then
  [ -x /usr/bin/qemu-aarch64-static ] || missing+=(qemu-user-static)
  command -v update-binfmts >/dev/null || missing+=(binfmt-support)
fi
if [ ${#missing[@]} -gt 0 ]; then
  apt-get install -y --no-install-recommends "${missing[@]}"
fi
mkdir -p "$work"

# --- The vehicle build and the package ---------------------------------------------------------
launcher=()
if command -v ccache >/dev/null; then
  export CCACHE_BASEDIR="$root"
  launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache -DCMAKE_C_COMPILER_LAUNCHER=ccache)
fi
objdump=objdump
run_target=()  # how this machine runs a target binary
if [ "$cross" = 0 ]; then
  step "building the vehicle preset in $build"
  cmake --preset vehicle -B "$build" "${launcher[@]}" >/dev/null
else
  sysroot="${RETRACE_ARM64_SYSROOT:-$root/out/arm64-sysroot}"
  step "building the vehicle preset for arm64 in $build (sysroot $sysroot)"
  RETRACE_ARM64_SYSROOT="$sysroot" bash tools/setup/cross-arm64.sh --sysroot-only
  # The vehicle preset's cache variables (CMakePresets.json) with the cross toolchain, and the
  # options of cross-arm64.sh's build, so ccache serves the objects both builds share.
  cmake -S . -B "$build" -G Ninja -DCMAKE_TOOLCHAIN_FILE="$root/cmake/toolchains/aarch64-linux-gnu.cmake" \
    -DRETRACE_ARM64_SYSROOT="$sysroot" -DCMAKE_BUILD_TYPE=Release -DRETRACE_TOOLS=OFF -DBUILD_TESTING=OFF \
    -DCMAKE_INSTALL_PREFIX=/usr -DRETRACE_WERROR=ON -DRETRACE_WITH_TORCH=OFF -DRETRACE_WITH_ONNX=OFF \
    -DRETRACE_WITH_FAISS=OFF "${launcher[@]}" >/dev/null
  objdump=aarch64-linux-gnu-objdump
  run_target=(qemu-aarch64 -L "$sysroot")
fi
cmake --build "$build" -j "$(nproc)"
bin="$build/tools/retrace/retrace"
needed=$("$objdump" -p "$bin" | awk '/NEEDED/ {print $2}')
if grep -E 'libEGL|libGLES|libtorch' <<<"$needed"; then fail "$bin links EGL/GLES/libtorch"; fi
if "${run_target[@]}" "$bin" --help | grep -Ew '^ +(synth|eval|bench|mine|quantize|train|report)' ; then
  fail "$bin has tools subcommands"
fi

if [ "$cross" = 1 ]; then
  # The package's Depends. dpkg-shlibdeps reads them from the packaging machine's dpkg database,
  # which has no arm64 libraries (the sysroot has no database, and some arm64 library packages, such
  # as gdal-plugins under OpenCV's imgcodecs, cannot be installed beside their amd64 twins). A native
  # vehicle build of the same sources links the same sonames, and Debian names a library's package
  # and versions its symbols alike on every architecture of a release: its dpkg-shlibdeps result is
  # the arm64 package's (RETRACE_DEB_DEPENDS, cmake/RetracePackaging.cmake). The clean arm64 chroot
  # below checks that apt resolves them and that they are all the binary needs.
  native_build="${RETRACE_PKG_NATIVE_BUILD:-build/vehicle-as-arm64}"
  step "the $host_arch vehicle build in $native_build, for the package's Depends"
  # With the libraries the arm64 build leaves out (docs/cross-build.md) left out here too.
  cmake --preset vehicle -B "$native_build" -DRETRACE_WITH_TORCH=OFF -DRETRACE_WITH_ONNX=OFF \
    -DRETRACE_WITH_FAISS=OFF "${launcher[@]}" >/dev/null
  cmake --build "$native_build" -j "$(nproc)"
  native_needed=$(objdump -p "$native_build/tools/retrace/retrace" | awk '/NEEDED/ {print $2}' | sort)
  if [ "$native_needed" != "$(sort <<<"$needed")" ]; then
    diff <(echo "$native_needed") <(sort <<<"$needed") >&2 || true
    fail "the $host_arch and $arch binaries link other libraries (above): their Depends would differ"
  fi
  rm -f "$native_build"/retrace_*.deb
  (cd "$native_build" && cpack -G DEB) >"$work/cpack-$host_arch.log" 2>&1 || { tail -n 30 "$work/cpack-$host_arch.log"; fail "cpack ($host_arch)"; }
  depends=$(dpkg-deb --field "$(ls "$native_build"/retrace_*_"$host_arch".deb)" Depends)
  [ -n "$depends" ] || fail "the $host_arch package has no Depends"
  cmake -S . -B "$build" -DRETRACE_DEB_DEPENDS="$depends" >/dev/null
fi

step "packaging"
deb_arch=$(grep -E '^RETRACE_DEB_ARCHITECTURE:' "$build/CMakeCache.txt" | cut -d= -f2)
[ "$deb_arch" = "$arch" ] || fail "$build packages for $deb_arch, not $arch"
rm -f "$build"/retrace_*.deb
(cd "$build" && cpack -G DEB) >"$work/cpack.log" 2>&1 || { tail -n 30 "$work/cpack.log"; fail "cpack"; }
deb=$(ls "$build"/retrace_*_"$arch".deb)
dpkg-deb --field "$deb" | fold -s -w 100
echo "package-test: $deb: $(du -h "$deb" | cut -f1), $(dpkg-deb --contents "$deb" | grep -vc '/$') files"

# --- A small recorded run, made outside the chroot with the tools build ----------------------------
run="$work/run-forest-small-7"
if [ ! -f "$run/recording.yaml" ]; then
  tools_bin="${RETRACE_TOOLS_BIN:-build/release/tools/retrace/retrace}"
  if [ ! -x "$tools_bin" ]; then
    step "building $tools_bin for retrace synth"
    bash tools/setup/build.sh release retrace
    tools_bin=build/release/tools/retrace/retrace
  fi
  step "making $run (retrace synth --preset forest-small --seed 7 --jpeg)"
  rm -rf "$run" "$run.tmp"
  "$tools_bin" --log-level warn synth --preset forest-small --seed 7 --jpeg --out "$run.tmp"
  mv "$run.tmp" "$run"
fi

# --- A clean Debian 12 --------------------------------------------------------------------------
# The mirror: the first bookworm source of this machine's apt (one-line or deb822 format).
find_mirror() {
  local m
  m=$(awk '$1 == "deb" { for (i = 2; i < NF; i++) if ($i ~ /^(https?|file):/ && $(i + 1) == "bookworm") { print $i; exit } }' \
    /etc/apt/sources.list /etc/apt/sources.list.d/*.list 2>/dev/null | head -n 1)
  if [ -z "$m" ]; then
    m=$(awk 'BEGIN { RS = "" }
      /(^|\n)Types:[^\n]*deb([ \t]|\n|$)/ && /(^|\n)Suites:[^\n]*[ \t]bookworm([ \t]|\n|$)/ && !/(^|\n)Enabled: *no/ {
        if (match($0, /(^|\n)URIs:[ \t]*[^ \t\n]+/)) { s = substr($0, RSTART, RLENGTH); sub(/^\n?URIs:[ \t]*/, "", s); print s; exit }
      }' /etc/apt/sources.list.d/*.sources 2>/dev/null | head -n 1)
  fi
  echo "${m:-http://deb.debian.org/debian}"
}
base="$work/bookworm-minbase"
[ "$cross" = 0 ] || base="$work/bookworm-minbase-$arch"
qemu_interp=/usr/libexec/qemu-binfmt/aarch64-binfmt-P  # binfmt-support's name for qemu-aarch64-static
if [ "$cross" = 1 ]; then
  [ -e /proc/sys/fs/binfmt_misc/status ] || mount -t binfmt_misc binfmt_misc /proc/sys/fs/binfmt_misc ||
    fail "no binfmt_misc: the arm64 chroot cannot run"
  [ -e /proc/sys/fs/binfmt_misc/qemu-aarch64 ] || update-binfmts --enable qemu-aarch64 ||
    fail "cannot register qemu-aarch64 with binfmt_misc"
  [ -e "$qemu_interp" ] || fail "$qemu_interp is missing (qemu-user-static)"
fi
if [ ! -d "$base" ]; then
  mirror="${RETRACE_PKG_MIRROR:-$(find_mirror)}"
  step "debootstrap bookworm minbase ($arch) from $mirror into $base (cached for later runs)"
  rm -rf "$base.tmp"
  if [ "$cross" = 0 ]; then
    debootstrap --variant=minbase bookworm "$base.tmp" "$mirror" >"$work/debootstrap.log" 2>&1 ||
      fail "debootstrap (log: $work/debootstrap.log)"
  else
    # Two stages: unpack here, then configure inside the chroot, its arm64 programs run by the
    # kernel's binfmt_misc handler (the "P" flag: the interpreter's path is looked up in the chroot).
    debootstrap --foreign --arch="$arch" --variant=minbase bookworm "$base.tmp" "$mirror" \
      >"$work/debootstrap-$arch.log" 2>&1 || fail "debootstrap --foreign (log: $work/debootstrap-$arch.log)"
    mkdir -p "$base.tmp$(dirname "$qemu_interp")"
    cp /usr/bin/qemu-aarch64-static "$base.tmp$qemu_interp"
    chroot "$base.tmp" /debootstrap/debootstrap --second-stage >>"$work/debootstrap-$arch.log" 2>&1 ||
      fail "debootstrap --second-stage (log: $work/debootstrap-$arch.log)"
  fi
  mv "$base.tmp" "$base"
fi

chroot_dir="$root/$work/chroot"
unmount() {
  for m in "$chroot_dir/dev" "$chroot_dir/proc"; do
    if mountpoint -q "$m"; then umount -l "$m"; fi
  done
}
trap unmount EXIT
unmount
step "fresh chroot $chroot_dir"
rm -rf "$chroot_dir"
cp -a "$base" "$chroot_dir"
mount -t proc proc "$chroot_dir/proc"
mount --bind /dev "$chroot_dir/dev"
cp /etc/resolv.conf "$chroot_dir/etc/resolv.conf"
# No service starts inside a chroot (the package does not start it anyway).
printf '#!/bin/sh\nexit 101\n' >"$chroot_dir/usr/sbin/policy-rc.d"
chmod 755 "$chroot_dir/usr/sbin/policy-rc.d"
cp "$deb" "$chroot_dir/tmp/"
cp -a "$run" "$chroot_dir/tmp/run"
in_chroot() { chroot "$chroot_dir" env -i PATH=/usr/sbin:/usr/bin:/sbin:/bin HOME=/root LANG=C.UTF-8 "$@"; }

step "apt-get install ./$(basename "$deb") in the chroot"
in_chroot apt-get update -q >/dev/null
in_chroot env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
  "/tmp/$(basename "$deb")" >"$work/apt-install.log" 2>&1 || { tail -n 30 "$work/apt-install.log"; fail "apt-get install"; }
grep -E '^(Setting up retrace|retrace:)' "$work/apt-install.log" || true
echo "package-test: $(grep -cE '^Setting up ' "$work/apt-install.log") packages set up"

step "retrace --help"
in_chroot retrace --help
in_chroot retrace --version
in_chroot getent passwd retrace >/dev/null || fail "no retrace user"
[ -f "$chroot_dir/etc/retrace/vehicle.toml" ] || fail "no /etc/retrace/vehicle.toml"
grep -q '^place = "/usr/share/retrace/models/place-int8.safetensors"' "$chroot_dir/etc/retrace/vehicle.toml" ||
  fail "/etc/retrace/vehicle.toml does not name the installed models"
unit=$(in_chroot sh -c 'ls /lib/systemd/system/retrace.service /usr/lib/systemd/system/retrace.service 2>/dev/null | head -n 1')
[ -n "$unit" ] || fail "no retrace.service"
grep -q '^ExecStart=/usr/bin/retrace run --config /etc/retrace/vehicle.toml$' "$chroot_dir$unit" ||
  fail "$unit: ExecStart"
[ ! -e "$chroot_dir$root" ] || fail "the source tree is in the chroot"
installed_arch=$(in_chroot dpkg-query -W -f='${Architecture}' retrace)
[ "$installed_arch" = "$arch" ] || fail "the installed package is $installed_arch, not $arch"
if [ "$cross" = 1 ]; then
  # The chroot's programs are arm64 (run through qemu): the package did not pull an amd64 retrace.
  in_chroot sh -c 'od -An -tx1 -j18 -N2 /usr/bin/retrace' | grep -q 'b7 00' || fail "/usr/bin/retrace is not an aarch64 program"
fi

step "retrace replay /tmp/run --fast (devices only)"
in_chroot retrace replay /tmp/run --fast | tee "$work/replay-devices.txt"
grep -q '^camera left: ' "$work/replay-devices.txt" || fail "replay (devices)"

step "retrace replay /tmp/run --config /usr/share/retrace/config/replay.toml --fast, as user retrace"
chroot --userspec=retrace:retrace "$chroot_dir" env -i PATH=/usr/bin:/bin HOME=/tmp \
  retrace replay /tmp/run --config /usr/share/retrace/config/replay.toml --fast --events /tmp/run.events.jsonl |
  tee "$work/replay-pipeline.txt"
grep -q '^keyframes: ' "$work/replay-pipeline.txt" || fail "replay (pipeline)"
grep -q '^latency per keyframe:' "$work/replay-pipeline.txt" || fail "replay (pipeline): no latency table"
[ -s "$chroot_dir/tmp/run.events.jsonl" ] || fail "replay (pipeline): no events"

step "apt-get purge retrace"
in_chroot env DEBIAN_FRONTEND=noninteractive apt-get purge -y -q retrace >"$work/apt-purge.log" 2>&1 ||
  { tail -n 30 "$work/apt-purge.log"; fail "apt-get purge"; }
[ ! -e "$chroot_dir/usr/bin/retrace" ] && [ ! -e "$chroot_dir/etc/retrace/vehicle.toml" ] ||
  fail "purge left files behind"

unmount
if [ "${RETRACE_PKG_KEEP:-0}" != 1 ]; then rm -rf "$chroot_dir"; fi  # ~900 MB; kept on failure
step "passed"
