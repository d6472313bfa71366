#!/usr/bin/env bash
# heapscan detect eval against pycocotools' COCOeval on the same ground truth and results (masks and boxes).
# Usage: bash ci/peers/coco_eval.sh [WORK]
set -euo pipefail
PEER_PACKAGES="numpy pycocotools"
source "$(dirname "${BASH_SOURCE[0]}")/venv.sh"
"$venv/bin/python" "$root/ci/peers/coco_eval.py" "$work" "$hs"
