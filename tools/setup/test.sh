#!/usr/bin/env bash
# Quick start, command 2 (and what CI runs): installs what Retrace needs, builds with warnings as
# errors, and runs every test through CTest.
set -euo pipefail
cd "$(dirname "$0")/../.."
bash tools/setup/install-deps.sh
bash tools/setup/build.sh ci
# libgomp spin-waits by default; with tests running side by side that starves the other test.
export OMP_WAIT_POLICY=passive
ctest --preset ci -j "$(nproc)"
