"""What every method of the evaluation is run with and measured by: the evaluators and the runner.

``Evaluators`` are the frozen networks that measure (never the generator's own): the alignment model
M/T, style classifiers A and B and the content classifier (``load_evaluators``: the shipped ones, or
seeded untrained ones for smoke tests). ``Runner`` holds the evaluation set's inputs, each cut to its first
<= 196 feature rows (one window, the paper's chunk), and produces each method's ``Output`` per triplet:
MorphoStyle at an alpha (optionally with the reference's code replaced by its label's shipped style preset),
and real clips retargeted onto the triplet's body (style copy, the content, the grid's x*). Generated
features are turned into joints with ``Stylizer.finish`` (exact target bones, on the floor); every method's
features for the judges are re-extracted from its joints as the training pool's were (``judge_features``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from morphostyle.errors import DataError
from morphostyle.model.eval.evalset import REPO, EvalConfig, Triplet, labelled
from morphostyle.motion.data.labels import CONTENTS, STYLES
from morphostyle.paths import runs_dir


@dataclass
class Evaluators:
    """Frozen networks that measure (never the generator's own): alignment M/T, classifiers A, B, content."""

    alignment: torch.nn.Module
    clf_a: torch.nn.Module
    clf_b: torch.nn.Module
    content: torch.nn.Module
    mean: np.ndarray  # (263,) the clip cache's train Mean/Std (what the evaluators were trained with)
    std: np.ndarray
    source: dict = field(default_factory=dict)  # kind -> checkpoint path or "untrained"

    def normalize(self, raw: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(((np.asarray(raw, np.float32) - self.mean) / self.std).astype(np.float32))

    @torch.no_grad()
    def logits(self, model: torch.nn.Module, feats: list[np.ndarray]) -> np.ndarray:
        return np.stack([model(self.normalize(f)[None])[0].float().numpy() for f in feats])  # (N, C)

    @torch.no_grad()
    def embed(self, feats: list[np.ndarray]) -> np.ndarray:
        return np.stack([self.alignment.encode_motion(self.normalize(f)[None])[0].float().numpy() for f in feats])


def _find_checkpoint(kind: str, weights: Path, config_name: str) -> Path | None:
    for p in (weights / f"{kind}.safetensors", runs_dir(f"aux-{config_name}") / f"{kind}.safetensors"):
        if p.is_file():
            return p
    return None


def load_evaluators(stylizer, cache, weights: Path | str, untrained: bool) -> Evaluators:
    """The shipped evaluators (``weights``, else ``runs/aux-<config>``), or seeded untrained ones."""
    from morphostyle.model.checkpoint import build_module, load_module

    cfg = stylizer.model.cfg
    mean, std = cache.stats()
    mods, source = {}, {}
    for kind in ("style_classifier_a", "style_classifier_b", "content_classifier"):
        path = None if untrained else _find_checkpoint(kind, Path(weights), cfg.name)
        if path is None and not untrained:
            raise DataError(f"no {kind} checkpoint in {weights} or runs/aux-{cfg.name}",
                            "train it with 'morphostyle train aux' or pass --untrained")
        if path is None:
            torch.manual_seed(0)
            mods[kind], source[kind] = build_module(kind, cfg).eval(), "untrained"
        else:
            mods[kind], _ = load_module(path, kind)
            source[kind] = str(path.relative_to(REPO) if path.is_relative_to(REPO) else path)
    source["alignment"] = "untrained" if untrained else "shipped with the generator"
    return Evaluators(stylizer.model.alignment.eval(), mods["style_classifier_a"], mods["style_classifier_b"],
                      mods["content_classifier"], np.asarray(mean, np.float32), np.asarray(std, np.float32), source)


@dataclass
class Output:
    """One method's result on one triplet (or one body of the swap set)."""

    joints: np.ndarray  # (T, 22, 3) final joints
    feats: np.ndarray  # (T - 1, 263) features for the judges, re-extracted from ``joints``
    raw_joints: np.ndarray | None = None  # (T, 22, 3) decoder output before finish (None: no decoder)
    gate: np.ndarray | None = None  # (T',) MPSM gate per code step
    offset_ratio: float | None = None  # mean over code steps of |c' - c| / |c| (how much MPSM moved the code)


def judge_features(joints: np.ndarray) -> np.ndarray:
    """(T, 22, 3) joints -> (T - 1, 263) features, extracted as the training pool's were."""
    from morphostyle.motion.features import extract_features

    return extract_features(joints, uniform=False, place=True).astype(np.float32)


class Runner:
    """Holds the inputs of the evaluation set and produces each method's outputs."""

    def __init__(self, stylizer, cache, triplets: list[Triplet], cfg: EvalConfig) -> None:
        from morphostyle.model.nets.text_encoder import encode_texts

        self.st, self.cache, self.trips, self.cfg = stylizer, cache, triplets, cfg
        self._clips: dict[str, dict] = {}
        ids = sorted({x for t in triplets for x in (t.content, t.style)})
        for cid in ids:
            self._clips[cid] = cache.load(cid)
        self.content_feats = [self.window_feats(t.content) for t in triplets]
        self.style_label = np.array([STYLES.index(cache.by_id[t.style]["style"]) for t in triplets])
        self.content_label = np.array([CONTENTS.index(cache.by_id[t.content]["content"]) for t in triplets])
        self.content_style = np.array([STYLES.index(cache.by_id[t.content]["style"]) for t in triplets])
        refs = sorted({t.style for t in triplets})
        caps = [cache.by_id[r]["captions"][0] for r in refs]
        emb = encode_texts(caps).to(stylizer.device) if caps else None
        self.codes = {}
        with torch.no_grad():
            for i, r in enumerate(refs):
                x_s = stylizer.normalize(self.window_feats(r))[None]
                self.codes[r] = stylizer.model.encode_style(x_s, emb[i:i + 1], drop=torch.zeros(
                    1, dtype=torch.bool, device=stylizer.device))

    def window_feats(self, clip_id: str) -> np.ndarray:
        d = self._clips.get(clip_id) or self.cache.load(clip_id)
        return d["features"][: self.cfg.window]

    def window_joints(self, clip_id: str) -> np.ndarray:
        d = self._clips.get(clip_id) or self.cache.load(clip_id)
        return d["joints"][: self.cfg.window + 1]

    def morphostyle(self, alpha: float, items: list[tuple[int, str]] | None = None, desc: str = "",
                    preset: bool = False) -> list[Output]:
        """MorphoStyle on (triplet index, body) items (default: every triplet on its own body); with
        ``preset`` the reference's code is replaced by its style label's shipped preset code."""
        from tqdm import tqdm

        from morphostyle.motion import features as F

        st = self.st
        items = items if items is not None else [(i, t.body) for i, t in enumerate(self.trips)]
        down = st.model.cfg.downsample
        out: list[Output] = []
        bar = tqdm(total=len(items), desc=desc or f"MorphoStyle alpha={alpha:g}", unit="clip",
                   disable=not self.cfg.progress, leave=False)
        for a in range(0, len(items), self.cfg.batch):
            chunk = items[a:a + self.cfg.batch]
            wins = [self.content_feats[i] for i, _ in chunk]
            width = -(-max(self.cfg.window, max(len(w) for w in wins)) // down) * down
            x = st.normalize(np.stack([np.pad(w, ((0, width - len(w)), (0, 0)), mode="edge") for w in wins]))
            s = torch.stack([st.presets[STYLES[self.style_label[i]]] if preset else self.codes[self.trips[i].style].s[0]
                             for i, _ in chunk])  # (B, S)
            bodies = [st.body(b) for _, b in chunk]
            beta = torch.as_tensor(np.stack([b.beta for b in bodies]).astype(np.float32), device=st.device)
            with torch.no_grad():
                # x_hat (B, W, 263), c_prime (B, W/4, C), gate (B, W/4, 1)
                x_hat, c_prime, gate = st.model.stylize(x, s, beta, float(alpha))
                c = st.model.encode_content(x)  # (B, W/4, C)
                ratio = ((c_prime - c).norm(dim=-1) / c.norm(dim=-1).clamp_min(1e-8)).float().cpu().numpy()
            raw = st.denormalize(x_hat)
            g = gate[..., 0].float().cpu().numpy()
            for k, ((_i, _), w, body) in enumerate(zip(chunk, wins, bodies, strict=True)):
                feats = raw[k, : len(w)]
                fin = st.finish(feats, body, float(alpha), source=w)  # the content's rows, as stylize passes
                steps = -(-len(w) // down)
                out.append(Output(fin.joints, judge_features(fin.joints), F.recover_all_frames(feats), g[k, :steps],
                                  float(ratio[k, :steps].mean())))
            bar.update(len(chunk))
        bar.close()
        return out

    def retargeted(self, clip_ids: list[str | None], desc: str) -> list[Output | None]:
        """Real clips (first window) retargeted onto each triplet's body; None where a clip is None."""
        from tqdm import tqdm

        from morphostyle.motion.retarget import retarget

        out: list[Output | None] = []
        for cid, t in tqdm(list(zip(clip_ids, self.trips, strict=True)), desc=desc, unit="clip",
                           disable=not self.cfg.progress, leave=False):
            if cid is None:
                out.append(None)
                continue
            joints = retarget(self.window_joints(cid), self.st.body(t.body).skeleton).positions
            out.append(Output(joints, judge_features(joints)))
        return out

    def real_targets(self) -> list[str | None]:
        """For each triplet the real clip of (dataset, content, reference style), test split first."""
        by_key: dict[tuple, list[str]] = {}
        for sp in ("test", "val", "train"):
            for c in labelled(self.cache.split(sp)):
                by_key.setdefault((c["dataset"], c["content"], c["style"]), []).append(c["clip_id"])
        out = []
        for t in self.trips:
            c, r = self.cache.by_id[t.content], self.cache.by_id[t.style]
            ids = by_key.get((c["dataset"], c["content"], r["style"]), [])
            out.append(ids[0] if ids else None)
        return out
