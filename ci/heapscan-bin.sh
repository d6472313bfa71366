# Sourced by the ci/ scripts: builds heapscan in release and sets `hs` to the binary, wherever the target folder is.
root="${root:-$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)}"
cargo build --release -q -p heapscan --manifest-path "$root/Cargo.toml"
hs="$(cargo metadata --format-version 1 --no-deps --manifest-path "$root/Cargo.toml" | python3 -c 'import json,sys; print(json.load(sys.stdin)["target_directory"])')/release/heapscan"
