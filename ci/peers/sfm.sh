#!/usr/bin/env bash
# Side by side with COLMAP 3.8 (Debian package, CPU SIFT; installed here when missing) and pycolmap (PyPI) on
# the same `heap` photo sets (1600x1200): 8 photos over 180° (two seeds), 8 over 360° (45° apart), 24 over
# 360°. Prints registered images, relative rotation and centre errors against the true cameras, wall time and
# our time over each peer's. Makes its own virtualenv (ci/peers/.venv). By hand:
#
#   bash ci/peers/sfm.sh [WORK_DIR [SET...]]      (sets: half_s1 half_s2 ring8_s1 ring24_s1; default all)
set -euo pipefail
PEER_PACKAGES="numpy pycolmap"
source "$(dirname "$0")/venv.sh" "${1:-$(mktemp -d)}"
if ! command -v colmap > /dev/null; then
  sudo_cmd=(); [ "$(id -u)" -ne 0 ] && sudo_cmd=(sudo)
  "${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends colmap
fi
only=("${@:2}")
sets=()
for spec in "half_s1 1 8 180" "half_s2 2 8 180" "ring8_s1 1 8 360" "ring24_s1 1 24 360"; do
  read -r name seed views arc <<< "$spec"
  if [ "${#only[@]}" -gt 0 ] && [[ ! " ${only[*]} " =~ " $name " ]]; then continue; fi
  [ -d "$work/$name/images" ] || "$hs" fixtures heap --out "$work/$name" --seed "$seed" --views "$views" --arc "$arc" > /dev/null
  sets+=("$name")
done
OMP_NUM_THREADS="$(nproc)" "$venv/bin/python" "$root/ci/peers/sfm.py" "$hs" "$work" "${sets[@]}"
