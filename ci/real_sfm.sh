#!/usr/bin/env bash
# heapscan sfm on real photos. Middlebury templeRing (exact K, R, t): the first 8 views (sequential matcher)
# and all 47 (exhaustive; the views form three arcs, not one ring), with the true K given, against the true
# cameras: registered count, relative rotation error over all pairs, centre error after similarity
# alignment. Sceaux castle (11 handheld JPEGs with EXIF, intrinsics only): registered count, reprojection
# error, and the refined focal length against openMVG's K. Takes the data folder:
#
#   bash ci/real_sfm.sh DATA_DIR [SFM OPTIONS...]     (e.g. --no-refine; passed to every run)
set -euo pipefail
data="${1:?usage: ci/real_sfm.sh DATA_DIR [SFM OPTIONS...]}"
shift
# Absolute, so that the links made below point at the photos from anywhere.
data="$(cd "$data" && pwd)"
extra=("$@")
root="$(cd "$(dirname "$0")/.." && pwd)"
source "$root/ci/heapscan-bin.sh"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

temple="$data/sfm_middlebury_templeRing"
python3 "$root/ci/real_sfm_truth.py" "$temple/templeR_par.txt" "$work/truth"
mkdir -p "$work/temple8" "$work/temple47"
for f in "$temple"/templeR00*.png; do ln -s "$f" "$work/temple47/"; done
for i in 1 2 3 4 5 6 7 8; do ln -s "$temple/templeR000$i.png" "$work/temple8/"; done

run() {
  local name="$1"; shift
  local t0 t1
  t0=$(date +%s.%N)
  if "$hs" --json sfm "$@" "${extra[@]}" --out "$work/$name.model" > "$work/$name.json" 2> "$work/$name.err"; then :; else
    echo "$name: heapscan sfm failed: $(tail -1 "$work/$name.err")"; return 0
  fi
  t1=$(date +%s.%N)
  python3 - "$work/$name.json" "$name" "$(echo "$t1 - $t0" | bc)" <<'PY'
import json, sys
r = json.load(open(sys.argv[1])); s = r["summary"]; c = r.get("comparison")
line = f"{sys.argv[2]}: {s['registered']}/{s['images']} registered, {s['points']} points, reprojection {s['mean_reprojection_error_px']:.3f} px, {float(sys.argv[3]):.1f} s"
if c:
    line += f"; rotation error mean {c['rotation_error_mean_deg']:.3f} deg max {c['rotation_error_max_deg']:.3f} deg; centre error mean {100*c['centre_error_mean']/c['scene_size']:.3f} % of the camera spread"
print(line)
PY
}

run temple8 --images "$work/temple8" --intrinsics "$work/truth/intrinsics.json" --truth "$work/truth"
run temple47 --images "$work/temple47" --matcher exhaustive --intrinsics "$work/truth/intrinsics.json" --truth "$work/truth"
run sceaux --images "$data/sfm_sceaux_castle/images"
python3 - "$work/sceaux.model/cameras.txt" <<'PY' || true
import sys
for line in open(sys.argv[1]):
    if line.startswith("#"): continue
    t = line.split(); print(f"sceaux: refined focal {float(t[4]):.1f} px (openMVG's K: 2905.88 px), k1 {float(t[7]):+.4f}")
PY
