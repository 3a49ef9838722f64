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

[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
PIP="$VENV/bin/python -m pip"
$PIP install -q --upgrade pip >/dev/null 2>&1 || true
# torch first, in one command with torchvision, so nothing later swaps it.
if ! "$VENV/bin/python" -c "import torch, torchvision, sys; sys.exit(0 if torch.__version__.startswith('2.14.1') else 1)" 2>/dev/null; then
  $PIP install -q -c scripts/constraints.txt torch==2.14.1 torchvision==0.29.1
fi
$PIP install -q -c scripts/constraints.txt -e ".[test]"
"$VENV/bin/python" - <<'PY'
import torch
assert torch.__version__.startswith("2.14.1"), f"torch was swapped: {torch.__version__}"
print(f"setup: ok (torch {torch.__version__})")
PY
