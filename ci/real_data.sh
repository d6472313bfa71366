#!/usr/bin/env bash
# Reads the real data sets with heapscan's readers and prints what it measures next to what each data set
# documents. Takes the data folder (the one holding rgbd_open3d_testdata, meshes_known_volume, ...):
#
#   bash ci/real_data.sh DATA_DIR
set -euo pipefail
data="${1:?usage: ci/real_data.sh DATA_DIR}"
root="$(cd "$(dirname "$0")/.." && pwd)"
source "$root/ci/heapscan-bin.sh"

rgbd="$data/rgbd_open3d_testdata"
echo "== depth decoding (Redwood frames: documented valid range 955-2702 mm, ~13 % holes)"
"$hs" --json info "$rgbd"/RGBD/depth/*.png | python3 "$root/ci/real_data_report.py" depth
echo "== TUM frame at depth scale 5000"
"$hs" info --depth-scale 5000 "$rgbd/RGBD/other_formats/TUM_depth.png"
echo "== intrinsics (documented: fx = fy = 525, cx = 319.5, cy = 239.5)"
"$hs" info "$rgbd/camera_primesense.json"

meshes="$data/meshes_known_volume"
echo "== PLY meshes against volumes.csv (vertex counts there drop unreferenced vertices; these meshes are open)"
for f in "$meshes"/stanford_bunny_zipper_open/*.ply; do
  rel="stanford_bunny_zipper_open/$(basename "$f")"
  "$hs" --json info "$f" | python3 "$root/ci/real_data_report.py" mesh "$meshes/volumes.csv" "$rel"
done
