#!/usr/bin/env bash
# Install what `deri` needs on a Debian machine that has only Python: the system libraries, a venv,
# the CPU torch wheel when there is no NVIDIA GPU, and the package itself. Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
VENV=${VENV:-.venv}
# libusb for pyrealsense2; libegl1/libgl1 for MuJoCo's offscreen EGL rendering (Mesa on CPU machines).
SYSTEM_PACKAGES="libusb-1.0-0 libegl1 libgl1"

missing=""
for pkg in $SYSTEM_PACKAGES; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing="$missing $pkg"
done
if ! "$PYTHON" -c "import ensurepip, venv" 2>/dev/null; then
  missing="$missing python3-venv"
fi
if [ -n "$missing" ]; then
  echo "setup: installing system packages:$missing"
  SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq $missing >/dev/null
fi

if [ ! -x "$VENV/bin/python" ]; then
  echo "setup: creating $VENV"
  "$PYTHON" -m venv "$VENV"
fi

# A bare `torch` from the registry is a multi-GB CUDA build; without a GPU take the CPU wheel first.
if ! "$VENV/bin/python" -c "import torch" 2>/dev/null; then
  if command -v nvidia-smi >/dev/null 2>&1; then
    echo "setup: NVIDIA GPU found, installing torch with CUDA"
    "$VENV/bin/pip" install -q "torch>=2.3"
  else
    echo "setup: no GPU, installing the CPU torch wheel"
    "$VENV/bin/pip" install -q "${TORCH_CPU_SPEC:-torch==2.13.0}"
  fi
fi

echo "setup: installing deri and its dependencies"
"$VENV/bin/pip" install -q -e ".[test]"
