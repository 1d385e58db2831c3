#!/usr/bin/env bash
# Reproduces docs/results.md's table of opposite-direction closures from the forward stereo camera
# (issue 29): the held-out worlds written for it (config/worlds/held-out-bidir-*.toml, committed
# before any tuning on them) and the README demo, each replayed with one config (default
# config/replay.toml, the shipped default) and scored by `retrace eval loop` (pose rule) and
# `retrace eval drift` (the mixed stand, seed 41, a second out-and-back run added later, before
# anything ran on it); then the clear-cut's next shift (deep snow, low sun, fog) against the first
# shift's map; and held-out-ground-out-and-back (seed 14), an earlier held-out world driven out and
# back.
#   eval-bidir.sh [CONFIG [OUT]]     RETRACE_BIN=path/to/retrace uses an existing build.
set -euo pipefail
cd "$(dirname "$0")/../.."
source tools/setup/retrace-bin.sh
config=${1:-config/replay.toml}
out=${2:-out/bidir}
mkdir -p "$out"

# name world seed
worlds=("demo config/worlds/forest-small-twice.toml 1"
        "repeating-branch config/worlds/held-out-bidir-repeating-branch.toml 21"
        "clear-cut config/worlds/held-out-bidir-clear-cut.toml 22"
        "heath config/worlds/held-out-bidir-heath-out-and-back.toml 23"
        "mixed config/worlds/held-out-bidir-mixed-out-and-back.toml 41"
        "spruce config/worlds/held-out-bidir-spruce-corridor.toml 24"
        "birch-repeating config/worlds/held-out-bidir-birch-repeating-out-and-back.toml 51"
        "sparse-spruce config/worlds/held-out-bidir-sparse-spruce-twice.toml 52"
        "clear-cut-next config/worlds/held-out-bidir-clear-cut-next-shift.toml 22"
        "ground-out-and-back config/worlds/held-out-ground-out-and-back.toml 14")
for entry in "${worlds[@]}"; do
  read -r name world seed <<< "$entry"
  [ -f "$out/$name/recording.yaml" ] || "$bin" --log-level warn synth --world "$world" --seed "$seed" --out "$out/$name"
done

tag=$(basename "$config" .toml)
results=$out/$tag
mkdir -p "$results"
score() {  # name events
  "$bin" --log-level warn eval loop "$2" "$out/$1" --out "$results/$1.loop" > "$results/$1.loop.txt"
  "$bin" --log-level warn eval drift "$2" "$out/$1" --out "$results/$1.drift" > "$results/$1.drift.txt" 2>&1 || true
}
for name in demo repeating-branch clear-cut heath mixed spruce birch-repeating sparse-spruce ground-out-and-back; do
  rm -f "$results/$name.events.jsonl" "$results/$name.map"
  # The clear-cut's first shift leaves its map for the next shift.
  map_args=()
  [ "$name" = clear-cut ] && map_args=(--map "$results/clear-cut.map")
  "$bin" --log-level warn replay "$out/$name" --config "$config" --fast "${map_args[@]}" \
    --events "$results/$name.events.jsonl" > "$results/$name.replay.txt"
  score "$name" "$results/$name.events.jsonl"
done
rm -f "$results/clear-cut-next.events.jsonl"
cp "$results/clear-cut.map" "$results/clear-cut-next.map"
"$bin" --log-level warn replay "$out/clear-cut-next" --config "$config" --fast --map "$results/clear-cut-next.map" \
  --events "$results/clear-cut-next.events.jsonl" > "$results/clear-cut-next.replay.txt"
score clear-cut-next "$results/clear-cut-next.events.jsonl"

python3 - "$results" <<'PY'
import json, re, sys, pathlib
results = pathlib.Path(sys.argv[1])
print(f"{'run':18} {'direction':9} {'accepted':>8} {'pose ok':>7} {'precision':>9} {'with truth':>10} {'recall':>6}   ATE RMSE (m)")
for name in ["demo", "repeating-branch", "clear-cut", "heath", "mixed", "spruce", "birch-repeating", "sparse-spruce",
             "ground-out-and-back", "clear-cut-next"]:
    loop = results / f"{name}.loop" / "loop_eval.json"
    if not loop.exists():
        continue
    evaluation = json.loads(loop.read_text())
    accepted = evaluation["accepted"]
    drift = results / f"{name}.drift.txt"
    ate = re.search(r"ATE RMSE: (.*)", drift.read_text()) if drift.exists() else None
    for direction in ["opposite", "same"]:
        a = accepted[direction]
        print(f"{name:18} {direction:9} {a['accepted']:8d} {a['pose']['correct']:7d} {a['pose']['precision']:9.3f} "
              f"{a['queries_with_true_match']:10d} {a['pose']['recall']:6.3f}   "
              f"{ate.group(1) if ate and direction == 'opposite' else ''}")
    if name == "clear-cut-next":
        # Against the first shift's map: the two shifts drive the same route (same world and seed), so
        # every keyframe of this one has a same-direction revisit in the map; the pose rule scores
        # each accepted closure by the ground truth at the two keyframes' times.
        events = [json.loads(l) for l in (results / f"{name}.events.jsonl").read_text().splitlines()]
        by_line = {c["line"]: c for c in evaluation["candidates"]}
        queries = {e["keyframe"] for e in events if e.get("type") == "keyframe"} if any(
            e.get("type") == "keyframe" for e in events) else set()
        cross, right, found = 0, 0, set()
        for line, e in enumerate(events, 1):
            if e.get("type") != "loop_closure" or not e.get("accepted"):
                continue
            if e["match"]["session"] == e["query"]["session"]:
                continue
            cross += 1
            c = by_line.get(line)
            if c and c.get("pose_ok"):
                right += 1
                found.add(e["query"]["keyframe"])
        n = len(queries) or evaluation["counts"].get("query_keyframes", 0)
        print(f"{name:18} {'map same':9} {cross:8d} {right:7d} {right / max(cross, 1):9.3f} {n:10d} "
              f"{len(found) / max(n, 1):6.3f}   (across sessions: every keyframe has a revisit in the map)")
PY
