#!/usr/bin/env bash
# Detector training benchmark: 100 `rgbd` fixture scenes (640x480, 2-30 items of 4 classes) train the compact
# Cascade Mask R-CNN (the food preset: detect train's defaults) on this machine's CPU; 50 held-out scenes give COCO
# mask and box AP (pycocotools' numbers, computed in Rust) and `heapscan extract` runs the whole frame pipeline over
# them with its frame rate. By hand:
#
#   bash ci/segnet_train.sh [WORK_DIR] [ITERATIONS...]
#
# ITERATIONS: the step counts to train to, one `--resume`d run each (default `4000 5000`: 4,000 steps, then the
# cosine schedule stretched to 5,000 — the run that BENCHMARKS.md reports). A run interrupted during training
# continues from its checkpoint when started again with the same WORK_DIR.
set -euo pipefail
work="${1:-$(mktemp -d)}"
shift || true
if [ "$#" -gt 0 ]; then iterations=("$@"); else iterations=(4000 5000); fi
source "$(dirname "$0")/heapscan-bin.sh"
mkdir -p "$work"
[ -f "$work/train/coco.json" ] || "$hs" fixtures rgbd --out "$work/train" --seed 100 --count 100 > /dev/null
[ -f "$work/test/coco.json" ] || "$hs" fixtures rgbd --out "$work/test" --seed 900 --count 50 > /dev/null
start=$(date +%s)
for steps in "${iterations[@]}"; do
  "$hs" detect train --coco "$work/train/coco.json" --out "$work/model.safetensors" --iterations "$steps" --resume
done
echo "training wall time: $(( $(date +%s) - start )) s"
"$hs" detect --model "$work/model.safetensors" --image "$work/test" --coco "$work/test/coco.json" --out "$work/detections" --no-overlay
"$hs" detect eval --coco "$work/test/coco.json" --results "$work/detections/detections.json"
for proposals in 1000 300; do
  echo "== extract, $proposals proposals"
  "$hs" extract --model "$work/model.safetensors" --frames "$work/test" --out "$work/extract_$proposals" --proposals "$proposals"
done
