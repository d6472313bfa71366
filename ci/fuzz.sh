#!/usr/bin/env bash
# Coverage-guided fuzzing of heapscan's readers: one cargo-fuzz (libFuzzer) target per reader under fuzz/,
# seeded from files that `heapscan fixtures` writes and from ci/fuzz_seeds.py. Runs on stable Rust
# (`--sanitizer none`: Rust's own checks find the panics, aborts and hangs this looks for).
#
#   bash ci/fuzz.sh [RUNS] [TARGET...]
#
# RUNS: executions per target (default 20000: what .ci/run spends, a few seconds each); by hand 1000000.
# TARGETs: names under fuzz/fuzz_targets (default: all). Prints, per target, the executions, their rate, the
# coverage reached and the result; exits 1 when any target crashed, leaked past the memory limit or hung, with
# the input that did it kept under $FUZZ_WORK/artifacts/<target>/ (reproduce: `cargo fuzz run -s none
# --fuzz-dir fuzz TARGET FILE`).
#
# FUZZ_WORK: folder for seeds, corpora and artifacts (default: a new temporary one);
# FUZZ_TARGET_DIR: cargo's target folder for the instrumented build (default: under FUZZ_WORK).
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"

runs="${1:-20000}"
shift || true
if ! [[ "$runs" =~ ^[0-9]+$ ]] || [ "$runs" -eq 0 ]; then
  echo "fuzz.sh: RUNS must be a positive number of executions, got '$runs'" >&2
  exit 2
fi
all=()
for f in fuzz/fuzz_targets/*.rs; do all+=("$(basename "$f" .rs)"); done
targets=("$@")
[ "${#targets[@]}" -gt 0 ] || targets=("${all[@]}")
for t in "${targets[@]}"; do
  [ -f "fuzz/fuzz_targets/$t.rs" ] || { echo "fuzz.sh: no target '$t' (have: ${all[*]})" >&2; exit 2; }
done

work="${FUZZ_WORK:-$(mktemp -d)}"
mkdir -p "$work"
target_dir="${FUZZ_TARGET_DIR:-$work/target}"

if ! cargo fuzz --version >/dev/null 2>&1; then
  echo "fuzz.sh: installing cargo-fuzz"
  cargo install cargo-fuzz --version 0.13.2 --locked -q
fi

# Seeds: small files of every kind, so that each execution is quick.
seeds="$work/seeds"
rm -rf "$seeds"
mkdir -p "$seeds"
python3 ci/fuzz_seeds.py "$seeds"
# The binary `cargo test --workspace` built (.ci/run runs this after the tests); built here only when missing:
# `cargo build -p heapscan` resolves other features than the workspace's tests and would rebuild much of the tree.
hs=target/debug/heapscan
[ -n "${CARGO_TARGET_DIR:-}" ] && hs="$CARGO_TARGET_DIR/debug/heapscan"
[ -x "$hs" ] || cargo build -q -p heapscan
fx="$work/fixtures"
rm -rf "$fx"
"$hs" fixtures shapes --out "$fx/shapes" --points 200 >/dev/null
"$hs" fixtures rgbd --out "$fx/rgbd" --count 1 --width 64 --height 48 >/dev/null
"$hs" fixtures heap --out "$fx/heap" --width 160 --height 120 >/dev/null
scene=$(ls -d "$fx/rgbd"/scene_* | head -1)
seed() { mkdir -p "$seeds/$1"; cp "$2" "$seeds/$1/${3:-$(basename "$2")}"; }
seed ply_cloud "$fx/shapes/sphere_cloud.ply"
"$hs" convert "$fx/shapes/sphere_cloud.ply" "$work/ascii.ply" --ascii >/dev/null && seed ply_cloud "$work/ascii.ply"
"$hs" convert "$fx/shapes/sphere_cloud.ply" "$work/cloud.pcd" >/dev/null && seed pcd_cloud "$work/cloud.pcd"
"$hs" convert "$fx/shapes/sphere_cloud.ply" "$work/ascii.pcd" --ascii >/dev/null && seed pcd_cloud "$work/ascii.pcd"
seed mesh_ply "$fx/shapes/box.ply"
for ext in obj stl off; do
  "$hs" measure --mesh "$fx/shapes/box.ply" --out "$work/box.$ext" >/dev/null
  seed "mesh_$ext" "$work/box.$ext"
done
seed depth_png "$scene/depth.png"
seed label_png "$scene/labels.png"
seed intrinsics_json "$scene/intrinsics.json"
seed coco "$fx/rgbd/coco.json"
mkdir -p "$seeds/colmap_text"
{ cat "$fx/heap/truth/cameras.txt"; printf '\n----\n'; cat "$fx/heap/truth/images.txt"; printf '\n----\n'
  cat "$fx/heap/truth/points3D.txt"; } > "$seeds/colmap_text/model.txt"
seed photo_exif "$(ls "$fx/heap/images"/*.jpg | head -1)"

echo "fuzz.sh: building the instrumented targets"
# `cargo fuzz build` takes one target or builds them all.
one=()
[ "${#targets[@]}" -eq 1 ] && one=("${targets[0]}")
cargo fuzz build -s none --fuzz-dir fuzz --target-dir "$target_dir" "${one[@]}"

failed=()
printf '%-16s %10s %9s %7s %s\n' target execs exec/s cov result
for t in "${targets[@]}"; do
  corpus="$work/corpus/$t"
  artifacts="$work/artifacts/$t/"
  mkdir -p "$corpus" "$artifacts"
  [ -d "$seeds/$t" ] && cp "$seeds/$t"/* "$corpus/"
  log="$work/$t.log"
  # -seed fixes libFuzzer's mutations; -rss_limit_mb and -malloc_limit_mb make an allocation past 2 GiB a
  # failure; -timeout makes an input that takes over 10 s a hang.
  if cargo fuzz run -s none --fuzz-dir fuzz --target-dir "$target_dir" "$t" "$corpus" -- \
      -runs="$runs" -seed=1 -max_len=65536 -rss_limit_mb=2048 -malloc_limit_mb=2048 -timeout=10 \
      -artifact_prefix="$artifacts" -print_final_stats=1 >"$log" 2>&1; then
    result=ok
  else
    result="FAILED (log $log, input in $artifacts)"
    failed+=("$t")
  fi
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo 0)
  rate=$(grep -o 'stat::average_exec_per_sec: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo 0)
  cov=$(grep -o 'cov: [0-9]*' "$log" | tail -1 | grep -o '[0-9]*' || echo 0)
  printf '%-16s %10s %9s %7s %s\n' "$t" "$execs" "$rate" "$cov" "$result"
done

if [ "${#failed[@]}" -gt 0 ]; then
  echo "fuzz.sh: ${#failed[@]} target(s) failed: ${failed[*]}" >&2
  for t in "${failed[@]}"; do tail -30 "$work/$t.log" >&2; done
  exit 1
fi
echo "fuzz.sh: ${#targets[@]} targets, $runs executions each: no crash, abort or hang"
