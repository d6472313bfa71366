#!/usr/bin/env bash
# The live stream read by clients that are not ours: Python `websockets` subscribes to every channel of
# `heapscan extract --live` and `mcap-ros2-support`'s decoder (generated from the advertised ros2msg schemas)
# decodes every message; the clouds are compared point for point with the PLY files of the same frames. Then the
# cost of streaming: FRAMES 640 x 480 RGB-D frames replayed from a RealSense-style recording as fast as they are
# processed, without --live, with one reading client, and with a reading client beside one that stopped reading;
# prints frames/s, compute and streaming latency (p50, p99), the frames each client got and lost. By hand:
#
#   bash ci/peers/live_stream.sh [WORK_DIR] [FRAMES=30] [MODEL=ci/segnet_parity/goldens/mmdet_cascade.pth]
set -euo pipefail
PEER_PACKAGES="websockets mcap mcap-ros2-support"
source "$(dirname "$0")/venv.sh"
frames="${2:-30}"
model="${3:-$root/ci/segnet_parity/goldens/mmdet_cascade.pth}"
[ -f "$work/rgbd.mcap" ] || "$hs" fixtures rgbd --out "$work/rgbd" --seed 7 --count "$frames" \
  --items-min 10 --items-max 10 --recording "$work/rgbd.mcap" >/dev/null
"$venv/bin/python" "$root/ci/peers/live_stream.py" "$hs" "$work" "$model"
