#!/usr/bin/env bash
# Test services for the scale-out tests (tests/deploy) and for trying the cloud store locally.
#
#   scripts/services.sh install        Debian packages: postgresql, chromium, chromium-driver,
#                                      nginx-light (only the missing ones; idempotent)
#   scripts/services.sh start [DIR]    PostgreSQL (temp cluster, loopback port, non-root) and
#                                      moto's S3 server (loopback) with their state in DIR;
#                                      writes DIR/env.sh (CLOUDVISION_DATABASE_URL, ...)
#   scripts/services.sh stop [DIR]     stop both and remove DIR
#   scripts/services.sh env [DIR]      print DIR/env.sh
#
# DIR defaults to $CLOUDVISION_SERVICES_DIR or /tmp/cloudvision-services. Exit status 3 means
# the PostgreSQL binaries are missing (run `install` first).
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
PY=${PYTHON:-$ROOT/.venv/bin/python}
APT_PACKAGES="postgresql chromium chromium-driver nginx-light"
DIR=${2:-${CLOUDVISION_SERVICES_DIR:-/tmp/cloudvision-services}}

log() { printf '[services.sh] %s\n' "$*" >&2; }

as_root() { if [ "$(id -u)" -eq 0 ]; then "$@"; else sudo "$@"; fi; }

install() {
  local missing=()
  for p in $APT_PACKAGES; do
    dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
  done
  if [ ${#missing[@]} -eq 0 ]; then
    log "Debian packages present: $APT_PACKAGES"
    return 0
  fi
  log "installing Debian packages: ${missing[*]}"
  as_root apt-get update -qq
  DEBIAN_FRONTEND=noninteractive as_root apt-get install -y -qq --no-install-recommends \
    "${missing[@]}" >/dev/null
}

pg_bin() {
  local d
  for d in $(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V -r); do
    [ -x "$d/initdb" ] && [ -x "$d/pg_ctl" ] && { echo "$d"; return 0; }
  done
  return 1
}

free_port() {
  "$PY" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

# run a command as the cluster's (non-root) user
as_pg() {
  if [ "$(id -u)" -eq 0 ]; then
    runuser -u "$PG_USER" -- "$@"
  else
    "$@"
  fi
}

wait_for() {  # wait_for SECONDS COMMAND...
  local limit=$1; shift
  local t0=$SECONDS
  until "$@" >/dev/null 2>&1; do
    [ $((SECONDS - t0)) -ge "$limit" ] && return 1
    sleep 0.2
  done
}

start() {
  local bin
  if ! bin=$(pg_bin); then
    log "PostgreSQL binaries not found under /usr/lib/postgresql/*/bin (run: $0 install)"
    exit 3
  fi
  if [ -f "$DIR/env.sh" ]; then
    log "already started in $DIR"
    cat "$DIR/env.sh"
    return 0
  fi
  mkdir -p "$DIR"
  PG_USER=$(id -un)
  if [ "$(id -u)" -eq 0 ]; then
    PG_USER=postgres  # initdb refuses root; the Debian package creates this user
    id "$PG_USER" >/dev/null 2>&1 || useradd --system --no-create-home "$PG_USER"
  fi
  # the cluster lives in its own folder owned by the cluster's user (DIR may sit below a
  # folder that user cannot enter, e.g. pytest's private temp folders)
  local pgroot pgdata pgport s3port password
  pgroot=$(mktemp -d "${TMPDIR:-/tmp}/cloudvision-pg.XXXXXX")
  echo "$pgroot" > "$DIR/pgroot"
  pgdata="$pgroot/data"
  pgport=$(free_port)
  s3port=$(free_port)
  password=$("$PY" -c 'import secrets; print(secrets.token_hex(12))')
  mkdir -p "$pgdata" "$pgroot/run"
  printf '%s\n' "$password" > "$pgroot/pwfile"
  [ "$(id -u)" -eq 0 ] && chown -R "$PG_USER" "$pgroot"
  as_pg "$bin/initdb" -D "$pgdata" -U cloudvision --pwfile="$pgroot/pwfile" -A scram-sha-256 \
    -E UTF8 --no-locale >"$DIR/initdb.log" 2>&1 || { cat "$DIR/initdb.log" >&2; exit 1; }
  rm -f "$pgroot/pwfile"
  as_pg "$bin/pg_ctl" -D "$pgdata" -l "$pgroot/run/postgres.log" -w -t 30 \
    -o "-c listen_addresses=127.0.0.1 -p $pgport -k $pgroot/run -c fsync=off -c max_connections=300" \
    start >/dev/null || { cat "$pgroot/run/postgres.log" >&2; exit 1; }
  PGPASSWORD=$password "$bin/psql" -h 127.0.0.1 -p "$pgport" -U cloudvision -d postgres -qAt \
    -c "CREATE DATABASE cloudvision" >/dev/null

  # moto's S3 server, detached from this shell (its pid in DIR/moto.pid)
  setsid "$PY" -m moto.server -H 127.0.0.1 -p "$s3port" >"$DIR/moto.log" 2>&1 < /dev/null &
  echo $! > "$DIR/moto.pid"
  if ! wait_for 30 "$PY" -c "import urllib.request as u; u.urlopen('http://127.0.0.1:$s3port/moto-api/', timeout=1)"; then
    log "moto server did not answer on port $s3port"; cat "$DIR/moto.log" >&2; stop; exit 1
  fi
  cat > "$DIR/env.sh" <<EOF
export CLOUDVISION_DATABASE_URL='postgresql://cloudvision:$password@127.0.0.1:$pgport/cloudvision'
export CLOUDVISION_S3_ENDPOINT_URL='http://127.0.0.1:$s3port'
export CLOUDVISION_S3_BUCKET='cloudvision-maps'
export AWS_ACCESS_KEY_ID='testing'
export AWS_SECRET_ACCESS_KEY='testing'
export AWS_DEFAULT_REGION='us-east-1'
export CLOUDVISION_PG_BIN='$bin'
EOF
  log "PostgreSQL on 127.0.0.1:$pgport, moto S3 on 127.0.0.1:$s3port (state in $DIR)"
  cat "$DIR/env.sh"
}

stop() {
  [ -d "$DIR" ] || return 0
  local bin
  local pgroot=""
  [ -f "$DIR/pgroot" ] && pgroot=$(cat "$DIR/pgroot")
  if [ -n "$pgroot" ] && [ -d "$pgroot/data" ] && bin=$(pg_bin); then
    PG_USER=$(stat -c %U "$pgroot/data")
    as_pg "$bin/pg_ctl" -D "$pgroot/data" -m fast -w -t 20 stop >/dev/null 2>&1 || true
  fi
  case "$pgroot" in */cloudvision-pg.*) rm -rf "$pgroot" ;; esac
  if [ -f "$DIR/moto.pid" ]; then
    local pid
    pid=$(cat "$DIR/moto.pid")
    kill "$pid" 2>/dev/null || true
    for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
    kill -9 "$pid" 2>/dev/null || true
  fi
  rm -rf "$DIR"
  log "stopped and removed $DIR"
}

case "${1:-}" in
  install) install ;;
  start) start ;;
  stop) stop ;;
  env) cat "$DIR/env.sh" ;;
  *) echo "usage: $0 {install|start|stop|env} [DIR]" >&2; exit 2 ;;
esac
