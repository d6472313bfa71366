#!/usr/bin/env bash
# Volumes of the real meshes in meshes_known_volume against volumes.csv: every watertight mesh must agree to a
# relative 1e-9 and be reported watertight; the open Stanford reconstructions must be reported open. Takes the
# data folder (the one holding meshes_known_volume):
#
#   bash ci/real_meshes.sh DATA_DIR
set -euo pipefail
data="${1:?usage: ci/real_meshes.sh DATA_DIR}"
root="$(cd "$(dirname "$0")/.." && pwd)"
source "$root/ci/heapscan-bin.sh"
meshes="$data/meshes_known_volume"
args=()
while IFS= read -r f; do args+=(--mesh "$meshes/$f"); done < <(python3 -c 'import csv,sys; [print(r["file"]) for r in csv.DictReader(open(sys.argv[1]))]' "$meshes/volumes.csv")
"$hs" --json measure "${args[@]}" | python3 "$root/ci/real_meshes_report.py" "$meshes/volumes.csv"
