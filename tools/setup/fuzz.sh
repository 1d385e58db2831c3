#!/usr/bin/env bash
# Builds the libFuzzer targets of tests/fuzz/ (the `fuzz` CMake preset, clang, build/fuzz) and runs
# each on a copy of its seed corpus, one after another, printing per target the executions, exec/s,
# libFuzzer's final coverage (cov: edges, ft: features), the corpus it ended with and whether
# it crashed. Exits non-zero when any target crashed (or leaked, timed out, ran out of memory).
# docs/fuzzing.md describes the targets and holds the results of the long runs.
#
#   tools/setup/fuzz.sh                      # every target for 20 s (the short run, for CI)
#   tools/setup/fuzz.sh --time 60 fuzz_dbc   # one target for 60 s
#   tools/setup/fuzz.sh --runs 10000000      # every target for 10 million executions
#   tools/setup/fuzz.sh --runs 10000000 --cap 2400   # ... but at most 40 minutes each
#   tools/setup/fuzz.sh --no-build --list    # the targets this build has
#
# Options: --time S (libFuzzer's -max_total_time), --runs N (-runs), --cap S (with --runs: stop a
# target after S seconds even short of N; the table shows how far it got), --jobs J (build parallelism,
# default 1), --logs DIR (default build/fuzz/logs), --no-build, --list; the remaining arguments name
# targets (default: all).
#
# Each target's scratch corpus is build/fuzz/fuzz-corpus/<target>/, copied afresh from
# tests/fuzz/corpus/<target minus "fuzz_">/ on every run, so what libFuzzer adds never lands in git;
# a crashing input is written to build/fuzz/fuzz-artifacts/<target>/ and the full log to
# build/fuzz/logs/<target>.log. Builds and fuzzers run under `nice -n 19`.
#
# Packages on a fresh Debian 12 besides the project's own build dependencies (README.md): clang 14
# and its runtime libraries, where libFuzzer, ASan and UBSan live. libclang-rt-14-dev is only a
# Recommends of clang-14, so an install without recommends must name it:
#   apt-get install clang libclang-rt-14-dev cmake ninja-build
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
build="$root/build/fuzz"
mode=time
amount=20
jobs=1
do_build=1
cap=0
logs="$build/logs"
list_only=0
targets=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --time) mode=time; amount="$2"; shift 2 ;;
    --runs) mode=runs; amount="$2"; shift 2 ;;
    --cap) cap="$2"; shift 2 ;;
    --jobs) jobs="$2"; shift 2 ;;
    --logs) logs="$2"; shift 2 ;;
    --no-build) do_build=0; shift ;;
    --list) list_only=1; shift ;;
    -h|--help) sed -n '2,27p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    -*) echo "fuzz.sh: unknown option $1" >&2; exit 2 ;;
    *) targets+=("$1"); shift ;;
  esac
done

for tool in clang clang++ cmake; do
  command -v "$tool" >/dev/null || { echo "fuzz.sh: $tool not found (apt-get install clang libclang-rt-14-dev cmake ninja-build)" >&2; exit 2; }
done

cd "$root"
if [[ ! -f "$build/CMakeCache.txt" ]]; then
  nice -n 19 cmake --preset fuzz >/dev/null
fi
# The targets this configuration defines (fuzz_onnx only with the ONNX option on).
mapfile -t available < <(cmake --build "$build" --target help | sed -n 's/^\(fuzz_[a-z0-9_]*\): .*/\1/p' | sort -u)
if [[ ${#available[@]} -eq 0 ]]; then
  echo "fuzz.sh: $build defines no fuzz targets (is the compiler clang? configure with --preset fuzz)" >&2
  exit 2
fi
if [[ ${#targets[@]} -eq 0 ]]; then targets=("${available[@]}"); fi
for t in "${targets[@]}"; do
  [[ " ${available[*]} " == *" $t "* ]] || { echo "fuzz.sh: no target $t (have: ${available[*]})" >&2; exit 2; }
done
if [[ $list_only -eq 1 ]]; then printf '%s\n' "${targets[@]}"; exit 0; fi

if [[ $do_build -eq 1 ]]; then
  nice -n 19 cmake --build "$build" -j "$jobs" --target "${targets[@]}"
fi

mkdir -p "$logs"
# UBSan only prints by default and libFuzzer would go on; halting makes undefined behaviour a crash
# with a saved input like any other. ASan's leak check stays on (libFuzzer reports leaks).
export UBSAN_OPTIONS="halt_on_error=1:print_stacktrace=1${UBSAN_OPTIONS:+:$UBSAN_OPTIONS}"
failed=()
printf '%-22s %12s %9s %8s %8s %8s %10s  %s\n' target executions exec/s wall_s cov ft corpus result
for t in "${targets[@]}"; do
  seeds="$root/tests/fuzz/corpus/${t#fuzz_}"
  corpus="$build/fuzz-corpus/$t"
  artifacts="$build/fuzz-artifacts/$t"
  log="$logs/$t.log"
  rm -rf "$corpus" "$artifacts"
  mkdir -p "$corpus" "$artifacts"
  if [[ -d "$seeds" ]]; then cp -r "$seeds"/. "$corpus"/; fi
  if [[ $mode == time ]]; then limit=(-max_total_time="$amount"); else limit=(-runs="$amount"); fi
  if [[ $mode == runs && $cap -gt 0 ]]; then limit+=(-max_total_time="$cap"); fi
  start=$(date +%s)
  rc=0
  # -timeout: an input that takes 10 s is a hang; -rss_limit_mb: libFuzzer's default, said aloud.
  nice -n 19 "$build/tests/fuzz/$t" "${limit[@]}" -timeout=10 -rss_limit_mb=2048 -print_final_stats=1 \
    -artifact_prefix="$artifacts/" "$corpus" >"$log" 2>&1 || rc=$?
  wall=$(( $(date +%s) - start ))
  runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  speed=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -1)
  # The last status line libFuzzer printed ("#N  DONE  cov: C ft: F corp: ...").
  status=$(grep -E '^#[0-9]+' "$log" | grep ' cov: ' | tail -1 || true)
  cov=$(sed -n 's/.* cov: \([0-9]*\).*/\1/p' <<<"$status")
  ft=$(sed -n 's/.* ft: \([0-9]*\).*/\1/p' <<<"$status")
  # libFuzzer's corpus at the end ("corp: N/SIZE"); the folder also keeps inputs it has since
  # replaced with smaller ones.
  files=$(sed -n 's/.* corp: \([0-9]*\/[0-9A-Za-z]*\).*/\1/p' <<<"$status")
  found=$(find "$artifacts" -type f | wc -l)
  result=ok
  if [[ $rc -ne 0 || $found -gt 0 ]]; then
    result="CRASH (exit $rc): $(find "$artifacts" -type f | head -1) — see $log"
    failed+=("$t")
  fi
  printf '%-22s %12s %9s %8s %8s %8s %10s  %s\n' "$t" "${runs:-?}" "${speed:-?}" "$wall" "${cov:-?}" "${ft:-?}" \
    "$files" "$result"
done

if [[ ${#failed[@]} -gt 0 ]]; then
  echo "fuzz.sh: ${#failed[@]} target(s) crashed: ${failed[*]}" >&2
  exit 1
fi
