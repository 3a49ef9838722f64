#!/usr/bin/env bash
# Set up gsmap on a fresh machine: Debian packages, a .venv, torch first, then gsmap.
# Idempotent: re-running only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3

# open3d needs libusb at import time.
if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0; then
  if command -v apt-get >/dev/null 2>&1; then
    (apt-get update -qq && apt-get install -y -qq libusb-1.0-0) >/dev/null 2>&1 \
      || echo "setup: could not install libusb-1.0-0 (open3d needs it); continuing" >&2
  fi
fi

if [ ! -x "$VENV/bin/python" ]; then
  # torch with its CUDA libraries makes the environment about 7.5 GB; a full disk shows up
  # in pip as a broken download, so say it first.
  avail_kb=$(df -Pk . 2>/dev/null | awk 'NR == 2 {print $4}')
  if [ -n "$avail_kb" ] && [ "$avail_kb" -lt 9000000 ]; then
    echo "setup: only $((avail_kb / 1048576)) GB free in $(pwd); the environment needs about 8 GB: free some space first" >&2
  fi
  "$PY" -m venv "$VENV"
fi
PIP="$VENV/bin/python -m pip"
$PIP install -q --upgrade pip >/dev/null 2>&1 || true

# The registry connection can drop mid-download (a 64 MB wheel failed CI once): let pip retry and
# resume, and retry the whole install a few times before giving up.
PIP_NET_OPTS=(--retries 10)
if $PIP install --help 2>/dev/null | grep -q -- --resume-retries; then
  PIP_NET_OPTS+=(--resume-retries 30)
fi
pip_install() {
  local try
  for try in 1 2 3 4; do
    $PIP install -q "${PIP_NET_OPTS[@]}" -c scripts/constraints.txt -c scripts/lock.txt "$@" && return 0
    [ "$try" -lt 4 ] || break
    echo "setup: pip install failed (try $try of 4, most likely the network); retrying in $((try * 20)) s" >&2
    sleep $((try * 20))
  done
  echo "setup: pip install $* failed 4 times; check the connection to the package registry and re-run" >&2
  return 1
}
# torch first, in one command with torchvision, so nothing later swaps it.
if ! "$VENV/bin/python" -c "import torch, torchvision, sys; sys.exit(0 if torch.__version__.startswith('2.14.1') else 1)" 2>/dev/null; then
  pip_install torch==2.14.1 torchvision==0.29.1
fi
pip_install -e ".[test]"
"$VENV/bin/python" - <<'PY'
import torch
assert torch.__version__.startswith("2.14.1"), f"torch was swapped: {torch.__version__}"
print(f"setup: ok (torch {torch.__version__})")
PY
