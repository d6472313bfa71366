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
cargo build --release -q -p heapscan --manifest-path "$root/Cargo.toml"
target_dir="$(cargo metadata --format-version 1 --no-deps --manifest-path "$root/Cargo.toml" | "$venv/bin/python" -c 'import json,sys; print(json.load(sys.stdin)["target_directory"])')"
hs="$target_dir/release/heapscan"
