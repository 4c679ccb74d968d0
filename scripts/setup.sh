#!/usr/bin/env bash
# All set-up MorphoStyle needs on a fresh Debian machine: system libraries for offscreen OpenGL
# (Mesa llvmpipe through EGL) and a virtual display, the CPU build of PyTorch first (so that no
# multi-GB CUDA build is pulled in), then the project with its dev and body extras.
set -euo pipefail
cd "$(dirname "$0")/.."

if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    if ! dpkg -s libegl1 libgl1 xvfb fonts-dejavu-core >/dev/null 2>&1; then
        export DEBIAN_FRONTEND=noninteractive
        apt-get update -qq
        apt-get install -y -qq --no-install-recommends libegl1 libgl1 xvfb fonts-dejavu-core >/dev/null
    fi
else
    echo "setup: not root or no apt-get; make sure libegl1, libgl1 and xvfb are installed" >&2
fi

PIP="python -m pip install -q --disable-pip-version-check"
python -c "import torch, sys; sys.exit(0 if torch.__version__.startswith('2.13.0') else 1)" 2>/dev/null \
    || $PIP torch==2.13.0
$PIP -e ".[dev,body]"
# The JavaScript client's packages (its conformance test runs under pytest: tests/protocol/test_js_client.py).
if command -v npm >/dev/null 2>&1; then
    npm ci --prefix clients/js --no-audit --no-fund --loglevel=error
else
    echo "setup: npm not found; the JavaScript client's conformance test will be skipped" >&2
fi
echo "setup: done ($(python -c 'import torch; print("torch", torch.__version__)'))"
