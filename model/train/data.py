"""Training data of every stage: the shape-pair pool, backbone windows, aux windows and style pairs.

The **pair pool** (``build_pair_pool``, once, into the git-ignored ``.cache/pairs``) holds, for every
cached clip, the same motion retargeted (``motion.retarget.retarget_features``: bone directions
replayed with the target lengths, feet kept planted) onto ``1 + bodies`` bodies: the neutral body
first, then ``bodies`` betas from ``motion.body.sample_betas``, plus the left/right mirror of the input
and of every target. Bodies are drawn per *body group*, (dataset, content, take number) for Bandai
and the clip for CMU, seeded by a stable hash of the group, so the clips of one content in every
style share their bodies and a style-stage pair (x_c, x*) can be put on one body. **Backbone
windows** (``BackboneData``): random crops of ``T`` rows (shorter clips edge-padded, padded rows
masked), a random body of the pool, mirrored with probability 1/2; input = the canonical-body
features, target = the same motion on that body, conditioned on its beta; evaluation windows are
the first 196 rows of each clip on every pool body. **Aux windows** (``LabelledData``): crops with
their style/content labels and a random caption's sentence embedding (precomputed once per caption).
**Style pairs** (``StylePairs``): content clips from all sources (CMU included) and style references
from the labelled data are mixed 1:1; for a content clip (dataset d, content c, style a) and a
reference of style y, x* is a clip of (d, c, y), same take number preferred, time-aligned to x_c by
dynamic time warping (``dtw_path``) on phase-invariant features (root-relative joint velocities and
heights, ``phase_features``), on a body both clips share in the pool (else the neutral one); x* = x_c
when y == a; CMU content (no labels) and labels with no (d, c, y) clip have no x* and train only the
label and shape terms. Everything is normalised with the train Mean/Std of the clip cache. Every
random choice comes from a ``numpy.random.Generator`` seeded by (seed, step), so the batch of step s
is the same on every run and after a resume.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from morphostyle.canonical import CHUNK
from morphostyle.errors import DataError
from morphostyle.motion.data.dataset import ClipCache

POOL_VERSION = 1
EVAL_WINDOW = CHUNK  # evaluation window rows (the paper's T)


def stable_hash(text: str) -> int:
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "big")


def step_rng(seed: int, step: int, stream: int = 0) -> np.random.Generator:
    """The generator of one training step (the batch of step s never depends on earlier steps)."""
    return np.random.default_rng([seed, stream, step])


def data_fingerprint(cache: ClipCache, extra: str = "") -> str:
    """16 hex digits identifying the cache's clips (id, input fingerprint, split) and ``extra``."""
    h = hashlib.sha256(extra.encode())
    for c in sorted(cache.clips, key=lambda c: c["clip_id"]):
        h.update(f"{c['clip_id']}|{c.get('fingerprint', '')}|{c['split']}\n".encode())
    return h.hexdigest()[:16]


# ------------------------------------------------------------------------------- pair pool

@dataclass(frozen=True)
class PoolConfig:
    bodies: int = 3  # sampled bodies per body group (the neutral body is always added first)
    seed: int = 0  # seeds the body sampler together with the group's hash


def take_number(clip: dict) -> str:
    return clip["take"].rsplit("_", 1)[-1] if clip["dataset"] != "cmu" else clip["take"]


def body_group(clip: dict) -> str:
    """Clips of one group share their pool bodies: (dataset, content, take number) or the CMU clip."""
    if clip["dataset"] == "cmu" or clip.get("content") is None:
        return clip["clip_id"]
    return f"{clip['dataset']}/{clip['content']}/{take_number(clip)}"


def group_betas(group: str, cfg: PoolConfig) -> np.ndarray:
    """(1 + bodies, 6): neutral, then the group's sampled bodies."""
    from morphostyle.motion.body.presets import preset, sample_betas

    rng = np.random.default_rng([cfg.seed, stable_hash(group) % (2**63)])
    return np.concatenate([preset("neutral")[None], sample_betas(cfg.bodies, rng)], axis=0)


def _pool_path(out: Path, clip_id: str) -> Path:
    return out / "clips" / f"{clip_id}.npz"


