#!/usr/bin/env bash
# Installs the Debian packages that heapscan needs to build and test, only those that are missing.
# Idempotent: a second run installs nothing. Runs `apt-get update` itself, once, when it has to install.
#
#   bash ci/setup-system.sh
set -euo pipefail

packages=(
  pkg-config        # finds system libraries for -sys crates
  clang             # the OpenCV bindings' generator parses headers with libclang
  libclang-dev
  libopencv-dev     # SIFT, robust two-view geometry, PnP, Canny and watershed baselines
  python3-venv      # ci/peers scripts make their own virtualenv
  python3-pip
  postgresql        # the service's tests run on PostgreSQL as well as SQLite (ci/with-services.sh)
  chromium          # the capture page and the dashboard are tested in a real browser
  chromium-driver   # ... driven through WebDriver
)

missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [ "${#missing[@]}" -eq 0 ]; then
  echo "setup-system: all ${#packages[@]} packages present"
  exit 0
fi

sudo_cmd=()
if [ "$(id -u)" -ne 0 ]; then sudo_cmd=(sudo); fi

echo "setup-system: installing ${missing[*]}"
"${sudo_cmd[@]}" apt-get update -qq
DEBIAN_FRONTEND=noninteractive "${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"

if ! command -v cargo >/dev/null 2>&1; then
  echo "setup-system: cargo not found; install the Rust toolchain (rustup) first" >&2
  exit 1
fi
echo "setup-system: done"
