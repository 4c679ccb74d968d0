"""``runtime.native.bound_native_caches``: the serving process bounds oneDNN's primitive cache unless the
user chose a capacity, and the bound holds in a real process (``morphostyle serve`` sets it before its
first convolution; the memory it bounds is measured by ``scripts/rss_batch_shapes.py``, docs/runtime.md)."""

from __future__ import annotations

import os
import subprocess
import sys

from morphostyle.runtime import native


def test_sets_the_bound_unless_the_user_chose_one(monkeypatch):
    monkeypatch.delenv(native.ENV, raising=False)
    native.bound_native_caches()
    assert os.environ[native.ENV] == str(native.PRIMITIVE_CACHE)
    monkeypatch.setenv(native.ENV, "7")
    native.bound_native_caches()
    assert os.environ[native.ENV] == "7"


def test_the_serve_path_sets_it_before_torch_runs():
    """The runtime's stylizer factory (``serve``) bounds the cache before it loads any model."""
    code = ("import argparse, os; from morphostyle.runtime.cli import _stylizer; "
            "st = _stylizer(argparse.Namespace(threads=1, device='cpu', untrained=True)); "
            f"print(os.environ.get('{native.ENV}'))")
    env = {k: v for k, v in os.environ.items() if k != native.ENV}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == str(native.PRIMITIVE_CACHE)
