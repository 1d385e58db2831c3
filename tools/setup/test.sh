#!/usr/bin/env bash
# Quick start, command 2 (and what CI runs): installs what Retrace needs, builds with warnings as
# errors, and runs every test through CTest.
set -euo pipefail
cd "$(dirname "$0")/../.."
bash tools/setup/install-deps.sh
bash tools/setup/build.sh ci
ctest --preset ci -j "$(nproc)"
