#!/usr/bin/env bash
# One entry point for a fresh machine. Idempotent: re-running skips what is already done.
#   ./dev.sh demo    set up, then run the main job (the demo on the synthetic world)
#   ./dev.sh test    set up (plus the test services' Debian packages: PostgreSQL, Chromium),
#                    then run the test suite
#   ./dev.sh setup   set up only
# Set-up = Debian packages the project needs, a virtual environment in .venv, the project
# installed into it in editable mode with all extras, torch pinned to 2.13.0 (CPU build).
set -euo pipefail
cd "$(dirname "$0")"
ROOT=$(pwd)
VENV="$ROOT/.venv"
PY=${PYTHON:-python3}
TORCH_PIN="torch==2.13.0"
APT_PACKAGES="libusb-1.0-0 libgomp1"

log() { printf '[dev.sh] %s\n' "$*" >&2; }

apt_step() {
  local missing=()
  for p in $APT_PACKAGES; do
    dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
  done
  [ ${#missing[@]} -eq 0 ] && return 0
  local sudo=""
  [ "$(id -u)" -ne 0 ] && sudo="sudo"
  log "installing Debian packages: ${missing[*]}"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
}

venv_step() {
  local stamp="$VENV/.cloudvision-setup"
  local want
  want=$(cat pyproject.toml setup.py dev.sh | sha256sum | cut -d' ' -f1)
  if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
    return 0
  fi
  if [ ! -x "$VENV/bin/python" ]; then
    log "creating virtual environment in .venv"
    "$PY" -m venv "$VENV"
  fi
  log "installing the project (this takes a few minutes the first time)"
  "$VENV/bin/python" -m pip install -q --upgrade pip setuptools wheel
  "$VENV/bin/python" -m pip install -q "$TORCH_PIN"
  "$VENV/bin/python" -m pip install -q -e ".[server,mapping,cloud,train,dev]" "$TORCH_PIN"
  echo "$want" > "$stamp"
}

setup() {
  local t0=$SECONDS
  apt_step
  venv_step
  log "set-up ready ($((SECONDS - t0)) s)"
}

cmd=${1:-}
shift || true
case "$cmd" in
  setup) setup ;;
  demo)  setup; exec "$VENV/bin/cloudvision" demo "$@" ;;
  test)  setup; scripts/services.sh install; exec "$VENV/bin/python" -m pytest "$@" ;;
  *) echo "usage: ./dev.sh {demo|test|setup} [args...]" >&2; exit 2 ;;
esac
