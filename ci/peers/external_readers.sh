#!/usr/bin/env bash
# Do other tools read what heapscan writes? Open3D reads our PLY and PCD clouds (ASCII and binary) and gets the
# same points, normals and colours; pycocotools decodes every RLE mask of the rgbd fixture's coco.json to the
# label image's pixels. Makes its own virtualenv (ci/peers/.venv). Run by hand:
#
#   bash ci/peers/external_readers.sh [WORK_DIR]
set -euo pipefail
PEER_PACKAGES="open3d pycocotools numpy pillow"
source "$(dirname "$0")/venv.sh"

"$hs" fixtures shapes --out "$work/shapes" --seed 7 --points 5000 >/dev/null
for name in sphere torus; do
  src="$work/shapes/${name}_cloud.ply"
  "$hs" convert "$src" "$work/${name}_ascii.ply" --ascii >/dev/null
  "$hs" convert "$src" "$work/${name}_binary.ply" >/dev/null
  "$hs" convert "$src" "$work/${name}_ascii.pcd" --ascii >/dev/null
  "$hs" convert "$src" "$work/${name}_binary.pcd" >/dev/null
done
"$hs" fixtures rgbd --out "$work/rgbd" --seed 7 --count 3 >/dev/null

"$venv/bin/python" "$root/ci/peers/external_readers.py" "$work"