def _pair_clip(cache_path: str, clip: dict, out: str, cfg: PoolConfig) -> str:
    from morphostyle.motion.body.shape_model import ShapeModel
    from morphostyle.motion.features import mirror_features
    from morphostyle.motion.retarget import retarget_features

    cache = ClipCache(cache_path)
    feats = cache.load(clip["clip_id"])["features"].astype(np.float64)  # (N, 263)
    betas = group_betas(body_group(clip), cfg)  # (K, 6)
    bones = ShapeModel.load().bone_lengths(betas)  # (K, 22)
    targets = np.stack([retarget_features(feats, b) for b in betas])  # (K, N, 263)
    m_in = mirror_features(feats)  # (N, 263)
    m_tg = np.stack([mirror_features(t) for t in targets])  # (K, N, 263)
    buf = io.BytesIO()
    np.savez(buf, betas=betas.astype(np.float32), bones=bones.astype(np.float32),
             targets=targets.astype(np.float32), mirror_input=m_in.astype(np.float32),
             mirror_targets=m_tg.astype(np.float32))
    path = _pool_path(Path(out), clip["clip_id"])
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)
    return clip["clip_id"]


def build_pair_pool(cache_dir: Path | str, out: Path | str, cfg: PoolConfig = PoolConfig(), jobs: int = 1,
                    progress: bool = True, clip_ids: list[str] | None = None) -> Path:
    """Retarget every clip (or ``clip_ids``) of the cache onto its pool bodies; incremental."""
    from tqdm import tqdm

    cache, out = ClipCache(cache_dir), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"pool_version": POOL_VERSION, "config": {"bodies": cfg.bodies, "seed": cfg.seed},
            "cache_fingerprint": data_fingerprint(cache)}
    index = out / "index.json"
    if index.exists() and json.loads(index.read_text()) != meta:
        raise DataError(f"{out} holds a pair pool of another cache or configuration",
                        "delete the folder or choose another --pairs")
    if not index.exists():  # an existing index is this one (checked above): never rewritten under a reader
        index.write_text(json.dumps(meta, indent=1))
    clips = [c for c in cache.clips if clip_ids is None or c["clip_id"] in clip_ids]
    todo = [c for c in clips if not _pool_path(out, c["clip_id"]).exists()]
    bar = tqdm(total=len(todo), desc="pair pool", unit="clip", disable=not progress)
    if jobs <= 1:
        for c in todo:
            _pair_clip(str(cache.path), c, str(out), cfg)
            bar.update(1)
    else:
        with ProcessPoolExecutor(jobs) as ex:
            futs = [ex.submit(_pair_clip, str(cache.path), c, str(out), cfg) for c in todo]
            for f in as_completed(futs):
                f.result()
                bar.update(1)
    bar.close()
    return out


class PairPool:
    """Read access to a built pair pool."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        if not (self.path / "index.json").is_file():
            raise DataError(f"{self.path} is not a pair pool (no index.json)",
                            "build it with: morphostyle train pairs")
        self.meta = json.loads((self.path / "index.json").read_text())

    def load(self, clip_id: str) -> dict[str, np.ndarray]:
        path = _pool_path(self.path, clip_id)
        if not path.is_file():
            raise DataError(f"pair pool {self.path} has no entry for {clip_id}", "rebuild the pair pool")
        with np.load(path, allow_pickle=False) as d:
            return {k: d[k] for k in d.files}


# ------------------------------------------------------------------------------- windows

def crop(x: np.ndarray, start: int, length: int) -> tuple[np.ndarray, int]:
    """Rows [start, start + length) of x (N, ...), edge-padded when x is shorter; returns (window, valid rows)."""
    w = x[start:start + length]
    valid = len(w)
    if valid < length:
        w = np.concatenate([w, np.repeat(w[-1:], length - valid, axis=0)], axis=0)
    return w, valid


@dataclass
class ClipArrays:
    """One clip's arrays in memory (raw features, float32)."""

    clip: dict
    features: np.ndarray  # (N, 263) canonical body
    mirror: np.ndarray  # (N, 263)
    targets: np.ndarray  # (K, N, 263)
    mirror_targets: np.ndarray  # (K, N, 263)
    betas: np.ndarray  # (K, 6)
    bones: np.ndarray  # (K, 22)


def load_clips(cache: ClipCache, pool: PairPool, clips: list[dict], progress: bool = False) -> list[ClipArrays]:
    from tqdm import tqdm

    out = []
    for c in tqdm(clips, desc="loading clips", unit="clip", disable=not progress):
        f = cache.load(c["clip_id"])["features"]
        p = pool.load(c["clip_id"])
        out.append(ClipArrays(c, f, p["mirror_input"], p["targets"], p["mirror_targets"], p["betas"], p["bones"]))
    return out


