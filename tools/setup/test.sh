#!/usr/bin/env bash
# Quick start, command 2 (and what CI runs): installs what Retrace needs, builds with warnings as
# errors, and runs every test through CTest. Ends with the ten slowest tests and the wall time.
set -euo pipefail
cd "$(dirname "$0")/../.."
start=$SECONDS
bash tools/setup/install-deps.sh
bash tools/setup/build.sh ci
built=$SECONDS
# libgomp spin-waits by default; with tests running side by side that starves the other test.
export OMP_WAIT_POLICY=passive
junit="$PWD/build/ci/Testing/junit.xml"
rc=0
ctest --preset ci -j "$(nproc)" --output-junit "$junit" || rc=$?
# The slowest tests, from CTest's JUnit report (one <testcase> per test, time in seconds).
if [ -f "$junit" ]; then
  echo "slowest tests:"
  python3 - "$junit" <<'PY' || true
import sys
import xml.etree.ElementTree as ET

cases = [(float(c.get("time", 0)), c.get("name", "?"), c.get("status", ""))
         for c in ET.parse(sys.argv[1]).getroot().iter("testcase")]
for seconds, name, status in sorted(cases, reverse=True)[:10]:
    print(f"  {seconds:8.1f} s  {name}" + (f"  ({status})" if status not in ("", "run") else ""))
PY
fi
total=$((SECONDS - start))
tests=$((SECONDS - built))
printf 'CI time: %dm%02ds (install and build %dm%02ds, tests %dm%02ds)\n' \
  $((total / 60)) $((total % 60)) $(((built - start) / 60)) $(((built - start) % 60)) $((tests / 60)) $((tests % 60))
exit "$rc"
