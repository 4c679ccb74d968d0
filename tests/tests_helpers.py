"""Tiny generated fixtures shared by tests (no data files)."""

from __future__ import annotations

import contextlib
import os
import select
import shutil
import subprocess
from collections.abc import Iterator

import numpy as np
import pytest

from morphostyle.runtime.synth import synthetic_walk as _walk


def synthetic_walk(frames: int = 200, fps: float = 20.0, speed: float = 1.2, turn: float = 0.2) -> np.ndarray:
    """A rhythmic walk-like motion on the canonical skeleton: (frames, 22, 3) float64 positions."""
    return _walk(frames, fps, speed, turn).astype(np.float64)


@contextlib.contextmanager
def xvfb(screen: str = "1024x768x24") -> Iterator[str]:
    """A fresh Xvfb on a free display number (Xvfb reports it through -displayfd); yields ':N'."""
    read_fd, write_fd = os.pipe()
    proc = subprocess.Popen(["Xvfb", "-displayfd", str(write_fd), "-screen", "0", screen, "-nolisten", "tcp"],
                            pass_fds=(write_fd,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write_fd)
    try:
        ready, _, _ = select.select([read_fd], [], [], 20.0)
        assert ready, "Xvfb did not report a display within 20 s"
        number = os.read(read_fd, 32).decode().strip()
        assert number.isdigit(), f"Xvfb reported {number!r}"
        yield f":{number}"
    finally:
        os.close(read_fd)
        proc.terminate()
        proc.wait(timeout=10)


needs_xvfb = pytest.mark.skipif(shutil.which("Xvfb") is None, reason="Xvfb is not installed (scripts/setup.sh does)")


def clusters(image: np.ndarray, color: tuple[float, float, float], tol: int = 60) -> np.ndarray:
    """(N, 2) pixel coordinates (x, y) close to an actor colour (its shaded body is near it)."""
    ref = np.asarray(color) * 255.0
    d = np.abs(image.astype(np.float64) - ref).max(-1)
    ys, xs = np.nonzero(d < tol)
    return np.stack([xs, ys], 1)
