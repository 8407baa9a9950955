#!/usr/bin/env bash
# Set up .venv for dsg-env on a fresh machine: Debian's libusb for open3d, torch (the CPU wheel) first,
# then the package with its extras. Idempotent: re-running only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3}
EXTRAS=${EXTRAS:-dev,models,rl,thor}

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
    echo "[setup] installing Debian's libusb-1.0-0 (needed by open3d)"
    SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq && $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
fi

[ -x "$VENV/bin/python" ] || "$PYTHON" -m venv "$VENV"
PIP="$VENV/bin/python -m pip"
if ! "$VENV/bin/python" -c "import torch" 2>/dev/null; then
    echo "[setup] installing torch==2.13.0 (CPU) before anything that depends on torch"
    $PIP install -q "torch==2.13.0"
fi
stamp="$VENV/.dsg-installed"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
    echo "[setup] installing dsg-env[$EXTRAS]"
    $PIP install -q -e ".[$EXTRAS]"
    touch "$stamp"
fi
