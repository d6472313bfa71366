#!/usr/bin/env bash
# Volume without a printed marker, and whether the 95 % intervals hold: `heap` fixtures made as a phone capture
# varies (a drawn photographer holding the phone by hand, GPS with a 3 m bias shared by the capture and 1 m of
# noise per photo), measured by `heapscan volume` in several modes; prints per mode and seed the true and
# estimated volume, the error, the interval and whether it covers the truth, each cue's weight, then the median
# |error| and the count of intervals that cover. By hand:
#
#   bash ci/scale_modes.sh WORK_DIR [SEEDS] [MODES]
#
# SEEDS defaults to 101..120 (20 seeds, none of the five benchmark seeds); MODES to
# "gps_height a4 marker gps_only". Modes (the capture, then how it is measured):
#   gps_height   8 photos over 180° with a marker and an A4 sheet in the scene, neither used (--no-object): GPS
#                and the camera height
#   a4           the same photos, the sheet found by the search: GPS, the camera height and the sheet
#   marker       the same photos with --marker-size 0.25 (--no-object): the marker, GPS and the camera height
#   gps_only     the same photos, GPS alone (--no-camera-height --no-object): the old way
#   height_only  the same capture with no GPS in the photos: the camera height alone
#   full_360     12 photos over 360°: GPS and the camera height
#   varied       8 photos over an arc of 120–360° and ground sloping 0–5° (both drawn from the seed), the
#                photos carrying GPSHPositioningError 4 m: GPS and the camera height
#   wall         8 photos over 180° of a heap dumped against a wall across the far side, with the marker
#                (--marker-size 0.25 --no-object): the marker, GPS and the camera height
#   card         the 180° capture with an ID-1 card instead of the A4 sheet (and the marker, not used): GPS,
#                the camera height and the card
# Fixtures and results already in WORK_DIR are reused (remove out_MODE_SEED.json to measure again).
set -euo pipefail
work="${1:?usage: scale_modes.sh WORK_DIR [SEEDS] [MODES]}"
seeds="${2:-$(seq -s ' ' 101 120)}"
modes="${3:-gps_height a4 marker gps_only}"
source "$(dirname "$0")/heapscan-bin.sh"
mkdir -p "$work"
capture=(--photographer --gps-bias 3 --gps-noise 1)
fixture() { # name seed args...
  local dir="$work/$1_$2"
  [ -f "$dir/truth/scene.json" ] || "$hs" fixtures heap --out "$dir" --seed "$2" "${@:3}" > /dev/null
  echo "$dir"
}
for s in $seeds; do
  for mode in $modes; do
    case "$mode" in
      gps_height|a4|gps_only|marker) dir=$(fixture half "$s" "${capture[@]}" --object a4) ;;
      height_only) dir=$(fixture nogps "$s" "${capture[@]}" --no-gps) ;;
      full_360) dir=$(fixture full "$s" "${capture[@]}" --views 12 --arc 360) ;;
      wall) dir=$(fixture wall "$s" "${capture[@]}" --wall) ;;
      card) dir=$(fixture card "$s" "${capture[@]}" --object card) ;;
      varied)
        arc=$(( 120 + (s * 97) % 241 ))
        slope=$(python3 -c "print(round(($s * 0.37) % 5, 2))")
        dir=$(fixture varied "$s" "${capture[@]}" --arc "$arc" --ground-slope "$slope" --gps-h-error 4) ;;
      *) echo "unknown mode $mode" >&2; exit 2 ;;
    esac
    [ -s "$work/out_${mode}_$s.json" ] && continue
    args=(--images "$dir/images" --out "$work/out_${mode}_$s" --truth "$dir/truth/scene.json")
    case "$mode" in
      gps_height) args+=(--no-object) ;;
      marker|wall) args+=(--marker-size 0.25 --no-object) ;;
      gps_only) args+=(--no-camera-height --no-object) ;;
    esac
    if ! "$hs" --json volume "${args[@]}" > "$work/out_${mode}_$s.json" 2> "$work/out_${mode}_$s.log"; then
      echo "$mode $s: failed: $(tail -1 "$work/out_${mode}_$s.log")"
    fi
  done
done
python3 - "$work" "$seeds" "$modes" <<'EOF'
import json, math, statistics, sys
work, seeds, modes = sys.argv[1], sys.argv[2].split(), sys.argv[3].split()
for mode in modes:
    rows, alone = [], {}
    print(f"== {mode}: seed, true m3, estimated m3, error %, 95 % interval, covers, scale from, cue weights")
    for s in seeds:
        try:
            r = json.load(open(f"{work}/out_{mode}_{s}.json"))
        except (OSError, ValueError):
            print(f"{s}: no result")
            continue
        t, v = r["truth"]["volume_m3"], r["volume_m3"]
        u = r["uncertainty"]
        i = u["interval_m3"]
        covers = i["low"] <= t <= i["high"]
        cues = ", ".join(f"{c['kind']} {100 * c['weight']:.0f} %" if c["used"] else f"{c['kind']} out"
                         for c in r["scale_cues"]["cues"])
        # Each cue on its own: the volume times the cube of its factor over the fused one.
        for c in r["scale_cues"]["cues"]:
            if c["factor"]:
                alone.setdefault(c["kind"], []).append(abs(v * (c["factor"] / r["scale_cues"]["factor"]) ** 3 / t - 1) * 100)
        rows.append((abs(v / t - 1) * 100, covers, r["seconds"]["total"], math.log(v / t) / u["total_rel_std"],
                     r["seconds"].get("scale", 0.0)))
        print(f"{s} {t:.3f} {v:.3f} {100 * (v / t - 1):+.2f} [{i['low']:.3f}, {i['high']:.3f}] "
              f"{'yes' if covers else 'no'} {r['scale_source']} ({cues}){'; a wall found' if r.get('wall') else ''}")
    if rows:
        rms = math.sqrt(sum(r[3] ** 2 for r in rows) / len(rows))
        print(f"{mode}: median |error| {statistics.median(r[0] for r in rows):.2f} %, interval covers "
              f"{sum(r[1] for r in rows)}/{len(rows)}, RMS of log error / sigma {rms:.2f}, "
              f"median {statistics.median(r[2] for r in rows):.1f} s per heap "
              f"(scale cues {statistics.median(r[4] for r in rows):.2f} s)")
        for kind, errors in alone.items():
            print(f"  {kind} alone: median |error| {statistics.median(errors):.2f} % over {len(errors)}")
EOF
