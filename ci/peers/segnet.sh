#!/usr/bin/env bash
# Cascade Mask R-CNN R50-FPN at 640x480, heapscan against PyTorch on the same weights and frame.
# Usage: bash ci/peers/segnet.sh [WORK] [REPEAT]   (PyTorch from PyPI: several GB of GPU libraries come with it)
set -euo pipefail
PEER_PACKAGES="torch torchvision safetensors numpy pillow"
source "$(dirname "${BASH_SOURCE[0]}")/venv.sh"
"$venv/bin/python" "$root/ci/peers/segnet.py" "$work" "$hs" "${2:-5}"
