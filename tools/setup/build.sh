#!/usr/bin/env bash
# Configures and builds one CMake preset (default: release), optionally only some targets:
#   build.sh [PRESET] [TARGET...]
# Used by demo.sh (the programs only) and test.sh (everything).
set -euo pipefail
preset="${1:-release}"
shift || true
cd "$(dirname "$0")/../.."
cmake --preset "$preset" >/dev/null
if [ $# -gt 0 ]; then
  cmake --build --preset "$preset" -j "$(nproc)" --target "$@"
else
  cmake --build --preset "$preset" -j "$(nproc)"
fi
