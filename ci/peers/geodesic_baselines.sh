#!/usr/bin/env bash
# Our k-means and GMM baselines against scikit-learn's on the same scenes, in one run: single-class `bin`
# fixtures, the valid pixels of the bin's opening as 3-D camera points, k = true instances + 1, the five
# clusters with the tallest points scored by the paper's protocol (IoU with the true instance at the cluster's
# tallest pixel). Prints both mean IoUs per class. Makes its own virtualenv (ci/peers/.venv). By hand:
#
#   bash ci/peers/geodesic_baselines.sh [WORK_DIR]
set -euo pipefail
PEER_PACKAGES="numpy scikit-learn pillow"
source "$(dirname "$0")/venv.sh" "${1:-$(mktemp -d)}"
for class in carrot taro chicken fried_food; do
  "$hs" fixtures bin --out "$work/$class" --class "$class" --count 5 --seed 22 --items-min 8 --items-max 15 --width 320 --height 240 > /dev/null
done
"$venv/bin/python" "$root/ci/peers/geodesic_baselines.py" "$hs" "$work"
