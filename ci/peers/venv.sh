# Sourced by the ci/peers scripts: sets root, venv, work and hs (a release heapscan binary), making the
# virtualenv ci/peers/.venv and installing the PyPI packages named in $PEER_PACKAGES into it.
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
venv="$root/ci/peers/.venv"
work="${1:-$(mktemp -d)}"
mkdir -p "$work"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
# shellcheck disable=SC2086
"$venv/bin/pip" install --quiet --disable-pip-version-check $PEER_PACKAGES
source "$root/ci/heapscan-bin.sh"
