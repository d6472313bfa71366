#!/usr/bin/env bash
# Side by side with Open3D (and pymeshlab where it installs) on the same oriented clouds, in one run: screened
# Poisson at depths 8 and 9 and ball pivoting with the same radii, on the `shapes` fixtures (20k points exact and
# noisy, 100k points noisy; true normals). Prints each tool's median time of the reconstruction call (3 runs; files
# excluded), faces, watertightness, volume error against the analytic volume and Chamfer distance to the true
# mesh (both measured by `heapscan measure` on the written meshes), and our time over theirs. Makes its own
# virtualenv (ci/peers/.venv). By hand:
#
#   bash ci/peers/surfaces.sh [WORK_DIR]
set -euo pipefail
PEER_PACKAGES="open3d numpy"
source "$(dirname "$0")/venv.sh" "${1:-$(mktemp -d)}"
"$venv/bin/pip" install --quiet --disable-pip-version-check pymeshlab || echo "pymeshlab did not install; Open3D only"
for noise in 0 0.002; do
  "$hs" fixtures shapes --out "$work/shapes_$noise" --points 20000 --noise "$noise" --seed 3 > /dev/null
done
"$hs" fixtures shapes --out "$work/shapes_0.002_100k" --points 100000 --noise 0.002 --seed 3 > /dev/null
"$venv/bin/python" "$root/ci/peers/surfaces.py" "$hs" "$work"