@dataclass
class Batch:
    """A backbone / aux batch; motion is normalised features."""

    x: np.ndarray  # (B, T, 263) input on the canonical body
    target: np.ndarray  # (B, T, 263) the same motion on body beta
    beta: np.ndarray  # (B, 6)
    bones: np.ndarray  # (B, 21) target bone lengths (metres)
    valid: np.ndarray  # (B, T) bool, False on edge-padded rows
    style: np.ndarray  # (B,) int64 style label, -1 unknown
    content: np.ndarray  # (B,) int64 content label (mirrored when mirrored), -1 unknown
    clip_index: np.ndarray  # (B,) index into the data's clip list
    caption_index: np.ndarray  # (B,) index into the data's caption list, -1 none


class WindowData:
    """Windows over a list of clips with pool bodies, labels and captions (backbone and aux stages)."""

    def __init__(self, clips: list[ClipArrays], mean: np.ndarray, std: np.ndarray) -> None:
        from morphostyle.motion.data.labels import CONTENTS, STYLES, mirror_content

        if not clips:
            raise DataError("no clips to train on")
        self.clips = clips
        self.mean = np.asarray(mean, np.float32)
        self.std = np.asarray(std, np.float32)
        self.lengths = np.array([len(c.features) for c in clips])
        self.style = np.array([STYLES.index(c.clip["style"]) if c.clip.get("style") in STYLES else -1 for c in clips])
        self.content = np.array([CONTENTS.index(c.clip["content"]) if c.clip.get("content") in CONTENTS else -1
                                 for c in clips])
        self.mirror_content = np.array([
            CONTENTS.index(mirror_content(c.clip["content"])) if c.clip.get("content") in CONTENTS else -1
            for c in clips])
        self.captions: list[str] = sorted({t for c in clips for t in c.clip.get("captions", [])})
        cap_index = {t: i for i, t in enumerate(self.captions)}
        self.clip_captions = [[cap_index[t] for t in c.clip.get("captions", [])] for c in clips]

    def normalize(self, x: np.ndarray) -> np.ndarray:
        return ((x - self.mean) / self.std).astype(np.float32)

    def window(self, i: int, start: int, length: int, body: int, mirrored: bool) -> tuple[np.ndarray, ...]:
        c = self.clips[i]
        src = c.mirror if mirrored else c.features
        tgt = (c.mirror_targets if mirrored else c.targets)[body]
        x, valid = crop(src, start, length)
        y, _ = crop(tgt, start, length)
        return x, y, valid

    def sample(self, rng: np.random.Generator, batch: int, length: int, mirror_p: float = 0.5,
               weights: np.ndarray | None = None, labelled: str | None = None) -> Batch:
        """Random windows: clips with probability proportional to their length (or ``weights``)."""
        w = self.lengths.astype(np.float64) if weights is None else np.asarray(weights, np.float64)
        if labelled is not None:
            w = w * ((self.style if labelled == "style" else self.content) >= 0)
        idx = rng.choice(len(self.clips), size=batch, p=w / w.sum())
        return self._gather(idx, rng, length, mirror_p, random_start=True)

    def _gather(self, idx: np.ndarray, rng: np.random.Generator | None, length: int, mirror_p: float,
                random_start: bool, bodies: np.ndarray | None = None) -> Batch:
        xs, ys, betas, bones, valid, sty, con, caps = [], [], [], [], [], [], [], []
        for n, i in enumerate(idx):
            c = self.clips[i]
            span = max(self.lengths[i] - length, 0)
            start = int(rng.integers(0, span + 1)) if random_start else 0
            body = int(rng.integers(0, len(c.betas))) if bodies is None else int(bodies[n])
            mirrored = bool(rng.random() < mirror_p) if mirror_p > 0 else False
            x, y, v = self.window(i, start, length, body, mirrored)
            xs.append(x)
            ys.append(y)
            betas.append(c.betas[body])
            bones.append(c.bones[body, 1:])
            m = np.zeros(length, bool)
            m[:v] = True
            valid.append(m)
            sty.append(self.style[i])
            con.append(self.mirror_content[i] if mirrored else self.content[i])
            cc = self.clip_captions[i]
            # Mirrored clips keep only captions without a side (the caption set is per clip).
            caps.append(int(cc[int(rng.integers(0, len(cc)))]) if cc and rng is not None else (cc[0] if cc else -1))
        return Batch(self.normalize(np.stack(xs)), self.normalize(np.stack(ys)), np.stack(betas).astype(np.float32),
                     np.stack(bones).astype(np.float32), np.stack(valid), np.array(sty, np.int64),
                     np.array(con, np.int64), np.asarray(idx, np.int64), np.array(caps, np.int64))

    def eval_batches(self, length: int = EVAL_WINDOW, batch: int = 64, all_bodies: bool = True,
                     max_windows: int | None = None):
        """Deterministic evaluation windows: the first ``length`` rows of each clip, on every pool body
        (or the first sampled one), unmirrored; yields Batches."""
        items = [(i, k) for i, c in enumerate(self.clips)
                 for k in (range(len(c.betas)) if all_bodies else [min(1, len(c.betas) - 1)])]
        if max_windows is not None:
            items = items[:max_windows]
        rng = np.random.default_rng(0)
        for a in range(0, len(items), batch):
            chunk = items[a:a + batch]
            yield self._gather(np.array([i for i, _ in chunk]), rng, length, 0.0, random_start=False,
                               bodies=np.array([k for _, k in chunk]))


