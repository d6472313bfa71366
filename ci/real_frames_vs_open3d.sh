#!/usr/bin/env bash
# Full-frame depth -> cloud on the real frames of Open3D's test data (Redwood, TUM, SUN RGB-D and NYU Depth v2
# encodings), with heapscan and with Open3D's own readers (create_from_color_and_depth / _tum_ / _sun_ / _nyu_
# format), on the PrimeSense intrinsics; prints the largest point difference per frame. Takes the data folder:
#
#   bash ci/real_frames_vs_open3d.sh DATA_DIR
set -euo pipefail
data="${1:?usage: ci/real_frames_vs_open3d.sh DATA_DIR}"
PEER_PACKAGES="open3d numpy pillow"
source "$(dirname "$0")/peers/venv.sh" "$(mktemp -d)"
"$venv/bin/python" "$root/ci/real_frames_vs_open3d.py" "$hs" "$data/rgbd_open3d_testdata" "$work"
