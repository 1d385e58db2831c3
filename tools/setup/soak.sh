#!/usr/bin/env bash
# Soak: `retrace run` on replayed devices (config/aravis-fake.toml: Aravis' fake camera, a looped
# CAN log) for a long time with faults injected at random, sampling its resident memory and the
# capture-to-event latency (issue 33; docs/reliability.md#soak):
#   soak.sh [MINUTES=60] [OUT=out/soak]
# Faults, one every 20-90 s at random (seeded): the wall clock stepped back or forward by up to an
# hour (libfaketime, file times left alone; the fake camera stamps frames with it, as a camera on
# PTP time does), the process stopped for 1-4 s (SIGSTOP/SIGCONT: a host that stalls it), and the
# place or pose model file rewritten in place or renamed over. Writes OUT/samples.csv (a row every 10 s) and prints the
# first and last ten minutes side by side: RSS and keyframe latency p50/p99 should be flat.
# RETRACE_BIN: the retrace to run (default: build/release, built first).
set -euo pipefail
cd "$(dirname "$0")/../.."
minutes="${1:-60}"
out="${2:-out/soak}"
source tools/setup/retrace-bin.sh
faketime=""
for f in /usr/lib/*/faketime/libfaketimeMT.so.1; do [ -f "$f" ] && faketime="$f"; done
[ -n "$faketime" ] || { echo "soak: needs libfaketime (Debian: faketime)" >&2; exit 2; }
rm -rf "$out" && mkdir -p "$out"
out=$(cd "$out" && pwd)
cp models/shipped/place-int8.safetensors models/shipped/pose-int8.safetensors "$out/"
sed -e "s|\.\./models/shipped/|$out/|" -e "s|\"aravis-fake-can.log\"|\"$PWD/config/aravis-fake-can.log\"|" \
  config/aravis-fake.toml > "$out/run.toml"
echo "+0" > "$out/clock"
LD_PRELOAD="$faketime" FAKETIME_TIMESTAMP_FILE="$out/clock" FAKETIME_NO_CACHE=1 FAKETIME_DONT_FAKE_MONOTONIC=1 NO_FAKE_STAT=1 \
  "$bin" run --config "$out/run.toml" --events "$out/events.jsonl" > "$out/run.log" 2>&1 &
pid=$!
trap 'kill -CONT $pid 2>/dev/null; kill -INT $pid 2>/dev/null || true' EXIT
echo "soak: retrace run pid $pid for $minutes min, faults logged to $out/faults.log"
python3 - "$pid" "$minutes" "$out" <<'PY'
import json, os, random, shutil, signal, sys, time
pid, minutes, out = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
rng = random.Random(33)
start = time.monotonic()
end = start + minutes * 60
next_fault = start + rng.uniform(20, 90)
next_sample = start + 10
offset = 0
faults = open(os.path.join(out, "faults.log"), "w")
samples = open(os.path.join(out, "samples.csv"), "w")
samples.write("t_s,rss_mib,keyframes,faults\n")
n_faults = 0
def rss_mib():
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
def keyframes():
    try:
        with open(os.path.join(out, "events.jsonl")) as f:
            return sum(1 for line in f if '"type":"keyframe"' in line)
    except FileNotFoundError:
        return 0
while time.monotonic() < end:
    try:
        state = next(l for l in open(f"/proc/{pid}/status") if l.startswith("State:")).split()[1]
    except FileNotFoundError:
        state = "gone"
    if state in ("Z", "gone"):
        sys.exit(f"soak: retrace run exited early (see {out}/run.log)")
    now = time.monotonic()
    if now >= next_fault:
        kind = rng.choice(["clock", "clock", "stall", "model"])
        if kind == "clock":
            offset += rng.choice([-1, 1]) * rng.randint(2, 3600)
            open(os.path.join(out, "clock"), "w").write(f"{offset:+d}\n")
            what = f"wall clock offset now {offset:+d} s"
        elif kind == "stall":
            stall = rng.uniform(1, 4)
            os.kill(pid, signal.SIGSTOP); time.sleep(stall); os.kill(pid, signal.SIGCONT)
            what = f"stopped for {stall:.1f} s"
        else:
            model = os.path.join(out, rng.choice(["place-int8.safetensors", "pose-int8.safetensors"]))
            if rng.random() < 0.5:
                shutil.copyfile(model, model + ".new"); os.replace(model + ".new", model); what = f"{model} renamed over"
            else:
                data = open(model, "rb").read(); open(model, "wb").write(data); what = f"{model} rewritten in place"
        n_faults += 1
        faults.write(f"{now - start:8.1f} s  {what}\n"); faults.flush()
        next_fault = now + rng.uniform(20, 90)
    if now >= next_sample:
        samples.write(f"{now - start:.0f},{rss_mib():.1f},{keyframes()},{n_faults}\n"); samples.flush()
        next_sample += 10
    time.sleep(0.2)
PY
kill -INT "$pid"
wait "$pid" || true
trap - EXIT
python3 - "$out" "$minutes" <<'PY'
import json, os, sys
out, minutes = sys.argv[1], float(sys.argv[2])
rows = [line.strip().split(",") for line in open(os.path.join(out, "samples.csv"))][1:]
samples = [(float(t), float(r)) for t, r, _, _ in rows]
window = min(600.0, minutes * 60 / 3)
first = [r for t, r in samples if t <= window]
last = [r for t, r in samples if t >= minutes * 60 - window]
lat = []
t0 = None
for line in open(os.path.join(out, "events.jsonl")):
    e = json.loads(line)
    if e.get("type") == "keyframe":
        lat.append(e["latency_ms"]["total"])
def pct(v, p):
    v = sorted(v); return v[min(len(v) - 1, int(p / 100 * len(v)))] if v else float("nan")
n = len(lat); k = max(1, int(n * window / (minutes * 60)))
faults = sum(1 for _ in open(os.path.join(out, "faults.log")))
print(f"soak: {minutes:.0f} min, {n} keyframes, {faults} faults injected ({out}/faults.log)")
print(f"{'':24}{'first':>10}{'last':>10}   ({window / 60:.0f} min windows)")
print(f"{'RSS mean, MiB':24}{sum(first) / len(first):>10.1f}{sum(last) / len(last):>10.1f}")
print(f"{'latency p50, ms':24}{pct(lat[:k], 50):>10.1f}{pct(lat[-k:], 50):>10.1f}")
print(f"{'latency p99, ms':24}{pct(lat[:k], 99):>10.1f}{pct(lat[-k:], 99):>10.1f}")
PY
