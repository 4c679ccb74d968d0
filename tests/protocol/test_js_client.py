"""The JavaScript client (``clients/js``, written from SPEC.md) passes its conformance test against a real worker.

Runs ``npm ci`` when ``clients/js/node_modules`` is missing, then ``node --test`` there, which starts
``python -m morphostyle.cli serve --untrained`` (this interpreter) on free loopback ports and checks
the handshake, streams on DEALER and SUB, mid-stream changes, every error code and the named rigs.
Skipped only when ``node`` is not installed.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

JS = Path(__file__).resolve().parents[2] / "clients" / "js"


def test_js_client_conformance():
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed: the JavaScript client's conformance test needs Node.js 18+")
    if not (JS / "node_modules").is_dir():
        npm = shutil.which("npm")
        assert npm is not None, "node is installed but npm is not: cannot install clients/js's packages"
        ci = subprocess.run([npm, "ci", "--no-audit", "--no-fund", "--loglevel=error"], cwd=JS,
                            capture_output=True, text=True, timeout=600)
        assert ci.returncode == 0, f"npm ci failed:\n{ci.stdout}\n{ci.stderr}"
    env = dict(os.environ, MORPHOSTYLE_PYTHON=sys.executable)
    run = subprocess.run([node, "--test", "test/"], cwd=JS, capture_output=True, text=True, timeout=900, env=env)
    assert run.returncode == 0, f"node --test failed:\n{run.stdout[-8000:]}\n{run.stderr[-4000:]}"
    assert "# fail 0" in run.stdout
