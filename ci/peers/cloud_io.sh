#!/usr/bin/env bash
# Side by side: converting a 1M-point cloud (positions, normals, colours) PLY -> PCD -> PLY, binary, with
# `heapscan convert` and with Open3D's read_point_cloud / write_point_cloud, on the same files in one run.
# Prints medians of 5 runs and our time over Open3D's. Makes its own virtualenv (ci/peers/.venv). By hand:
#
#   bash ci/peers/cloud_io.sh [WORK_DIR]
set -euo pipefail
PEER_PACKAGES="open3d numpy"
source "$(dirname "$0")/venv.sh"
"$hs" fixtures shapes --out "$work/shapes" --seed 7 --points 1000000 >/dev/null
"$venv/bin/python" "$root/ci/peers/cloud_io.py" "$hs" "$work"
