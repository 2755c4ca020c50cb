# Sourced by scripts/test.sh: start a throw-away PostgreSQL server private to this run and
# export COMPASS_STUDIO_TEST_PG_URL for the records test; `pg_stop` stops it and removes its
# files (test.sh calls it from an EXIT trap, so it also runs when a step fails or on Ctrl-C).
# The cluster, its log and its Unix socket live in a new temporary directory, on a port that was
# free when the run started, with TCP off: two checkouts running tests at once cannot collide.
# As root the server runs as the postgres user. Without a server binary the test is skipped,
# and says why.
PG_BIN=$(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -n 1 || true)
PG_TMP=""
PG_RUN=""

pg_stop() {
    [ -n "$PG_TMP" ] || return 0
    if [ -f "$PG_TMP/data/postmaster.pid" ]; then
        $PG_RUN "$PG_BIN/pg_ctl" -D "$PG_TMP/data" -m fast -w stop >/dev/null 2>&1 || true
    fi
    rm -rf "$PG_TMP"
    echo "PostgreSQL stopped; $PG_TMP removed"
    PG_TMP=""
}

if [ -n "$PG_BIN" ] && [ -x "$PG_BIN/initdb" ]; then
    [ "$(id -u)" -eq 0 ] && PG_RUN="runuser -u postgres --"
    PG_TMP=$(mktemp -d /tmp/compass-studio-pg.XXXXXX)
    [ -z "$PG_RUN" ] || chown postgres "$PG_TMP"
    PG_PORT=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
    $PG_RUN "$PG_BIN/initdb" -D "$PG_TMP/data" -A trust -U postgres >/dev/null
    $PG_RUN "$PG_BIN/pg_ctl" -D "$PG_TMP/data" -l "$PG_TMP/log" -w \
        -o "-k $PG_TMP -c listen_addresses='' -p $PG_PORT" start >/dev/null
    export COMPASS_STUDIO_TEST_PG_URL="postgresql+psycopg2://postgres@/postgres?host=$PG_TMP&port=$PG_PORT"
    echo "PostgreSQL running: $COMPASS_STUDIO_TEST_PG_URL"
else
    echo "no PostgreSQL server binary: the PostgreSQL records test will be skipped"
fi
