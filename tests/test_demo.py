"""``morphostyle demo`` as a user runs it: headless (no DISPLAY) it starts a worker, streams the
procedural performer through it and writes a clip within a time bound, a readable file showing two
figures (the blue input left of the orange output); bad options fail fast with the valid presets
listed; with a display (a real Xvfb) it opens the window, draws, and closes. Real subprocesses,
sockets, EGL and Xvfb; the untrained model (the same compute as the trained one)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest
from tests_helpers import clusters, needs_xvfb, xvfb

from morphostyle.viewer.live import INPUT_COLOR, OUTPUT_COLOR

TIME_BOUND_S = 120.0  # generous: 2 shared cores, a training job beside


def _run(args: list[str], env_extra: dict[str, str] | None = None, drop_display: bool = True,
         timeout: float = TIME_BOUND_S) -> tuple[subprocess.CompletedProcess, float]:
    env = dict(os.environ)
    if drop_display:
        env.pop("DISPLAY", None)
        env.pop("WAYLAND_DISPLAY", None)
    env.update(env_extra or {})
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "morphostyle", *args], capture_output=True, text=True,
                          timeout=timeout, env=env)
    return proc, time.monotonic() - t0


def test_demo_headless_writes_a_clip_of_two_figures_in_time(tmp_path):
    from PIL import Image

    out, still = tmp_path / "demo.gif", tmp_path / "demo.png"
    proc, took = _run(["demo", "--headless", "--seconds", "2", "--untrained", "--out", str(out), "--still",
                       str(still), "--width", "320", "--height", "180"])
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert took < TIME_BOUND_S
    assert f"wrote {out.resolve()}" in proc.stdout  # it says exactly where
    assert "40 frames" in proc.stdout and "latency p50" in proc.stdout
    with Image.open(out) as gif:
        assert gif.size == (320, 180) and gif.n_frames == 40
        gif.seek(gif.n_frames // 2)
        mid = np.asarray(gif.convert("RGB"))
    for img in (mid, np.asarray(Image.open(still).convert("RGB"))):
        blue, orange = clusters(img, INPUT_COLOR, tol=70), clusters(img, OUTPUT_COLOR, tol=70)
        assert len(blue) > 80 and len(orange) > 20, (len(blue), len(orange))
        assert np.median(blue[:, 0]) + 40 < np.median(orange[:, 0])  # two clusters, input on the left


def test_demo_headless_without_display_and_default_output(tmp_path):
    env = dict(os.environ)
    env.pop("DISPLAY", None)
    env.pop("WAYLAND_DISPLAY", None)
    p = subprocess.run([sys.executable, "-m", "morphostyle", "demo", "--seconds", "1", "--untrained", "--quiet",
                        "--width", "160", "--height", "96"], capture_output=True, text=True, timeout=TIME_BOUND_S,
                       env=env, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "no display (DISPLAY is not set)" in p.stdout
    written = [f for f in (tmp_path / ".cache").iterdir()]
    assert len(written) == 1 and written[0].stem == "demo" and written[0].stat().st_size > 1000
    assert str(written[0]) in p.stdout


@pytest.mark.parametrize("args, says", [
    (["--style", "grumpy"], "style presets: normal"),
    (["--body", "giraffe"], "body presets: neutral"),
    (["--alpha", "3"], "--alpha must be in [0, 2]"),
    (["--out", "clip.avi", "--headless"], "unknown output kind .avi"),
    (["--bvh", "no/such.bvh"], "no such file"),
])
def test_demo_bad_options_fail_fast_and_say_why(args, says, capsys):
    from morphostyle.cli import main

    t0 = time.monotonic()
    assert main(["demo", "--untrained", "--headless", *args]) == 1
    err = capsys.readouterr().err
    assert says in err and "Traceback" not in err
    assert time.monotonic() - t0 < 20.0


@needs_xvfb
def test_demo_window_under_xvfb():
    with xvfb() as disp:
        proc, took = _run(["demo", "--untrained", "--exit-after", "4", "--width", "640", "--height", "360"],
                          env_extra={"DISPLAY": disp}, drop_display=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "window open" in proc.stdout
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("demo: drew"))
    draws = int(line.split()[2])
    assert draws > 20, line