# --------------------------------------------------------------------------------- DTW

def phase_features(raw: np.ndarray) -> np.ndarray:
    """Raw features (N, 263) -> (N, 22 * 3 + 22) root-relative joint velocities (in the body frame)
    and joint heights: invariant to where the clip starts in its cycle and to global placement."""
    from morphostyle.motion.features import RIC, ROOT_Y, VEL

    vel = raw[:, VEL]  # (N, 66) local-frame joint velocities
    heights = np.concatenate([raw[:, ROOT_Y], raw[:, RIC].reshape(len(raw), 21, 3)[..., 1]], axis=1)  # (N, 22)
    f = np.concatenate([vel * 10.0, heights], axis=1)
    return (f - f.mean(axis=0)).astype(np.float64)


def dtw_path(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dynamic time warping of a (N, D) onto b (M, D): Euclidean cost, steps (1, 0), (0, 1), (1, 1),
    both ends matched; returns for every row i of a its matched row of b (N,), the first on the path.

    Each row of the accumulated cost is one vectorised min-plus scan: with t_j = min(D[i-1, j],
    D[i-1, j-1]) and S the running sum of the row's costs, D[i, j] = S_j + min_{k <= j}(t_k - S_{k-1}).
    """
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    n, m = len(a), len(b)
    cost = np.sqrt(np.maximum((a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T, 0.0))  # (N, M)
    acc = np.empty((n, m))
    acc[0] = np.cumsum(cost[0])
    for i in range(1, n):
        prev = acc[i - 1]
        t = np.minimum(prev, np.concatenate([[np.inf], prev[:-1]]))  # (M,)
        s = np.cumsum(cost[i])
        acc[i] = s + np.minimum.accumulate(t - (s - cost[i]))
    match = np.zeros(n, np.int64)
    i, j = n - 1, m - 1
    match[i] = j
    while i > 0 or j > 0:
        if i == 0:
            j -= 1
        elif j == 0:
            i -= 1
        else:
            k = int(np.argmin([acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1]]))
            i, j = (i - 1, j - 1) if k == 0 else (i - 1, j) if k == 1 else (i, j - 1)
        match[i] = j  # walking backwards: the last write for row i is its first match
    return match


def warp(x: np.ndarray, match: np.ndarray) -> np.ndarray:
    """Rows of x (M, ...) taken at ``match`` (N,) -> (N, ...): x time-aligned to the other sequence."""
    return x[match]


# ----------------------------------------------------------------------------- style pairs

def style_grid(clips: list[dict]) -> dict[tuple[str, str, str], list[int]]:
    """(dataset, content, style) -> indices of the clips with those labels."""
    grid: dict[tuple[str, str, str], list[int]] = defaultdict(list)
    for i, c in enumerate(clips):
        if c.get("content") is not None and c.get("style") is not None:
            grid[(c["dataset"], c["content"], c["style"])].append(i)
    return dict(grid)


def frames_of(data: WindowData, i: int) -> int:
    return int(data.lengths[i])


def caption_embeddings(captions: list[str], cache_dir: Path | str | None = None) -> np.ndarray:
    """Sentence embeddings (N, 384) of ``captions`` (the offline encoder), cached in ``cache_dir``."""
    key = hashlib.sha256("\n".join(captions).encode()).hexdigest()[:16]
    path = Path(cache_dir) / f"captions-{key}.npz" if cache_dir else None
    if path is not None and path.is_file():
        with np.load(path, allow_pickle=False) as d:
            return d["emb"]
    if not captions:
        return np.zeros((0, 384), np.float32)
    from morphostyle.model.nets.text_encoder import encode_texts

    emb = encode_texts(list(captions)).cpu().numpy().astype(np.float32)  # (N, 384)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        buf = io.BytesIO()
        np.savez(buf, emb=emb)
        path.write_bytes(buf.getvalue())
    return emb
