#!/usr/bin/env bash
# Side by side on the same `heap` fixture photos (8 of 1600x1200 over 180°, a 0.25 m marker): `heapscan volume`
# against pycolmap (sparse, CPU) + Open3D Poisson + the volume above a RANSAC ground plane, the peer given the
# true scale. Makes its own virtualenv (ci/peers/.venv). By hand:
#
#   bash ci/peers/volume.sh [WORK_DIR [SEED...]]      (default seeds 1 2 3 4 5; fixtures in WORK_DIR reused)
set -euo pipefail
PEER_PACKAGES="numpy pycolmap open3d"
source "$(dirname "$0")/venv.sh" "${1:-$(mktemp -d)}"
seeds=("${@:2}")
[ "${#seeds[@]}" -eq 0 ] && seeds=(1 2 3 4 5)
for s in "${seeds[@]}"; do
  [ -f "$work/heap_$s/truth/scene.json" ] || "$hs" fixtures heap --out "$work/heap_$s" --seed "$s" > /dev/null
done
OMP_NUM_THREADS="$(nproc)" "$venv/bin/python" "$root/ci/peers/volume.py" "$hs" "$work" "${seeds[@]}"
