#!/usr/bin/env bash
# Every value option of the main subcommands given values that mean nothing (nan, inf, -1, 0, 1e300, a number
# past 64 bits), each run on small valid inputs: prints, per subcommand, how many runs were refused with an
# error and how many ran, then lists the values accepted (to be read: 0 is a fair value for some options) and
# every run that panicked, aborted or ran past the time limit. By hand:
#
#   bash ci/bad_options.sh [WORK_DIR] [SECONDS]
#
# Exits 1 when any run panicked, aborted or hung. SECONDS (default 60) is the limit of one run: an option
# value accepted that makes the work run for ever shows as a hang.
set -uo pipefail
work="${1:-$(mktemp -d)}"
limit="${2:-60}"
source "$(dirname "$0")/heapscan-bin.sh"
mkdir -p "$work"
in="$work/inputs"
rm -rf "$in"
"$hs" fixtures shapes --out "$in/shapes" --points 300 >/dev/null
"$hs" fixtures bin --out "$in/bins" --count 3 --width 160 --height 120 >/dev/null
"$hs" fixtures heap --out "$in/heap" --width 320 --height 240 >/dev/null
"$hs" normals "$in/shapes/sphere_cloud.ply" "$in/normals.ply" >/dev/null
s1="$in/bins/scene_0001"
"$hs" geodesic train --scenes "$in/bins/scene_0001" "$in/bins/scene_0002" "$in/bins/scene_0003" \
  --out "$in/geodesic.safetensors" >/dev/null 2>&1

# subcommand | the arguments of a valid run (the output under $work/out)
cases=(
  "mesh|--cloud $in/shapes/sphere_cloud.ply --out $work/out/m.ply"
  "normals|$in/shapes/sphere_cloud.ply $work/out/n.ply"
  "downsample|$in/shapes/sphere_cloud.ply $work/out/d.ply --voxel 0.05"
  "measure|--mesh $in/shapes/box.ply --reference $in/shapes/box.ply"
  "cloud|--frames $in/bins --out $work/out"
  "geodesic segment|--model $in/geodesic.safetensors --depth $s1/depth.png --intrinsics $s1/intrinsics.json --out $work/out"
  "geodesic eval|--model $in/geodesic.safetensors --scenes $in/bins/scene_0001"
  "sfm|--images $in/heap/images --out $work/out"
  "volume|--images $in/heap/images --out $work/out"
  "fixtures bin|--out $work/out --width 160 --height 120"
  "fixtures heap|--out $work/out --width 160 --height 120"
  "fixtures shapes|--out $work/out --points 300"
)
values=(nan inf -1 0 1e300 99999999999999999999)
bad=()
accepted=()
printf '%-18s %6s %8s %6s\n' subcommand runs refused ran
for c in "${cases[@]}"; do
  sub="${c%%|*}"
  base="${c#*|}"
  # The options that take a value, from --help (inputs and outputs aside).
  read -r -a words <<<"$sub"
  opts=$("$hs" "${words[@]}" --help | grep -oE '^\s+--[a-z0-9-]+ <[A-Z_0-9]+>' | grep -oE -- '--[a-z0-9-]+' |
    grep -vE -- '^--(out|cloud|mesh|reference|frames|model|depth|intrinsics|scenes|images|masks|color|classes|cloud|roi|truth|batch|report|render|init|checkpoint|validation|coco|results|region-model|image)$' | sort -u)
  runs=0 refused=0 ran=0
  for o in $opts; do
    for v in "${values[@]}"; do
      rm -rf "$work/out"
      mkdir -p "$work/out"
      read -r -a args <<<"$base"
      err=$(timeout "$limit" "$hs" "${words[@]}" "${args[@]}" "$o" "$v" 2>&1 >/dev/null)
      rc=$?
      runs=$((runs + 1))
      if [ "$rc" -eq 124 ]; then
        bad+=("$sub $o $v: no answer in ${limit} s")
      elif [ "$rc" -ge 100 ] || grep -q "panicked" <<<"$err"; then
        bad+=("$sub $o $v: exit $rc: $(tail -c 300 <<<"$err" | tr '\n' ' ')")
      elif [ "$rc" -eq 0 ]; then
        ran=$((ran + 1))
        accepted+=("$sub $o $v")
      else
        refused=$((refused + 1))
      fi
    done
  done
  printf '%-18s %6d %8d %6d\n' "$sub" "$runs" "$refused" "$ran"
done
printf 'accepted:\n'
printf '  %s\n' "${accepted[@]}"
if [ "${#bad[@]}" -gt 0 ]; then
  printf 'panicked, aborted or hung:\n'
  printf '  %s\n' "${bad[@]}"
  exit 1
fi
echo "bad_options.sh: no panic, abort or hang"
