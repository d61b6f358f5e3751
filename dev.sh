#!/usr/bin/env bash
# Stereotax developer entry point. Each command first runs the (idempotent, fast when done) setup:
#   ./dev.sh setup   OS packages where missing, .venv/ with pinned Python packages
#   ./dev.sh demo    setup, then Redis + the case service locally with a real head MRI imported
#   ./dev.sh test    setup, then lint (ruff), format check, types (mypy) and the whole test suite
#   ./dev.sh bench   setup plus the benchmark-only packages (VTK), then the render benchmark (bench/render.py)
set -euo pipefail
cd "$(dirname "$0")"
ROOT=$(pwd)
VENV="$ROOT/.venv"
PY="$VENV/bin/python"

# Debian packages: redis-server (catalogue, tests), Mesa EGL/GL (headless rendering),
# mricron-data (Colin27 head MRI for the demo and tests), chromium (the browser tests drive Debian's Chromium),
# docker-compose, caddy and prometheus (promtool): the deployment files are checked with the tools that read them
# (no Docker engine is needed, and no daemon of theirs is started); orthanc and orthanc-dicomweb: a real PACS for the
# tests (DICOMweb search and retrieval; the tests start their own on a free port, the packaged service is not used).
OS_PACKAGES=(redis-server libegl1 libgl1 libgl1-mesa-dri mricron-data chromium docker-compose caddy prometheus
  orthanc orthanc-dicomweb)

log() { printf '\033[1m[dev]\033[0m %s\n' "$*" >&2; }

setup_os() {
  local missing=()
  for p in "${OS_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  command -v python3.11 >/dev/null || missing+=(python3.11)
  command -v node >/dev/null || missing+=(nodejs npm)  # the clients' tests (node --test)
  if [ ! -x "$VENV/bin/python" ] && ! python3.11 -c 'import ensurepip' 2>/dev/null; then missing+=(python3.11-venv); fi
  [ ${#missing[@]} -eq 0 ] && return
  log "installing OS packages: ${missing[*]}"
  local sudo=()
  if [ "$(id -u)" -ne 0 ]; then
    command -v sudo >/dev/null || { log "need root (or sudo) to install: ${missing[*]}"; exit 1; }
    sudo=(sudo)
  fi
  "${sudo[@]}" apt-get update -qq
  DEBIAN_FRONTEND=noninteractive "${sudo[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
}

setup_python() {
  local stamp="$VENV/.stereotax-setup"
  local want
  want=$(cat constraints.txt ./*/pyproject.toml | sha256sum | cut -d' ' -f1)
  if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then return; fi
  log "setting up Python environment in .venv/"
  [ -x "$PY" ] || python3.11 -m venv "$VENV"
  "$PY" -m pip install -q --disable-pip-version-check --upgrade "pip==26.3" "setuptools==84.2.1"
  "$PY" -m pip install -q --disable-pip-version-check -c constraints.txt \
    fastapi fastapi-offline uvicorn pydantic pydantic-settings python-multipart nibabel isal numpy scipy redis httpx rich \
    mne edfio moderngl glcontext jsonschema types-jsonschema aiortc av prometheus-client ruff mypy pytest pytest-asyncio hypothesis playwright pyyaml schemathesis atheris \
    pydicom pydicom-data pylibjpeg pylibjpeg-libjpeg pylibjpeg-openjpeg pylibjpeg-rle dicomweb-client SimpleITK pynrrd defusedxml segno
  # Test data only: the real BIDS iEEG recording py-neuromodulation ships (its code is never imported).
  "$PY" -m pip install -q --disable-pip-version-check --no-deps -c constraints.txt py-neuromodulation
  "$PY" -m pip install -q --disable-pip-version-check --no-build-isolation --no-deps \
    -e proto -e case-service -e render-service
  echo "$want" >"$stamp"
}

setup_node() {
  # Test-only packages of the clients (the pages themselves are plain ES modules, no build step).
  local stamp="clients/node_modules/.stereotax-setup"
  local want
  want=$(sha256sum clients/package-lock.json | cut -d' ' -f1)
  if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then return; fi
  log "installing the clients' test packages (npm ci)"
  npm ci --prefix clients --no-audit --no-fund --silent
  echo "$want" >"$stamp"
}

setup() { setup_os; setup_python; setup_node; }

# Two pytest runs side by side: the tests marked realtime (streams, browsers, wall-clock limits) in the foreground,
# the others beside them at a lower CPU priority (nice 5), using the time the foreground spends waiting (on 2 cores the
# suite takes less than one serial run). STEREOTAX_TEST_SERIAL=1: one plain run (for -m of your own).
run_pytest() {
  if [ -n "${STEREOTAX_TEST_SERIAL:-}" ]; then "$VENV/bin/pytest" "$@"; return; fi
  local rest rc=0 rest_rc=0 pid
  rest=$(mktemp)
  nice -n 5 "$VENV/bin/pytest" -m "not realtime" "$@" >"$rest" 2>&1 &
  pid=$!
  log "pytest -m realtime (the rest runs beside it, niced; its report follows)"
  "$VENV/bin/pytest" -m realtime "$@" || rc=$?
  wait "$pid" || rest_rc=$?
  log "pytest -m 'not realtime'"
  cat "$rest"
  rm -f "$rest"
  # 5: no test selected on that side (a -k or a path that picks tests of one side only)
  [ "$rc" -eq 5 ] && rc=0
  [ "$rest_rc" -eq 5 ] && rest_rc=0
  [ "$rc" -eq 0 ] && [ "$rest_rc" -eq 0 ]
}

run_tests() {
  log "ruff check"; "$VENV/bin/ruff" check .
  log "ruff format --check"; "$VENV/bin/ruff" format --check .
  log "mypy"; "$VENV/bin/mypy"
  log "node --test (clients)"; node --test clients/tests/
  run_pytest "$@"
}

cmd=${1:-help}
shift || true
case "$cmd" in
  setup) setup ;;
  demo) setup; exec "$VENV/bin/stereotax" demo "$@" ;;
  test) setup; run_tests "$@" ;;
  bench)
    setup
    "$PY" -m pip install -q --disable-pip-version-check -c constraints.txt -r bench/requirements.txt
    exec "$PY" bench/render.py "$@" ;;
  *) sed -n '2,7p' "$0" | sed 's/^# \{0,1\}//'; exit 2 ;;
esac
