#!/usr/bin/env bash
# Run a command beside a throwaway PostgreSQL server, for the tuner's distributed test.
#
#   scripts/with_postgres.sh make test
#
# Installs Debian's `postgresql` package when no server binaries are found (as root, as on CI),
# starts a cluster in a temporary folder on a free loopback port, exports
# CCFPG_TEST_POSTGRES_URL for the command, and removes the cluster when the command ends. Where
# no server can be started the command runs all the same, with CCFPG_TEST_POSTGRES_SKIP saying
# why, and the PostgreSQL test skips with that reason, unless CCFPG_REQUIRE_POSTGRES=1 (as
# .ci/run sets) makes it fail instead. A URL already set is used as it is.
set -uo pipefail

if [[ -n "${CCFPG_TEST_POSTGRES_URL:-}" || -n "${CCFPG_TEST_POSTGRES_SKIP:-}" ]]; then
    exec "$@"  # an outer call has set the server up already, or found that it cannot
fi

skip() {  # skip REASON COMMAND...
    local reason="$1"
    shift
    echo "with_postgres.sh: no PostgreSQL server: $reason" >&2
    export CCFPG_TEST_POSTGRES_SKIP="$reason"
    exec "$@"
}

server_bin() { ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -n 1; }

bin="$(server_bin)"
if [[ -z "$bin" ]]; then
    if [[ "$(id -u)" != 0 ]] || ! command -v apt-get >/dev/null; then
        skip "the postgresql package is not installed and this user cannot apt-get it" "$@"
    fi
    echo "with_postgres.sh: installing Debian's postgresql package" >&2
    log="$(mktemp)"
    if ! { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends postgresql; } >"$log" 2>&1; then
        tail -n 5 "$log" >&2
        skip "apt-get install postgresql failed (log: $log)" "$@"
    fi
    bin="$(server_bin)"
fi

# The server refuses to run as root: as root, the cluster belongs to the package's postgres user.
as_owner=()
if [[ "$(id -u)" == 0 ]]; then
    id postgres >/dev/null 2>&1 || useradd --system --no-create-home postgres
    as_owner=(runuser -u postgres --)
fi
dir="$(mktemp -d /tmp/ccfpg-postgres.XXXXXX)"
chmod 755 "$dir"
[[ ${#as_owner[@]} -gt 0 ]] && chown postgres "$dir"
port="$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"

stop() {
    "${as_owner[@]}" "$bin/pg_ctl" -D "$dir/data" -m immediate stop >/dev/null 2>&1
    rm -rf "$dir"
}
if ! "${as_owner[@]}" "$bin/initdb" -D "$dir/data" -A trust -U postgres -E UTF8 --no-sync >"$dir/initdb.log" 2>&1; then
    tail -n 5 "$dir/initdb.log" >&2
    skip "initdb failed" "$@"
fi
if ! "${as_owner[@]}" "$bin/pg_ctl" -D "$dir/data" -l "$dir/server.log" -w -t 60 \
    -o "-k $dir -c listen_addresses=127.0.0.1 -p $port -c fsync=off" start >/dev/null; then
    tail -n 5 "$dir/server.log" >&2
    stop
    skip "the server did not start" "$@"
fi
trap stop EXIT
if ! "$bin/createdb" -h 127.0.0.1 -p "$port" -U postgres ccfpg_test; then
    stop
    trap - EXIT
    skip "createdb failed" "$@"
fi
export CCFPG_TEST_POSTGRES_URL="postgresql://postgres@127.0.0.1:$port/ccfpg_test"
echo "with_postgres.sh: PostgreSQL $("$bin/postgres" --version | awk '{print $3}') on 127.0.0.1:$port" >&2
"$@"
status=$?
exit "$status"
