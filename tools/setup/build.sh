#!/usr/bin/env bash
# Configures and builds one CMake preset (default: release), optionally only some targets:
#   build.sh [PRESET] [TARGET...]
# Used by demo.sh (the programs only) and test.sh (everything).
#
# With ccache installed every compile goes through it. CCACHE_BASEDIR is the checkout, so ccache
# hashes paths below it relative to it: another clone on the same machine (a CI checkout in a
# fresh folder) hits the same cache and rebuilds in minutes instead of the full build's 15-25.
set -euo pipefail
preset="${1:-release}"
shift || true
cd "$(dirname "$0")/../.."
launcher=()
if command -v ccache >/dev/null 2>&1; then
  export CCACHE_BASEDIR="$PWD"
  launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache -DCMAKE_C_COMPILER_LAUNCHER=ccache)
fi
cmake --preset "$preset" "${launcher[@]}" >/dev/null
if [ $# -gt 0 ]; then
  cmake --build --preset "$preset" -j "$(nproc)" --target "$@"
else
  cmake --build --preset "$preset" -j "$(nproc)"
fi
if command -v ccache >/dev/null 2>&1; then
  ccache --show-stats 2>/dev/null | grep -iE "hits|misses|cache size" | sed 's/^/build: ccache: /' || true
fi
