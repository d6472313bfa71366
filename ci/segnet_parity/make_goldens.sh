#!/usr/bin/env bash
# Regenerates the segnet parity goldens beside this script: makes a virtualenv with PyTorch and torchvision
# from PyPI (several GB: torch pulls its GPU libraries even for CPU use) and runs make_goldens.py on the CPU.
# Not part of CI, which tests against the committed goldens.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="${SEGNET_VENV:-$here/.venv}"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
"$venv/bin/pip" install --quiet --disable-pip-version-check torch torchvision safetensors numpy pillow
"$venv/bin/python" "$here/make_goldens.py" "$here/goldens"
