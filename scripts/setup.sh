#!/usr/bin/env bash
# Set up everything marsprint needs on a fresh Debian machine with Python 3.11:
# system libraries (apt), a Redis server when none answers on 127.0.0.1:6379,
# and a virtualenv (.venv) with the pinned requirements.  Idempotent: re-runs are quick.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
SUDO=""
[ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null 2>&1 && SUDO="sudo"

apt_install() {
  # Install only what is missing, and update the package lists once.
  local missing=()
  for pkg in "$@"; do
    dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
  done
  [ ${#missing[@]} -eq 0 ] && return 0
  echo "setup: apt-get install ${missing[*]}" >&2
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
}

redis_answers() {
  "$PY" - <<'PYEOF' 2>/dev/null
import socket, sys
try:
    s = socket.create_connection(("127.0.0.1", 6379), timeout=1)
    s.sendall(b"PING\r\n")
    sys.exit(0 if s.recv(16).startswith(b"+PONG") else 1)
except OSError:
    sys.exit(1)
PYEOF
}

# open3d links libusb; libgl/libgomp are needed by opencv/open3d wheels on slim images.
apt_install libusb-1.0-0 libgomp1 libgl1 ca-certificates
"$PY" -c "import venv, ensurepip" 2>/dev/null || apt_install python3-venv
# Headless Chromium and its matching WebDriver for the web page's browser test (tests/web/).
apt_install chromium chromium-driver

# The service needs a Redis on 127.0.0.1:6379 (make up/demo); the end-to-end tests also start
# private redis-server processes on free ports, so the binary is wanted even when one answers.
if ! redis_answers || ! command -v redis-server >/dev/null 2>&1; then
  command -v redis-server >/dev/null 2>&1 || apt_install redis-server
fi

stamp=.venv/.stamp-requirements
want=$(cat requirements.txt pyproject.toml | sha256sum | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "setup: creating .venv with pinned requirements" >&2
  [ -x .venv/bin/python ] || "$PY" -m venv .venv
  # torch's CPU build ("+cpu") is on PyTorch's CPU wheel index, not PyPI: that index is added
  # unless a local wheel directory (pip's find-links) serves the pin, so such a machine stays offline.
  torch_index=()
  .venv/bin/python -m pip install -q --dry-run --ignore-installed --no-deps --no-index \
    "$(grep -i '^torch==' requirements.txt)" >/dev/null 2>&1 \
    || torch_index=(--extra-index-url "${MARSPRINT_TORCH_INDEX_URL:-https://download.pytorch.org/whl/cpu}")
  # This machine's pip config names local indexes that may be absent; their warnings are noise.
  .venv/bin/python -m pip install -q "${torch_index[@]}" -r requirements.txt 2> >(grep -v "is ignored: it is neither" >&2)
  # setuptools' editable-install deprecation chatter is shown only if the install fails.
  log=$(mktemp)
  .venv/bin/python -m pip install -q --no-deps --no-build-isolation -e . >"$log" 2>&1 || { cat "$log" >&2; exit 1; }
  rm -f "$log"
  echo "$want" > "$stamp"
fi
# Idempotent and quick when nothing is missing, so it runs every time (weights, --no-deps extras).
bash scripts/setup_extras.sh
bash scripts/build_web.sh
echo "setup: ok" >&2
