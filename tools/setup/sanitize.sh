#!/usr/bin/env bash
# The test suite under sanitizers, as CI runs it after the main test run (issue 33;
# docs/reliability.md#sanitizers):
#   sanitize.sh [asan|tsan|all]     (default: all)
# asan: AddressSanitizer + UndefinedBehaviorSanitizer, leak detection on, over the in-process test
#       binaries of platform, drivers, models and pipeline (ASAN_TESTS below).
# tsan: ThreadSanitizer over the threaded ones: the pipeline's stages and queues, the side thread,
#       the realtime threads, replayed devices on threads (TSAN_TESTS below).
# The tests that start `retrace` themselves start the ci build's, and the forest-small recording is
# the ci build's (test.sh makes both). The first finding stops its binary, and the script fails.
# Leaves the tools (synth, train, eval) out: they are large to build twice more and their threads
# are the pipeline's (run by pipeline_run_test).
set -euo pipefail
cd "$(dirname "$0")/../.."
which="${1:-all}"
root="$PWD"
ci_bin="$root/build/ci/tools/retrace/retrace"
forest="$root/build/ci/testdata/forest-small-7"
if [ ! -x "$ci_bin" ] || [ ! -f "$forest/recording.yaml" ]; then
  echo "sanitize: needs the ci build's retrace and forest-small (run tools/setup/test.sh first)" >&2
  exit 2
fi

ASAN_TESTS=(platform_test telemetry_test drivers_test undistortion_test vehicle_can_test vehicle_devices_test
            vehicle_camera_test models_test int8_test onednn_int8_engine_test pipeline_test map_store_test
            pipeline_faults_test pipeline_run_test)
TSAN_TESTS=(platform_test drivers_test vehicle_can_test pipeline_test pipeline_faults_test pipeline_run_test)
# Under TSan (5-15x slower) the single-threaded geometry and the stepped runs are left out: they run
# under ASan and in the main test run, and they have no second thread for TSan to watch. What stays
# is every test with threads: the stages, the side thread, the queues, the threaded runs.
declare -A TSAN_FILTER=(
  [pipeline_test]="-StructureCheck.*:GroundCheck.*"
  [pipeline_run_test]="-PipelineRun.SteppedRun*:PipelineRun.TheMapKeepsEachKeyframesGeometry*"
)

export RETRACE_BIN="$ci_bin" RETRACE_FOREST_SMALL="$forest"
# libgomp spin-waits by default; two sanitized binaries side by side would starve each other.
export OMP_WAIT_POLICY=passive
export ASAN_OPTIONS="detect_leaks=1:halt_on_error=1:abort_on_error=0:detect_stack_use_after_return=1"
export UBSAN_OPTIONS="halt_on_error=1:print_stacktrace=1"
export TSAN_OPTIONS="halt_on_error=1:second_deadlock_stack=1:suppressions=$root/tools/setup/sanitizers/tsan.supp"
# Under TSan the tests run OpenCV on its calling thread, as the pipeline does (tests/support:
# opencv_serial.cpp says why).

# Runs one preset's binaries, `jobs` at a time; prints each one's time and result.
run_preset() {
  local preset="$1" jobs="$2"
  shift 2
  local tests=("$@") targets=() binaries=()
  for t in "${tests[@]}"; do
    # A test binary exists only where its optional dependency was found (oneDNN, Aravis, ...).
    if grep -q "^build ${t}:\|/${t}:" "build/ci/build.ninja" 2>/dev/null || [ -x "$(find build/ci/tests -name "$t" -type f | head -1)" ]; then
      targets+=("$t")
    fi
  done
  echo "sanitize: $preset: building ${targets[*]}"
  bash tools/setup/build.sh "$preset" "${targets[@]}" | tail -3
  local logs="build/$preset/sanitize-logs"
  rm -rf "$logs" && mkdir -p "$logs"
  for t in "${targets[@]}"; do
    local filter="*"
    [ "$preset" = tsan ] && filter="${TSAN_FILTER[$t]:-*}"
    binaries+=("$(find "build/$preset/tests" -name "$t" -type f -perm -u+x | head -1) $filter")
  done
  printf '%s\n' "${binaries[@]}" | xargs -P "$jobs" -L 1 bash -c '
    b="$0"; filter="$1"; name=$(basename "$b"); start=$SECONDS
    if "$b" --gtest_filter="$filter" > "'"$logs"'/$name.log" 2>&1; then r=ok; else r="FAILED ($?)"; fi
    printf "sanitize: %-28s %5ds  %s%s\n" "$name" $((SECONDS - start)) "$r" "$([ "$filter" = "*" ] || echo "  (filter $filter)")"'
  local failed=0
  for log in "$logs"/*.log; do
    if grep -qE "ERROR: (AddressSanitizer|LeakSanitizer)|runtime error:|WARNING: ThreadSanitizer|\[  FAILED  \]" "$log"; then
      echo "sanitize: $preset: findings or failures in $log:"
      grep -E -m 20 -A 12 "ERROR: (AddressSanitizer|LeakSanitizer)|runtime error:|WARNING: ThreadSanitizer|\[  FAILED  \]" "$log" | head -60
      failed=1
    fi
  done
  return "$failed"
}

rc=0
start=$SECONDS
if [ "$which" = asan ] || [ "$which" = all ]; then run_preset asan "$(nproc)" "${ASAN_TESTS[@]}" || rc=1; fi
if [ "$which" = tsan ] || [ "$which" = all ]; then run_preset tsan 1 "${TSAN_TESTS[@]}" || rc=1; fi
echo "sanitize: $which: $([ $rc -eq 0 ] && echo "0 findings" || echo "FINDINGS"), $(((SECONDS - start) / 60))m$(((SECONDS - start) % 60))s"
exit "$rc"
