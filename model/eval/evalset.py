"""The evaluation set and the settings of one evaluation run.

The **evaluation set** (``model/eval/eval_set.json``, clip ids and preset names only) is drawn once from the
test split with a fixed seed (``draw_eval_set``): a content clip uniformly among the labelled test clips, a
style reference uniformly among the labelled test clips of *another* style and another content (so copying
the reference scores low on content), and a body dealt round-robin over the presets neutral, thin, heavy,
tall, child (so each preset holds a fifth: the per-preset table). ``load_eval_set`` reads it back against a
clip cache; ``EvalConfig`` holds every setting of a run (``quick_config``: the smoke-test subset).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from morphostyle.canonical import ALPHA_DEFAULT, CHUNK
from morphostyle.errors import DataError
from morphostyle.motion.data.labels import CONTENTS, STYLES
from morphostyle.paths import cache_dir, checkout

EVAL_SET = Path(__file__).resolve().parent / "eval_set.json"
REPO = checkout() or Path.cwd()  # paths in the report are shown relative to this
PRESETS = ("neutral", "thin", "heavy", "tall", "child")
SWAP_BODIES = ("neutral", "thin", "heavy", "short", "tall", "child")


@dataclass(frozen=True)
class EvalConfig:
    """Settings of one evaluation run."""

    set_path: str = str(EVAL_SET)
    cache: str = str(cache_dir("clips"))
    pairs: str = str(cache_dir("pairs"))
    alpha: float = ALPHA_DEFAULT  # MorphoStyle's main row (the eval command sets the checkpoint's default)
    alphas: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0, 1.5)
    n_triplets: int = 0  # 0 = every triplet of the set
    n_swap: int = 60  # triplets of the beta-swap subset (run on SWAP_BODIES)
    window: int = CHUNK  # feature rows per input (one chunk)
    lco_folds: int = 3
    lco_steps: int = 1500  # steps of each leave-content-out classifier B
    judge_clip_limit: int = 0  # 0 = every labelled train clip trains the judges
    judge_cache: str = str(cache_dir("eval-judges"))  # trained LCO judges are kept here ("" = never)
    seed: int = 0
    batch: int = 32  # windows per forward pass
    threads: int = 1
    progress: bool = True
    ablations: tuple[tuple[str, str], ...] = ()  # (name, weights folder) of ablation checkpoints to add as rows
    references: str = ""  # folder of BVH style references (cross-dataset), with label_map
    label_map: str = ""  # JSON or TOML file: BVH file name (relative to references) -> style label


def quick_config(cfg: EvalConfig) -> EvalConfig:
    """The smoke-test subset: 32 triplets, 4 in the swap set, short judge training on few clips."""
    from dataclasses import replace

    return replace(cfg, n_triplets=32, n_swap=4, lco_steps=10, judge_clip_limit=12)


@dataclass(frozen=True)
class Triplet:
    content: str  # clip id of the content clip
    style: str  # clip id of the style reference
    body: str  # body preset name


def labelled(clips: list[dict]) -> list[dict]:
    """The clips with a known content and style label."""
    return [c for c in clips if c.get("content") in CONTENTS and c.get("style") in STYLES]


def draw_eval_set(cache, n: int = 300, seed: int = 0, presets: tuple[str, ...] = PRESETS) -> dict:
    """Draw ``n`` triplets from the cache's test split (see the module docstring); JSON-ready."""
    test = sorted(labelled(cache.split("test")), key=lambda c: c["clip_id"])
    if len(test) < 2:
        raise DataError("the test split has fewer than two labelled clips")
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        c = test[int(rng.integers(0, len(test)))]
        refs = [r for r in test if r["style"] != c["style"] and r["content"] != c["content"]]
        if not refs:
            continue
        r = refs[int(rng.integers(0, len(refs)))]
        out.append({"content": c["clip_id"], "style": r["clip_id"], "body": presets[i % len(presets)]})
    return {"split": "test", "seed": seed, "presets": list(presets), "rule": (
        "content uniform over labelled test clips; reference uniform over labelled test clips of another "
        "style and another content; bodies round-robin over the presets"), "triplets": out}


def save_eval_set(data: dict, path: Path | str = EVAL_SET) -> Path:
    path = Path(path)
    head = {k: v for k, v in data.items() if k != "triplets"}
    lines = [json.dumps(head)[:-1] + ', "triplets": [']
    n = len(data["triplets"])
    lines += [" " + json.dumps(t) + ("," if i < n - 1 else "") for i, t in enumerate(data["triplets"])]
    path.write_text("\n".join(lines) + "\n]}\n")
    return path


def load_eval_set(path: Path | str, cache) -> list[Triplet]:
    path = Path(path)
    if not path.is_file():
        raise DataError(f"no evaluation set at {path}", "draw one with: morphostyle eval --draw-set")
    data = json.loads(path.read_text())
    trips = [Triplet(t["content"], t["style"], t["body"]) for t in data["triplets"]]
    missing = sorted({x for t in trips for x in (t.content, t.style) if x not in cache.by_id})
    if missing:
        raise DataError(f"{len(missing)} clip(s) of {path} are not in the clip cache (e.g. {missing[0]})",
                        "rebuild the cache with morphostyle data build, or redraw with --draw-set")
    return trips


def set_digest(path: Path | str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:12]
