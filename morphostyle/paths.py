"""Where MorphoStyle reads and writes user state: the data root, the cache, training runs.

One place for every default path (every command's ``--root``/``--cache``/``--out`` overrides these):

* **Data root** (the real motion data, read-only): ``$MORPHOSTYLE_DATA``, else ``../shared/data``
  beside a source checkout, else ``./data``.
* **Cache** (clip cache, shape-pair pool, caption embeddings, evaluation judges; rebuilt on demand):
  ``$MORPHOSTYLE_CACHE``, else ``<checkout>/.cache`` in a source checkout, else
  ``~/.cache/morphostyle``.
* **Runs** (training run folders, reports): ``$MORPHOSTYLE_RUNS``, else ``<checkout>/runs``, else
  ``./runs``.

A *source checkout* is the folder above this package when it holds ``pyproject.toml`` (an editable
install or a clone run in place). Nothing is ever written inside an installed package: package data
(weights, rig maps, assets, the evaluation set) is read next to the module that owns it.
This is a leaf module: every package may import it.
"""

from __future__ import annotations

import os
from pathlib import Path

_HERE = Path(__file__).resolve().parent


def checkout() -> Path | None:
    """The source checkout this package runs from, or None for an installed package."""
    root = _HERE.parent
    return root if (root / "pyproject.toml").is_file() and (root / "morphostyle").is_dir() else None


def data_root() -> Path:
    """The motion data folder (``$MORPHOSTYLE_DATA``, ``../shared/data`` beside a checkout, ``./data``)."""
    env = os.environ.get("MORPHOSTYLE_DATA")
    if env:
        return Path(env)
    co = checkout()
    if co is not None and (co.parent / "shared" / "data").is_dir():
        return co.parent / "shared" / "data"
    return Path("data")


def cache_dir(*parts: str) -> Path:
    """A folder of the cache: ``cache_dir("clips")``, ``cache_dir("pairs")``, ``cache_dir("captions")``."""
    env = os.environ.get("MORPHOSTYLE_CACHE")
    if env:
        base = Path(env)
    else:
        co = checkout()
        base = co / ".cache" if co is not None else Path.home() / ".cache" / "morphostyle"
    return base.joinpath(*parts)


def runs_dir(*parts: str) -> Path:
    """A folder for training runs and reports (``$MORPHOSTYLE_RUNS``, ``<checkout>/runs``, ``./runs``)."""
    env = os.environ.get("MORPHOSTYLE_RUNS")
    if env:
        base = Path(env)
    else:
        co = checkout()
        base = co / "runs" if co is not None else Path("runs")
    return base.joinpath(*parts)
