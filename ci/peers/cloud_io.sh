#!/usr/bin/env bash
# Side by side: converting a 1M-point cloud (positions, normals, colours) PLY -> PCD -> PLY, binary, with
# `heapscan convert` and with Open3D's read_point_cloud / write_point_cloud, on the same files in one run.
# Prints medians of 5 runs and our time over Open3D's. Makes its own virtualenv (ci/peers/.venv). By hand:
#
#   bash ci/peers/cloud_io.sh [WORK_DIR]
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
venv="$root/ci/peers/.venv"
work="${1:-$(mktemp -d)}"
mkdir -p "$work"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
"$venv/bin/pip" install --quiet --disable-pip-version-check open3d numpy
cargo build --release -q -p heapscan --manifest-path "$root/Cargo.toml"
target_dir="$(cargo metadata --format-version 1 --no-deps --manifest-path "$root/Cargo.toml" | "$venv/bin/python" -c 'import json,sys; print(json.load(sys.stdin)["target_directory"])')"
"$target_dir/release/heapscan" fixtures shapes --out "$work/shapes" --seed 7 --points 1000000 >/dev/null
"$venv/bin/python" "$root/ci/peers/cloud_io.py" "$target_dir/release/heapscan" "$work"
