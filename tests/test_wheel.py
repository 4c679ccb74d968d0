"""A wheel that works: the built wheel, installed into a fresh virtual environment and used from another folder,
stylises a real clip with the shipped weights, turns text into a body and runs the demo; a missing weight is a
one-line error. The environment reuses this interpreter's installed dependencies (``--system-site-packages``:
torch and the rest are not downloaded again) but gets MorphoStyle only from the wheel, checked by where it
imports from."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
WALK = "bandai-namco/dataset-1/data.zip::data/dataset-1_walk_normal_001.bvh"


@pytest.fixture(scope="module")
def venv(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    # build from a copy of the source (a build in place would leave a build/ folder whose stale files a later
    # wheel could pick up)
    src = tmp / "src"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(".git", "build", "dist", "runs", ".cache", "node_modules",
                                                             "*.egg-info", "__pycache__", ".pytest_cache"))
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                            "-w", str(tmp / "dist"), str(src)], capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stderr[-3000:]
    wheel = next((tmp / "dist").glob("morphostyle-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    for need in ("morphostyle/model/weights/style.safetensors", "morphostyle/model/weights/backbone.safetensors",
                 "morphostyle/model/weights/presets.safetensors", "morphostyle/model/weights/text2shape.safetensors",
                 "morphostyle/model/eval/eval_set.json", "morphostyle/motion/assets/shape_model.npz",
                 "morphostyle/protocol/SPEC.md"):
        assert need in names, need
    assert not any("/ablations/" in n or "/sweeps/" in n for n in names)  # training-only extras stay out
    env_dir = tmp / "env"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(env_dir)], check=True, timeout=120)
    py = env_dir / "bin" / "python"
    inst = subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--disable-pip-version-check",
                           str(wheel)], capture_output=True, text=True, timeout=600)
    assert inst.returncode == 0, inst.stderr[-3000:]
    elsewhere = tmp / "elsewhere"
    elsewhere.mkdir()
    return py, elsewhere


def _run(py: Path, cwd: Path, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "MORPHOSTYLE_CACHE")}
    env.update(HF_HUB_OFFLINE="1", MORPHOSTYLE_CACHE=str(cwd / "cache"), OMP_WAIT_POLICY="PASSIVE")
    return subprocess.run([str(py), "-m", "morphostyle.cli", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)


def test_the_installed_package_imports_from_the_wheel(venv):
    py, cwd = venv
    out = subprocess.run([str(py), "-c", "import morphostyle, morphostyle.model.checkpoint as c; "
                          "print(morphostyle.__file__); print(c.WEIGHTS_DIR)"], cwd=cwd, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    where, weights = out.stdout.split()
    assert "site-packages" in where and str(REPO) not in where and str(REPO) not in weights


def test_stylize_a_real_clip_body_from_text_and_the_demo(venv, shared_data):
    py, cwd = venv
    r = _run(py, cwd, "stylize", f"{shared_data}/{WALK}", "--style", "elderly", "--body", "child",
             "--threads", "1", "-o", "out.bvh")
    assert r.returncode == 0, r.stderr[-3000:]
    assert (cwd / "out.bvh").stat().st_size > 10_000 and "30 fps" in r.stdout
    r = _run(py, cwd, "body", "from-text", "a 190 cm tall heavy man")
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr[-3000:]
    assert "190" in r.stdout
    r = _run(py, cwd, "demo", "--seconds", "2", "--out", "demo.gif", timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert (cwd / "demo.gif").stat().st_size > 1000 and "UNTRAINED" not in r.stdout + r.stderr
    assert not (cwd / "cache").exists() or all(p.is_relative_to(cwd) for p in (cwd / "cache").rglob("*"))


def test_a_missing_weight_is_one_line(venv, shared_data, tmp_path):
    py, cwd = venv
    empty = tmp_path / "no-weights"
    empty.mkdir()
    r = _run(py, cwd, "stylize", f"{shared_data}/{WALK}", "--style", "elderly", "--weights", str(empty),
             "-o", "x.bvh")
    assert r.returncode == 1 and "Traceback" not in r.stderr and "error" in r.stderr
