#!/usr/bin/env bash
# Few-shot segmentation on real sensor depth with holes: the five Redwood frames of rgbd_open3d_testdata
# (640x480 PrimeSense, ~13 % invalid pixels). The data has no instance labels, so this measures that inference
# runs on real depth (instances found, milliseconds per frame, the overlays written), not accuracy. The model is
# trained on `bin` fixtures of one class unless one is given. Given a folder of labelled real scenes (one folder
# per scene with depth.png and labels.png, 16-bit, and intrinsics.json), it also prints the evaluation table
# there (mean IoU, matched IoU, mask AP per method, as `heapscan geodesic eval`). Takes the data folder:
#
#   bash ci/real_geodesic.sh DATA_DIR [MODEL.safetensors] [WORK_DIR] [LABELLED_SCENES_DIR]
set -euo pipefail
data="${1:?usage: ci/real_geodesic.sh DATA_DIR [MODEL] [WORK_DIR]}"
model="${2:-}"
work="${3:-$(mktemp -d)}"
labelled="${4:-}"
source "$(dirname "$0")/heapscan-bin.sh"
rgbd="$data/rgbd_open3d_testdata"
if [ -z "$model" ]; then
  "$hs" fixtures bin --out "$work/train" --class taro --count 4 --seed 21 --items-min 8 --items-max 15 > /dev/null
  model="$work/taro.safetensors"
  "$hs" geodesic train --scenes "$work/train/scene_0001" "$work/train/scene_0002" "$work/train/scene_0003" \
    --validation "$work/train/scene_0004" --out "$model"
fi
for depth in "$rgbd"/RGBD/depth/*.png; do
  name="$(basename "$depth" .png)"
  "$hs" --json info "$depth" | python3 -c 'import json,sys; v=json.load(sys.stdin); v=v[0] if isinstance(v,list) else v; print(sys.argv[1], "valid share", v.get("valid_fraction", v.get("valid", "?")))' "$name" || true
  "$hs" geodesic segment --model "$model" --depth "$depth" --intrinsics "$rgbd/camera_primesense.json" --out "$work/$name" | head -1
done
echo "overlays in $work/<frame>/overlay.png"
if [ -n "$labelled" ]; then
  echo "== labelled scenes in $labelled"
  "$hs" geodesic eval --model "$model" --scenes "$labelled"
fi
