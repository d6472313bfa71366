#!/usr/bin/env bash
# Side by side with Open3D on the same inputs, in one run: full-frame depth -> cloud, the 10-mask depth route
# (Open3D: one create_from_depth_image per masked depth), normals (k = 30) and voxel downsampling on 100k
# points; prints medians and our time over Open3D's. Then external readers: Open3D reads our per-class PLY/PCD,
# and Python mcap + mcap-ros2-support decode every PointCloud2 and MarkerArray of our MCAP back to the same
# points and centroids. Makes its own virtualenv (ci/peers/.venv). By hand:
#
#   bash ci/peers/depth_cloud.sh [WORK_DIR]
set -euo pipefail
PEER_PACKAGES="open3d numpy pillow mcap mcap-ros2-support"
source "$(dirname "$0")/venv.sh"
"$hs" fixtures rgbd --out "$work/rgbd" --seed 7 --count 1 --items-min 10 --items-max 10 >/dev/null
"$hs" fixtures shapes --out "$work/shapes" --seed 7 --points 100000 >/dev/null
"$venv/bin/python" "$root/ci/peers/depth_cloud.py" "$hs" "$work"
