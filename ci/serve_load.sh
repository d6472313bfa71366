#!/usr/bin/env bash
# Load on `heapscan serve`, on loopback only, bounded: release builds, a private PostgreSQL (ci/with-services.sh).
#
#   bash ci/serve_load.sh [WORK] [SUBMISSIONS=200] [HEAPS=30] [WORKERS=3]
#
# 1. SUBMISSIONS concurrent submissions of 8 small photos (160 x 120) to a server with no worker, on SQLite and
#    on PostgreSQL: heaps made (must equal SUBMISSIONS), acceptance latency p50 / p99; then status reads per
#    second (16 clients, 10 s).
# 2. WORKERS `heapscan worker` processes on one PostgreSQL drain a queue of HEAPS heaps (480 x 360 photos of five
#    fixture heaps with a marker): the wall time, and every heap measured exactly once (one attempt each, one
#    "measured" line in all the workers' logs together).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -z "${HEAPSCAN_TEST_POSTGRES:-}" ]; then
  exec bash ci/with-services.sh bash "$0" "$@"
fi
work="${1:-$(mktemp -d)}"
submissions="${2:-200}"
heaps="${3:-30}"
workers="${4:-3}"
mkdir -p "$work"
target="${CARGO_TARGET_DIR:-target}"
cargo build --release -q -p heapscan
cargo build --release -q -p heapscan-serve --example load
hs="$target/release/heapscan"
load="$target/release/examples/load"

"$hs" fixtures heap --out "$work/small" --seed 11 --width 160 --height 120 >/dev/null
for s in 1 2 3 4 5; do
  [ -d "$work/heap$s" ] || "$hs" fixtures heap --out "$work/heap$s" --seed "$s" --width 480 --height 360 >/dev/null
done

pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; }
trap cleanup EXIT

# Starts a server in the background; sets $base.
start_server() { # DATA DATABASE WORKERS LOG
  local db=()
  [ -n "$2" ] && db=(--database "$2")
  "$hs" serve --data "$1" "${db[@]}" --listen 127.0.0.1:0 --workers "$3" \
    --submissions-per-minute 1000000 --submission-burst 100000 >/dev/null 2>"$4" &
  pids+=($!)
  for _ in $(seq 100); do
    base=$(grep -o 'listening on http://[0-9.:]*' "$4" | head -1 | sed 's/listening on //') && [ -n "$base" ] && return 0
    sleep 0.1
  done
  echo "serve_load: the server did not start: $(tail -5 "$4")" >&2
  exit 1
}

new_pg() { # NAME -> URL
  python3 - "$HEAPSCAN_TEST_POSTGRES" "$1" <<'PY'
import sys
admin, name = sys.argv[1], sys.argv[2]
print(admin.rsplit("/", 1)[0] + "/" + name)
PY
}

echo "== $submissions concurrent submissions, then status reads"
for backend in sqlite postgres; do
  data="$work/load-$backend"
  rm -rf "$data"
  url=""
  if [ "$backend" = postgres ]; then
    name="hs_load_$(date +%s%N)"
    psql "$HEAPSCAN_TEST_POSTGRES" -qc "CREATE DATABASE $name" >/dev/null
    url=$(new_pg "$name")
  fi
  start_server "$data" "$url" 0 "$work/serve-$backend.log"
  echo "-- $backend"
  "$load" submit "$base" "$work/small/images" "$submissions"
  "$load" reads "$base" 10 16
  kill "${pids[-1]}"; wait "${pids[-1]}" 2>/dev/null || true
done

echo "== $workers worker processes on one PostgreSQL drain $heaps heaps"
name="hs_drain_$(date +%s%N)"
psql "$HEAPSCAN_TEST_POSTGRES" -qc "CREATE DATABASE $name" >/dev/null
url=$(new_pg "$name")
data="$work/drain"
rm -rf "$data"
start_server "$data" "$url" 0 "$work/drain-serve.log"
for k in $(seq "$workers"); do
  "$hs" worker --database "$url" --data "$data" --marker-size 0.25 --poll 0.2 --dense-size 320 \
    >/dev/null 2>"$work/worker-$k.log" &
  pids+=($!)
done
"$load" drain "$base" "$heaps" "$work"/heap{1,2,3,4,5}/images > "$work/drain.txt"
head -1 "$work/drain.txt"
measured=$(cat "$work"/worker-*.log | grep -c '"message":"measured"' || true)
distinct=$(cat "$work"/worker-*.log | grep '"message":"measured"' | grep -o '"heap":"[0-9a-f]*"' | sort -u | wc -l)
per_worker=$(for k in $(seq "$workers"); do grep -c '"message":"measured"' "$work/worker-$k.log" || true; done | paste -sd/)
echo "measured lines in the workers' logs: $measured for $distinct distinct heaps (per worker: $per_worker)"
if [ "$measured" -ne "$distinct" ]; then
  echo "serve_load: a heap was measured twice" >&2
  exit 1
fi
