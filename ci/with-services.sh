#!/usr/bin/env bash
# Runs a command with the services heapscan's tests use: a private PostgreSQL server on a loopback port, made
# from Debian's postgresql package in a temporary folder, started before the command and stopped after it
# (whatever the command's exit). The command sees HEAPSCAN_TEST_POSTGRES, the URL of a user who may create
# databases; the service's tests make a fresh database each.
#
#   bash ci/with-services.sh cargo test --workspace
#
# Needs the package `postgresql` (ci/setup-system.sh installs it). As root, the server runs as the user
# `postgres` (PostgreSQL refuses to run as root).
set -euo pipefail

bin=$(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -1)
if [ -z "$bin" ] || [ ! -x "$bin/initdb" ]; then
  echo "with-services: PostgreSQL is not installed (bash ci/setup-system.sh installs it)" >&2
  exit 2
fi

work=$(mktemp -d /tmp/heapscan-pg.XXXXXX)
run_as=()
if [ "$(id -u)" -eq 0 ]; then
  chown postgres: "$work"
  run_as=(runuser -u postgres --)
fi
# A free port: the kernel picks one for a socket that is then closed.
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1]); s.close()')
password=heapscan-test

stop() {
  "${run_as[@]}" "$bin/pg_ctl" -D "$work/db" -m fast stop >/dev/null 2>&1 || true
  rm -rf "$work"
}
trap stop EXIT

printf '%s\n' "$password" > "$work/pw"
[ "${#run_as[@]}" -gt 0 ] && chown postgres: "$work/pw"
"${run_as[@]}" "$bin/initdb" -D "$work/db" -U heapscan --pwfile="$work/pw" -A scram-sha-256 >/dev/null
"${run_as[@]}" "$bin/pg_ctl" -D "$work/db" -l "$work/log" -w \
  -o "-c listen_addresses=127.0.0.1 -c port=$port -c unix_socket_directories=$work -c max_connections=300 -c fsync=off" \
  start >/dev/null
echo "with-services: PostgreSQL on 127.0.0.1:$port"

export HEAPSCAN_TEST_POSTGRES="postgres://heapscan:$password@127.0.0.1:$port/postgres"
set +e
"$@"
rc=$?
set -e
exit "$rc"
