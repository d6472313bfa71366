#!/usr/bin/env bash
# Side by side with Open3D on the same mesh files, in one run: reading a mesh, the watertight verdict and the
# volume (`heapscan measure` against Open3D's read_triangle_mesh + is_watertight + get_volume), on the real meshes
# of meshes_known_volume (when DATA_DIR is given) and on 40k- and 1M-face spheres written by Open3D (Open3D's check runs with a 120 s limit). Prints times, verdicts
# and volumes, and our time over Open3D's. Makes its own virtualenv (ci/peers/.venv). By hand:
#
#   bash ci/peers/mesh_checks.sh [DATA_DIR]
set -euo pipefail
data="${1:-}"
PEER_PACKAGES="open3d numpy"
source "$(dirname "$0")/venv.sh" "$(mktemp -d)"
"$venv/bin/python" "$root/ci/peers/mesh_checks.py" "$hs" "$work" "$data"
