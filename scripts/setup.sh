#!/usr/bin/env bash
# Set up ObjectFusion in ./.venv on a fresh machine.
#   bash scripts/setup.sh          the package and its runtime dependencies
#   bash scripts/setup.sh --test   also what the test suite needs (pytest, evo, nbclient, Chromium,
#                                  node with gltf-validator and model-viewer in .tools/)
set -euo pipefail
cd "$(dirname "$0")/.."

with_test=0
[ "${1:-}" = "--test" ] && with_test=1

have_lib() { ldconfig -p 2>/dev/null | grep -q "$1"; }
apt_install() {
  # Installs Debian packages when we are root with apt; otherwise says exactly what is missing.
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    apt-get update -qq >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null
  else
    echo "setup: missing system packages: $* (Debian/Ubuntu: sudo apt-get install $*)" >&2
    exit 1
  fi
}

# open3d's wheel links against libusb-1.0; without it 'import open3d' fails.
have_lib libusb-1.0.so.0 || apt_install libusb-1.0-0

PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# torch first, pinned to a release that the project's range admits: on machines that keep a CPU
# build of it locally this takes that build instead of a multi-gigabyte CUDA download.
.venv/bin/python -c "import torch" 2>/dev/null || .venv/bin/python -m pip install -q "torch==2.13.0"
if [ "$with_test" = 1 ]; then
  .venv/bin/python -m pip install -q -e ".[test]"
  # The viewer's browser test drives Debian's Chromium; never a downloaded browser.
  { command -v chromium && command -v chromedriver; } >/dev/null 2>&1 || apt_install chromium chromium-driver
  # The export tests' real glTF clients: Khronos glTF-Validator and Google's <model-viewer>, npm
  # packages in .tools/node_modules (git-ignored), run by Debian's node.
  { command -v node && command -v npm; } >/dev/null 2>&1 || apt_install nodejs npm
  if [ ! -d .tools/node_modules/gltf-validator ] || [ ! -d .tools/node_modules/@google/model-viewer ]; then
    mkdir -p .tools
    npm install --prefix .tools --no-audit --no-fund --loglevel=error \
      gltf-validator@2.0.0-dev.3.10 @google/model-viewer@4.4.0 >/dev/null
  fi
else
  .venv/bin/python -m pip install -q -e .
fi
.venv/bin/python -c "import open3d, torch, onnxruntime" >/dev/null
echo "setup: ready (.venv)"
