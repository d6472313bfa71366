#!/usr/bin/env bash
# The few-shot segmentation table over the four `bin` fixture classes, as the paper's Table I: for each class,
# train on 3 single-class scenes (a fourth for early stopping), evaluate on 10 held-out scenes with the geodesic
# method (the accurate preset, then the fast one and the paper's procedure) and the k-means / GMM / watershed
# baselines, and print mean IoU (the paper's protocol), matched IoU, instances and time per instance. By hand:
#
#   bash ci/geodesic_table.sh [WORK_DIR] [WIDTH HEIGHT]
set -euo pipefail
work="${1:-$(mktemp -d)}"
width="${2:-640}"
height="${3:-480}"
source "$(dirname "$0")/heapscan-bin.sh"
for class in carrot taro chicken fried_food; do
  "$hs" fixtures bin --out "$work/$class/train" --class "$class" --count 4 --seed 21 --items-min 8 --items-max 15 --width "$width" --height "$height" > /dev/null
  "$hs" fixtures bin --out "$work/$class/test" --class "$class" --count 10 --seed 22 --items-min 8 --items-max 15 --width "$width" --height "$height" > /dev/null
  train_dirs=("$work/$class/train/scene_0001" "$work/$class/train/scene_0002" "$work/$class/train/scene_0003")
  echo "== $class"
  "$hs" geodesic train --scenes "${train_dirs[@]}" --validation "$work/$class/train/scene_0004" --class "$class" --out "$work/$class/model.safetensors"
  "$hs" geodesic eval --model "$work/$class/model.safetensors" --scenes "$work/$class/test"
  for preset in fast paper; do
    echo "-- geodesic, $preset preset"
    "$hs" geodesic eval --method geodesic --preset "$preset" --model "$work/$class/model.safetensors" --scenes "$work/$class/test" | tail -n 1
  done
done
