#!/usr/bin/env bash
# Two heapscan binaries side by side on the photos → volume benchmark (`heap` fixtures of ci/volume_fixtures.sh:
# 8 photos of 1600x1200, a 0.25 m marker, GPS with 3 m of noise), alternating the binaries heap by heap so that
# both see the machine in the same state; prints per heap and mode the volumes, the interval cover and the wall
# seconds of each binary, then the median seconds, their ratio and the largest volume difference. By hand:
#
#   bash ci/volume_speed.sh OLD_BINARY WORK_DIR [SEEDS]      # NEW is this checkout's release build
#
# SEEDS defaults to "1 2 3 4 5"; fixtures already in WORK_DIR are reused.
set -euo pipefail
old="${1:?usage: volume_speed.sh OLD_BINARY WORK_DIR [SEEDS]}"
work="${2:?usage: volume_speed.sh OLD_BINARY WORK_DIR [SEEDS]}"
seeds="${3:-1 2 3 4 5}"
source "$(dirname "$0")/heapscan-bin.sh"
mkdir -p "$work"
for s in $seeds; do
  [ -f "$work/heap_$s/truth/scene.json" ] || "$hs" fixtures heap --out "$work/heap_$s" --seed "$s" > /dev/null
done
for s in $seeds; do
  for mode in marker gps; do
    for which in old new; do
      bin="$hs"
      [ "$which" = old ] && bin="$old"
      args=(--images "$work/heap_$s/images" --out "$work/${which}_${mode}_$s" --truth "$work/heap_$s/truth/scene.json")
      [ "$mode" = marker ] && args+=(--marker-size 0.25)
      start=$(date +%s%N)
      if ! "$bin" --json volume "${args[@]}" > "$work/${which}_${mode}_$s.json" 2> "$work/${which}_${mode}_$s.log"; then
        echo "$which $mode $s: failed: $(tail -1 "$work/${which}_${mode}_$s.log")"
      fi
      echo "$(( ($(date +%s%N) - start) / 1000000 ))" > "$work/${which}_${mode}_$s.wall"
    done
  done
done
python3 - "$work" "$seeds" <<'EOF'
import json, statistics, sys
work, seeds = sys.argv[1], sys.argv[2].split()
walls = {"old": [], "new": []}
diffs = []
print("seed mode: true m3 | old m3 (error %, covers, wall s, dense s) | new m3 (error %, covers, wall s, dense s)")
for s in seeds:
    for mode in ("marker", "gps"):
        row = {}
        for which in ("old", "new"):
            try:
                r = json.load(open(f"{work}/{which}_{mode}_{s}.json"))
            except (OSError, ValueError):
                row[which] = None
                continue
            wall = float(open(f"{work}/{which}_{mode}_{s}.wall").read()) / 1000
            i = r["uncertainty"]["interval_m3"]
            lo, hi = (i["low"], i["high"]) if isinstance(i, dict) else i
            t = r["truth"]["volume_m3"]
            sec = r["seconds"]
            dense = sec.get("dense", float("nan")) if isinstance(sec, dict) else float("nan")
            row[which] = (t, r["volume_m3"], lo <= t <= hi, wall, dense)
            walls[which].append(wall)
        if row["old"] and row["new"]:
            t = row["old"][0]
            o, n = row["old"], row["new"]
            diffs.append(abs(n[1] - o[1]) / t * 100)
            print(f"{s} {mode}: {t:.3f} | {o[1]:.3f} ({100 * (o[1] / t - 1):+.2f}, {'yes' if o[2] else 'no'}, {o[3]:.1f}, {o[4]:.1f}) | "
                  f"{n[1]:.3f} ({100 * (n[1] / t - 1):+.2f}, {'yes' if n[2] else 'no'}, {n[3]:.1f}, {n[4]:.1f})")
if walls["old"] and walls["new"]:
    mo, mn = statistics.median(walls["old"]), statistics.median(walls["new"])
    print(f"median wall per heap: old {mo:.1f} s, new {mn:.1f} s, new/old {mn / mo:.2f}")
if diffs:
    print(f"largest volume difference new - old: {max(diffs):.2f} percentage points of the true volume")
EOF
