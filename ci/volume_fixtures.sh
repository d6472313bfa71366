#!/usr/bin/env bash
# The photos → volume benchmark: `heap` fixtures (8 photos of 1600x1200 over 180°, a 0.25 m marker, GPS with
# 3 m of noise) for several seeds, each measured by `heapscan volume` with its defaults, once with the marker and
# once from GPS alone; prints per seed the true and estimated volume, the error, whether the 95 % interval covers
# the truth, and the wall time, then the medians. By hand:
#
#   bash ci/volume_fixtures.sh WORK_DIR [SEEDS] [-- extra heapscan volume arguments]
#
# SEEDS defaults to "1 2 3 4 5"; fixtures already in WORK_DIR are reused.
set -euo pipefail
work="${1:?usage: volume_fixtures.sh WORK_DIR [SEEDS] [-- ARGS]}"
seeds="${2:-1 2 3 4 5}"
shift $(( $# >= 2 ? 2 : $# ))
[ "${1:-}" = "--" ] && shift
extra=("$@")
source "$(dirname "$0")/heapscan-bin.sh"
mkdir -p "$work"
for s in $seeds; do
  [ -f "$work/heap_$s/truth/scene.json" ] || "$hs" fixtures heap --out "$work/heap_$s" --seed "$s" > /dev/null
done
for mode in marker gps; do
  for s in $seeds; do
    args=(--images "$work/heap_$s/images" --out "$work/out_${mode}_$s" --truth "$work/heap_$s/truth/scene.json")
    [ "$mode" = marker ] && args+=(--marker-size 0.25)
    # GPS alone, as this benchmark has always measured it (ci/scale_modes.sh measures the other cues).
    [ "$mode" = gps ] && args+=(--no-camera-height --no-object)
    if ! "$hs" --json volume "${args[@]}" "${extra[@]}" > "$work/out_${mode}_$s.json" 2> "$work/out_${mode}_$s.log"; then
      echo "$mode $s: failed: $(tail -1 "$work/out_${mode}_$s.log")"
    fi
  done
done
python3 - "$work" "$seeds" <<'EOF'
import json, statistics, sys
work, seeds = sys.argv[1], sys.argv[2].split()
for mode in ("marker", "gps"):
    rows = []
    print(f"== {mode}: seed, true m3, estimated m3, error %, 95 % interval, covers, seconds")
    for s in seeds:
        try:
            r = json.load(open(f"{work}/out_{mode}_{s}.json"))
        except (OSError, ValueError):
            print(f"{s}: no result")
            continue
        t, v = r["truth"]["volume_m3"], r["volume_m3"]
        i = r["uncertainty"]["interval_m3"]
        lo, hi = (i["low"], i["high"]) if isinstance(i, dict) else i
        covers = lo <= t <= hi
        secs = r["seconds"]["total"] if isinstance(r["seconds"], dict) else r["seconds"][3]
        rows.append((abs(v / t - 1) * 100, covers, secs))
        print(f"{s} {t:.3f} {v:.3f} {100 * (v / t - 1):+.2f} [{lo:.3f}, {hi:.3f}] {'yes' if covers else 'no'} {secs:.1f}")
    if rows:
        print(f"median |error| {statistics.median(r[0] for r in rows):.2f} %, interval covers {sum(r[1] for r in rows)}/{len(rows)}, "
              f"median {statistics.median(r[2] for r in rows):.1f} s")
EOF
