"""Evaluation protocol: one saved set of content-style-body triplets, every method on it, every measure.

The **evaluation set** (``model/eval_set.json``, clip ids and preset names only) is drawn once from
the test split with a fixed seed (``draw_eval_set``): a content clip uniformly among the labelled
test clips, a style reference uniformly among the labelled test clips of *another* style and
another content (so copying the reference scores low on content), and a body dealt round-robin
over the presets neutral, thin, heavy, tall, child (so each preset holds a fifth: the per-preset
table). Every method sees exactly these inputs, each cut to its first <= 196 feature rows (one
window, the paper's chunk): MorphoStyle at each alpha of the sweep (the shipped default 0.5 is
the main row; once more with the reference's code replaced by its label's shipped style preset),
plain reconstruction (alpha = 0), style copy (the reference retargeted onto the
body, ``motion.retarget``), the content clip retargeted (no model), and the real clip of the
content in the reference's style where the Bandai grid has one (x*). Generated features are
turned into joints with ``Stylizer.finish`` (exact target bones, on the floor); every method's
joints are then measured the same way, and its features for the judges re-extracted from the
joints as the training pool's were (``extract_features(uniform=False, place=True)``).
Shape measures are taken both on the decoder's own output (positions recovered from its features,
before ``finish`` replaces bone lengths: the model's real shape error) and on the final joints
(exact by construction). The beta-swap subset runs the first ``n_swap`` triplets on six bodies.
``run_evaluation`` returns one nested dict of numbers (``eval_report`` writes it out).
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from morphostyle.errors import DataError
from morphostyle.model.eval import measures as M
from morphostyle.motion.data.labels import CONTENTS, STYLES
from morphostyle.paths import cache_dir, checkout, runs_dir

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
    alpha: float = 0.5  # MorphoStyle's main row: the shipped inference default
    alphas: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0, 1.5)
    n_triplets: int = 0  # 0 = every triplet of the set
    n_swap: int = 60  # triplets of the beta-swap subset (run on SWAP_BODIES)
    window: int = 196  # feature rows per input (one chunk)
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


# ---------------------------------------------------------------------------- evaluation set

@dataclass(frozen=True)
class Triplet:
    content: str  # clip id of the content clip
    style: str  # clip id of the style reference
    body: str  # body preset name


def _labelled(clips: list[dict]) -> list[dict]:
    return [c for c in clips if c.get("content") in CONTENTS and c.get("style") in STYLES]


def draw_eval_set(cache, n: int = 300, seed: int = 0, presets: tuple[str, ...] = PRESETS) -> dict:
    """Draw ``n`` triplets from the cache's test split (see the module docstring); JSON-ready."""
    test = sorted(_labelled(cache.split("test")), key=lambda c: c["clip_id"])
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


# --------------------------------------------------------------------------------- evaluators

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


# --------------------------------------------------------------------------------- generation

@dataclass
class Output:
    """One method's result on one triplet (or one body of the swap set)."""

    joints: np.ndarray  # (T, 22, 3) final joints
    feats: np.ndarray  # (T - 1, 263) features for the judges, re-extracted from ``joints``
    raw_joints: np.ndarray | None = None  # (T, 22, 3) decoder output before finish (None: no decoder)
    gate: np.ndarray | None = None  # (T',) MPSM gate per code step
    offset_ratio: float | None = None  # mean over code steps of |c' - c| / |c| (how much MPSM moved the code)


def _extract(joints: np.ndarray) -> np.ndarray:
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
                fin = st.finish(feats, body, float(alpha))
                steps = -(-len(w) // down)
                out.append(Output(fin.joints, _extract(fin.joints), F.recover_all_frames(feats), g[k, :steps],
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
            out.append(Output(joints, _extract(joints)))
        return out

    def real_targets(self) -> list[str | None]:
        """For each triplet the real clip of (dataset, content, reference style), test split first."""
        by_key: dict[tuple, list[str]] = {}
        for sp in ("test", "val", "train"):
            for c in _labelled(self.cache.split(sp)):
                by_key.setdefault((c["dataset"], c["content"], c["style"]), []).append(c["clip_id"])
        out = []
        for t in self.trips:
            c, r = self.cache.by_id[t.content], self.cache.by_id[t.style]
            ids = by_key.get((c["dataset"], c["content"], r["style"]), [])
            out.append(ids[0] if ids else None)
        return out


# ------------------------------------------------------------------------------------ judges

@dataclass
class Judges:
    """Style judges applied to features: name -> callable(list of feats, fold per item) -> logits (N, C)."""

    evaluators: Evaluators
    lco: dict[int, torch.nn.Module]  # fold -> classifier B trained without that fold's content families
    stats_std: object  # StatsJudge on the standard split
    stats_lco: dict[int, object]  # fold -> StatsJudge without that fold's families
    folds: dict[str, int]  # content family -> fold
    info: dict

    def fold_of(self, content: str | None) -> int:
        from morphostyle.model.eval.judges import content_family

        return self.folds.get(content_family(content), -1)

    def style_logits(self, feats: list[np.ndarray], contents: list[str]) -> dict[str, np.ndarray]:
        from morphostyle.model.eval.judges import clip_statistics

        ev = self.evaluators
        n = len(STYLES)
        out = {"B": ev.logits(ev.clf_b, feats), "A": ev.logits(ev.clf_a, feats)}
        folds = [self.fold_of(c) for c in contents]
        lco = np.full((len(feats), n), -np.inf)
        stats = np.stack([clip_statistics(f) for f in feats])
        slco = np.full((len(feats), n), -np.inf)
        for k in set(folds):
            idx = [i for i, f in enumerate(folds) if f == k]
            if k in self.lco:
                lco[idx] = ev.logits(self.lco[k], [feats[i] for i in idx])
                slco[idx] = self.stats_lco[k].logits(stats[idx])
        out["B-LCO"], out["LR"], out["LR-LCO"] = lco, self.stats_std.logits(stats), slco
        return out


def judge_key(model_cfg, cfg: EvalConfig, held: list[str], clip_ids: list[str], cache) -> str:
    """16 hex digits naming a leave-content-out judge: what shapes its weights (architecture, optimiser,
    steps, seed, held-out families, its training clips and their data)."""
    from morphostyle.model.config import to_dict

    parts = [json.dumps(to_dict(model_cfg.style_clf_b), sort_keys=True), json.dumps(to_dict(model_cfg.aux_optim),
             sort_keys=True), str(model_cfg.num_styles), str(cfg.lco_steps), str(cfg.seed), ",".join(held),
             ",".join(sorted(clip_ids)), ",".join(f"{cache.by_id[c].get('fingerprint', '')}" for c in sorted(clip_ids))]
    return hashlib.sha256("|".join(parts).encode()).hexdigest()[:16]


def build_judges(cache, evaluators: Evaluators, stylizer, cfg: EvalConfig) -> Judges:
    """Fit the simple-statistics judges and train the leave-content-out classifiers B on the train split."""
    from tqdm import tqdm

    from morphostyle.model.checkpoint import load_module, save_checkpoint
    from morphostyle.model.eval.judges import (
        JudgeTraining,
        StatsJudge,
        assign_folds,
        clip_statistics,
        content_family,
        train_style_judge,
    )
    from morphostyle.model.train.data import PairPool, WindowData, load_clips

    t0 = time.time()
    train = sorted(_labelled(cache.split("train")), key=lambda c: c["clip_id"])
    if cfg.judge_clip_limit:
        by_ds: dict[str, list[dict]] = {}
        for c in train:
            by_ds.setdefault(c["dataset"], []).append(c)
        rng = np.random.default_rng(cfg.seed)
        train = [c for v in by_ds.values() for c in
                 [v[i] for i in sorted(rng.choice(len(v), min(len(v), cfg.judge_clip_limit), replace=False))]]
    test_families = [content_family(c["content"]) for c in _labelled(cache.split("test"))]
    folds = assign_folds(test_families, cfg.lco_folds, cfg.seed)
    pool = PairPool(cfg.pairs)
    clips = load_clips(cache, pool, train, progress=cfg.progress)
    data_all = WindowData(clips, evaluators.mean, evaluators.std)
    # Simple statistics of every train clip's first window on every pool body.
    rows, labels, fams = [], [], []
    for c in tqdm(clips, desc="clip statistics", unit="clip", disable=not cfg.progress, leave=False):
        for tgt in c.targets:
            rows.append(clip_statistics(tgt[: cfg.window]))
            labels.append(STYLES.index(c.clip["style"]))
            fams.append(content_family(c.clip["content"]))
    rows_a, labels_a, fams_a = np.stack(rows), np.array(labels), np.array(fams)
    stats_std = StatsJudge(len(STYLES)).fit(rows_a, labels_a)
    lco, stats_lco, sizes = {}, {}, {}
    cfg_model = stylizer.model.cfg
    for k in tqdm(range(cfg.lco_folds), desc="leave-content-out judges", unit="fold", disable=not cfg.progress):
        held = {f for f, v in folds.items() if v == k}
        keep = [c for c in clips if content_family(c.clip["content"]) not in held]
        sizes[k] = {"held_out_families": sorted(held), "train_clips": len(keep)}
        mask = ~np.isin(fams_a, list(held))
        stats_lco[k] = StatsJudge(len(STYLES)).fit(rows_a[mask], labels_a[mask])
        key = judge_key(cfg_model, cfg, sorted(held), [c.clip["clip_id"] for c in keep], cache)
        path = Path(cfg.judge_cache) / f"style_classifier_b-lco-{key}.safetensors"
        if cfg.judge_cache and path.is_file():
            lco[k] = load_module(path, "style_classifier_b")[0]
            sizes[k]["cached"] = True
            continue
        lco[k] = train_style_judge(WindowData(keep, evaluators.mean, evaluators.std), cfg_model, torch.device("cpu"),
                                   JudgeTraining(steps=cfg.lco_steps, seed=cfg.seed, progress=cfg.progress),
                                   desc=f"classifier B, fold {k}")
        if cfg.judge_cache:
            save_checkpoint(path, lco[k], cfg_model, "style_classifier_b", extra={
                "leave_content_out": sorted(held), "steps": cfg.lco_steps, "seed": cfg.seed, "key": key})
    del data_all
    info = {"folds": sizes, "train_clips": len(clips), "lco_steps": cfg.lco_steps, "stats_rows": len(rows_a),
            "seconds": round(time.time() - t0, 1)}
    return Judges(evaluators, lco, stats_std, stats_lco, folds, info)


# ----------------------------------------------------------------------------------- scoring

def _nan(x: float) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)


def score(outs: list[Output | None], runner: Runner, judges: Judges, real_emb: np.ndarray,
          text_emb: np.ndarray, text_keys: np.ndarray, targets: list[np.ndarray],
          cfg: EvalConfig) -> tuple[dict, dict]:
    """Every measure of one method over the triplets it has an output for; returns (numbers, per-item arrays)."""
    idx = [i for i, o in enumerate(outs) if o is not None]
    if not idx:
        return {"n": 0}, {}
    feats = [outs[i].feats for i in idx]
    contents = [runner.trips[i].content for i in idx]
    ev = judges.evaluators
    logits = judges.style_logits(feats, [runner.cache.by_id[c]["content"] for c in contents])
    y = runner.style_label[idx]
    res: dict = {"n": len(idx)}
    for name, lg in logits.items():
        res[f"sra_{name}"] = M.sra(lg, y)
    c_logits = ev.logits(ev.content, feats)
    res["content_acc"] = M.content_accuracy(c_logits, runner.content_label[idx])
    emb = ev.embed(feats)
    res["fid"] = M.fid(emb, real_emb) if len(emb) > 1 else None
    res["diversity"] = M.diversity(emb, seed=cfg.seed)
    res["r_precision"] = M.r_precision(emb, text_emb[idx], text_keys[idx], seed=cfg.seed)
    skates = [M.foot_skating(outs[i].joints) for i in idx]
    n_contact = sum(n for _, n in skates)
    res["foot_skate"] = sum(v * n for v, n in skates) / n_contact if n_contact else 0.0
    res["contact_frames"] = n_contact
    res["skating_ratio"] = float(np.mean([M.skating_ratio(outs[i].joints) for i in idx]))
    res["bone_mae_final"] = float(np.mean([M.bone_length_mae(outs[i].joints, targets[i]) for i in idx]))
    res["bone_tstd_final"] = float(np.mean([M.bone_length_tstd(outs[i].joints) for i in idx]))
    raw = [i for i in idx if outs[i].raw_joints is not None]
    if raw:
        res["bone_mae_decoder"] = float(np.mean([M.bone_length_mae(outs[i].raw_joints, targets[i]) for i in raw]))
        res["bone_tstd_decoder"] = float(np.mean([M.bone_length_tstd(outs[i].raw_joints) for i in raw]))
    per = {"idx": np.array(idx), "pred_B": logits["B"].argmax(1), "emb": emb,
           "content_hit": c_logits.argmax(1) == runner.content_label[idx]}
    return res, per


def _group_scores(per: dict, outs: list[Output], runner: Runner, targets: list[np.ndarray], real_emb: np.ndarray):
    """Per body preset: SRA (B), content accuracy, FID, skating, decoder BoneLen-MAE / T-Std."""
    rows = {}
    bodies = np.array([runner.trips[i].body for i in per["idx"]])
    for b in PRESETS:
        sel = np.flatnonzero(bodies == b)
        if not len(sel):
            continue
        items = per["idx"][sel]
        sk = [M.foot_skating(outs[i].joints) for i in items]
        nc = sum(n for _, n in sk)
        rows[b] = {
            "n": len(sel),
            "sra_B_top1": float((per["pred_B"][sel] == runner.style_label[items]).mean()),
            "content_acc": float(per["content_hit"][sel].mean()),
            "fid": M.fid(per["emb"][sel], real_emb) if len(sel) > 1 else None,
            "foot_skate": sum(v * n for v, n in sk) / nc if nc else 0.0,
            "bone_mae_decoder": float(np.mean([M.bone_length_mae(outs[i].raw_joints, targets[i]) for i in items])),
            "bone_tstd_decoder": float(np.mean([M.bone_length_tstd(outs[i].raw_joints) for i in items])),
            "bone_mae_final": float(np.mean([M.bone_length_mae(outs[i].joints, targets[i]) for i in items])),
        }
    return rows


def shape_response(runner: Runner, cfg: EvalConfig) -> dict:
    """beta-swap and beta-corr on the first ``n_swap`` triplets run on every body of SWAP_BODIES."""
    st = runner.st
    n = min(cfg.n_swap, len(runner.trips))
    items = [(i, b) for i in range(n) for b in SWAP_BODIES]
    outs = runner.morphostyle(cfg.alpha, items, desc="beta-swap bodies")
    lens = {}  # (i, body) -> (decoder mean bone lengths (21,), final (21,))
    for (i, b), o in zip(items, outs, strict=True):
        lens[(i, b)] = (M.bone_lengths(o.raw_joints).mean(0), M.bone_lengths(o.joints).mean(0))
    target = {b: st.body(b).skeleton.bone_lengths[1:] for b in SWAP_BODIES}
    res: dict = {"n": n, "bodies": list(SWAP_BODIES)}
    for which, k in (("decoder", 0), ("final", 1)):
        shift_out, shift_tgt = [], []
        for i in range(n):
            for b in SWAP_BODIES[1:]:
                shift_out.append(lens[(i, b)][k] - lens[(i, "neutral")][k])
                shift_tgt.append(target[b] - target["neutral"])
        res[f"beta_corr_{which}"] = M.beta_corr(np.array(shift_out), np.array(shift_tgt))
        for a, b in (("thin", "heavy"), ("short", "tall")):
            g = [M.beta_swap_response(lens[(i, a)][k], lens[(i, b)][k], target[a], target[b]) for i in range(n)]
            res[f"swap_{a}_{b}_{which}"] = {"mean": float(np.mean(g)), "std": float(np.std(g))}
        res[f"bone_mae_{which}_per_body"] = {
            b: float(np.mean([100 * np.abs(lens[(i, b)][k] - target[b]).mean() for i in range(n)]))
            for b in SWAP_BODIES}
    res["target_shift_norm_cm"] = {b: float(100 * np.linalg.norm(target[b] - target["neutral"]))
                                   for b in SWAP_BODIES[1:]}
    return res


# ---------------------------------------------------------------------------------- analysis

def gate_contact(outs: list[Output], down: int) -> dict:
    """Mean MPSM gate at code steps whose frames are mostly foot contact (a toe below 5 cm) vs the rest."""
    on, off = [], []
    for o in outs:
        low = (o.joints[:, list(M.FOOT_TOES), 1] < 0.05).any(axis=1)  # (T,)
        for t, g in enumerate(o.gate):
            frames = low[t * down:(t + 1) * down]
            if len(frames):
                (on if frames.mean() >= 0.5 else off).append(float(g))
    return {"contact": _nan(np.mean(on)) if on else None, "non_contact": _nan(np.mean(off)) if off else None,
            "n_contact": len(on), "n_non_contact": len(off), "overall": _nan(np.mean(on + off)) if on + off else None}


def style_embeddings(stylizer, cache, cfg: EvalConfig, limit: int | None = None) -> dict:
    """s_g and routed joints of every labelled test clip (first window, first caption)."""
    from morphostyle.model.nets.text_encoder import encode_texts

    clips = sorted(_labelled(cache.split("test")), key=lambda c: c["clip_id"])[:limit]
    emb = encode_texts([c["captions"][0] for c in clips]).to(stylizer.device)
    s_g, joints = [], []
    with torch.no_grad():
        for i, c in enumerate(clips):
            x = stylizer.normalize(cache.load(c["clip_id"])["features"][: cfg.window])[None]
            code = stylizer.model.encode_style(x, emb[i:i + 1], drop=torch.zeros(1, dtype=torch.bool,
                                                                                   device=stylizer.device))
            s_g.append(code.s_g[0].float().cpu().numpy())
            joints.append(code.joints[0].cpu().numpy())
    return {"styles": [c["style"] for c in clips], "s_g": np.stack(s_g), "joints": np.stack(joints)}


def routing_table(emb: dict, top: int = 5) -> dict:
    """Per style: the ``top`` joints most often among the routed K, with the fraction of references."""
    from morphostyle.motion.skeleton import JOINT_NAMES, NUM_JOINTS

    out = {}
    styles = np.array(emb["styles"])
    for s in sorted(set(emb["styles"])):
        rows = emb["joints"][styles == s]
        freq = np.bincount(rows.ravel(), minlength=NUM_JOINTS) / len(rows)
        order = np.argsort(-freq, kind="stable")[:top]
        out[s] = {"n": int(len(rows)), "top": [[JOINT_NAMES[j], float(freq[j])] for j in order],
                  "freq": freq.tolist()}
    return out


def tsne_of(emb: dict, seed: int) -> dict:
    """2-D t-SNE of s_g (scikit-learn, seeded) and the silhouette of the style labels (cosine, in 256/128-D)."""
    from sklearn.manifold import TSNE
    from sklearn.metrics import silhouette_score

    x = emb["s_g"]
    labels = np.array(emb["styles"])
    perp = float(min(30.0, max(2.0, (len(x) - 1) / 3)))
    xy = TSNE(n_components=2, perplexity=perp, random_state=seed, init="pca").fit_transform(x)
    sil = float(silhouette_score(x, labels, metric="cosine")) if len(set(labels)) > 1 and len(x) > len(
        set(labels)) else None
    return {"xy": xy, "styles": labels.tolist(), "silhouette_cosine": sil, "perplexity": perp}


# ------------------------------------------------------------------------- cross-dataset refs

def load_label_map(path: Path | str) -> dict[str, str]:
    """A JSON or TOML file mapping BVH file names (relative to the references folder, absolute, or
    ``archive.zip::member.bvh``) to style labels (a top-level ``labels`` table is accepted too)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"label map not found: {path}")
    if path.suffix.lower() == ".toml":
        import tomllib

        data = tomllib.loads(path.read_text())
    else:
        data = json.loads(path.read_text())
    data = data.get("labels", data)
    return {str(k): str(v) for k, v in data.items()}


def cross_dataset(runner: Runner, judges: Judges, cfg: EvalConfig, real_emb: np.ndarray) -> dict:
    """Score MorphoStyle and style copy with references from a BVH folder (``motion.convert.load_canonical``):
    each reference is paired with content clips of the evaluation set (seeded), bodies round-robin."""
    from morphostyle.motion.convert import load_canonical
    from morphostyle.motion.features import extract_features
    from morphostyle.motion.retarget import retarget

    folder, labels = Path(cfg.references), load_label_map(cfg.label_map)
    st, ev = runner.st, judges.evaluators
    rng = np.random.default_rng(cfg.seed)
    rows = {"morphostyle": [], "style_copy": []}
    y, names, unknown = [], [], []
    per_ref = max(1, min(8, len(runner.trips)))
    items = []
    for name, label in sorted(labels.items()):
        source = name if ("::" in name or Path(name).is_absolute()) else str(folder / name)  # zip members too
        motion = load_canonical(source)
        pos = np.asarray(motion.positions, np.float64)[: cfg.window + 1]
        feats = extract_features(pos).astype(np.float32)
        with torch.no_grad():  # no caption: the routing scores joints against M(reference)
            code = st.model.encode_style(st.normalize(feats)[None], None,
                                         drop=torch.zeros(1, dtype=torch.bool, device=st.device))
        for k in rng.choice(len(runner.trips), per_ref, replace=False):
            items.append((name, label, pos, code, int(k), PRESETS[len(items) % len(PRESETS)]))
    for name, label, pos, code, k, body_name in items:
        body = st.body(body_name)
        w = runner.content_feats[k]
        down = st.model.cfg.downsample
        width = -(-max(cfg.window, len(w)) // down) * down
        x = st.normalize(np.pad(w, ((0, width - len(w)), (0, 0)), mode="edge"))[None]
        beta = torch.as_tensor(body.beta[None].astype(np.float32), device=st.device)
        with torch.no_grad():
            x_hat = st.model.stylize(x, code.s, beta, cfg.alpha)[0]
        fin = st.finish(st.denormalize(x_hat)[0, : len(w)], body, cfg.alpha)
        rows["morphostyle"].append(Output(fin.joints, _extract(fin.joints)))
        copy = retarget(pos, body.skeleton).positions
        rows["style_copy"].append(Output(copy, _extract(copy)))
        y.append(STYLES.index(label) if label in STYLES else -1)
        names.append(name)
        if label not in STYLES:
            unknown.append(label)
    y_a = np.array(y)
    contents = [runner.cache.by_id[runner.trips[k].content]["content"] for *_, k, _ in items]
    res: dict = {"references": len(labels), "pairs": len(items), "unknown_labels": sorted(set(unknown)),
                 "folder": str(folder)}
    for method, outs in rows.items():
        feats = [o.feats for o in outs]
        lg = judges.style_logits(feats, contents)
        emb = ev.embed(feats)
        sk = [M.foot_skating(o.joints) for o in outs]
        nc = sum(n for _, n in sk)
        res[method] = {
            "sra_B": M.sra(lg["B"], y_a), "sra_B-LCO": M.sra(lg["B-LCO"], y_a), "sra_LR": M.sra(lg["LR"], y_a),
            "content_acc": M.content_accuracy(ev.logits(ev.content, feats),
                                              np.array([runner.content_label[k] for *_, k, _ in items])),
            "fid": M.fid(emb, real_emb) if len(emb) > 1 else None,
            "foot_skate": sum(v * n for v, n in sk) / nc if nc else 0.0,
        }
    return res


# ------------------------------------------------------------------------------------ driver

def real_reference_set(cache, cfg: EvalConfig, limit: int | None = None) -> list[np.ndarray]:
    """The real motion distribution for FID: every labelled test clip's first window on each of its
    pair-pool bodies (the canonical body only if there is no pool)."""
    clips = sorted(_labelled(cache.split("test")), key=lambda c: c["clip_id"])[:limit]
    try:
        from morphostyle.model.train.data import PairPool

        pool = PairPool(cfg.pairs)
        return [t[: cfg.window] for c in clips for t in pool.load(c["clip_id"])["targets"]]
    except DataError:
        return [cache.load(c["clip_id"])["features"][: cfg.window] for c in clips]


def run_evaluation(stylizer, cfg: EvalConfig, weights: Path | str, untrained: bool) -> dict:
    """Everything but efficiency: the methods table, per-preset table, shape response, analysis
    (numpy/BLAS limited to ``cfg.threads`` threads, like torch: the machine is shared)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(max(1, cfg.threads)):
        return _run_evaluation(stylizer, cfg, weights, untrained)


def _run_evaluation(stylizer, cfg: EvalConfig, weights: Path | str, untrained: bool) -> dict:
    from morphostyle.model.nets.text_encoder import encode_texts
    from morphostyle.motion.data.dataset import ClipCache
    from morphostyle.motion.data.labels import clip_captions

    t0 = time.time()
    cache = ClipCache(cfg.cache)
    trips = load_eval_set(cfg.set_path, cache)
    if cfg.n_triplets:
        trips = trips[: cfg.n_triplets]
    ev = load_evaluators(stylizer, cache, weights, untrained)
    judges = build_judges(cache, ev, stylizer, cfg)
    runner = Runner(stylizer, cache, trips, cfg)
    quick_limit = 40 if cfg.n_triplets and cfg.n_triplets <= 32 else None
    real_emb = ev.embed(real_reference_set(cache, cfg, quick_limit))
    caps = [clip_captions(cache.by_id[t.content]["content"], None)[0] for t in trips]
    uniq = sorted(set(caps))
    with torch.no_grad():
        text_emb = ev.alignment.encode_text(encode_texts(uniq)).float().numpy()
    text_keys = np.array([uniq.index(c) for c in caps])
    text_emb = text_emb[text_keys]
    targets = [stylizer.body(t.body).skeleton.bone_lengths for t in trips]

    methods: dict[str, list[Output | None]] = {}
    methods["real x* (grid clip, retargeted)"] = runner.retargeted(runner.real_targets(), "real x*")
    methods["content retargeted (no model)"] = runner.retargeted([t.content for t in trips], "content")
    methods["style copy"] = runner.retargeted([t.style for t in trips], "style copy")
    methods["plain reconstruction (alpha=0)"] = runner.morphostyle(0.0)
    for a in cfg.alphas:
        methods[f"MorphoStyle alpha={a:g}"] = runner.morphostyle(a)
    main_key = f"MorphoStyle alpha={cfg.alpha:g}"
    if main_key not in methods:
        methods[main_key] = runner.morphostyle(cfg.alpha)
    if all(STYLES[y] in stylizer.presets for y in runner.style_label):
        methods[f"MorphoStyle alpha={cfg.alpha:g}, style preset"] = runner.morphostyle(
            cfg.alpha, desc="MorphoStyle with presets", preset=True)

    ablation_info: dict = {}
    for name, folder in cfg.ablations:
        from morphostyle.model.config import diff as config_diff
        from morphostyle.model.infer.stylizer import Stylizer, StylizerConfig

        st_a = Stylizer.load(folder, StylizerConfig(device="cpu"), base=weights)
        run_a = Runner(st_a, cache, trips, cfg)
        key = f"ablation: {name} (alpha={cfg.alpha:g})"
        methods[key] = run_a.morphostyle(cfg.alpha, desc=f"ablation {name}")
        emb_a = style_embeddings(st_a, cache, cfg, quick_limit)
        change = [d for d in config_diff(stylizer.model.cfg, st_a.model.cfg) if not d.startswith("name:")]
        ablation_info[name] = {"row": key, "weights": folder, "checkpoint": st_a.checkpoint_id, "change": change,
                               "gate": gate_contact(methods[key], st_a.model.cfg.downsample),
                               "tsne": tsne_of(emb_a, cfg.seed),
                               "offset_ratio": float(np.mean([o.offset_ratio for o in methods[key]]))}

    table, per = {}, {}
    for name, outs in methods.items():
        table[name], per[name] = score(outs, runner, judges, real_emb, text_emb, text_keys, targets, cfg)
    presets = _group_scores(per[main_key], methods[main_key], runner, targets, real_emb)
    plain_presets = _group_scores(per["plain reconstruction (alpha=0)"], methods["plain reconstruction (alpha=0)"],
                                  runner, targets, real_emb)
    down = stylizer.model.cfg.downsample
    gate = gate_contact(methods[main_key], down)

    # Judges on real test clips (sanity: how hard each judge's task is).
    real_clips = sorted(_labelled(cache.split("test")), key=lambda c: c["clip_id"])[:quick_limit]
    real_feats, real_y, real_c, real_ds = [], [], [], []
    from morphostyle.model.train.data import PairPool

    try:
        pool = PairPool(cfg.pairs)
        for c in real_clips:
            for tgt in pool.load(c["clip_id"])["targets"]:
                real_feats.append(tgt[: cfg.window])
                real_y.append(STYLES.index(c["style"]))
                real_c.append(c["content"])
                real_ds.append(c["dataset"])
    except DataError:
        pass
    sanity = {}
    if real_feats:
        lg = judges.style_logits(real_feats, real_c)
        ds = np.array(real_ds)
        for name, v in lg.items():
            sanity[name] = {"all": M.topk_accuracy(v, np.array(real_y))}
            for d in ("bandai-1", "bandai-2"):
                sel = ds == d
                if sel.any():
                    sanity[name][d] = M.topk_accuracy(v[sel], np.array(real_y)[sel])
        c_lg = ev.logits(ev.content, real_feats)
        sanity["content classifier"] = {"all": M.content_accuracy(c_lg, np.array([CONTENTS.index(c) for c in real_c]))}
        sanity["n"] = len(real_feats)

    shape = shape_response(runner, cfg)
    emb = style_embeddings(stylizer, cache, cfg, quick_limit)
    routing = routing_table(emb)
    tsne = tsne_of(emb, cfg.seed)
    results = {
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
        "eval_set": {"path": str(Path(cfg.set_path).relative_to(REPO)) if Path(cfg.set_path).is_relative_to(REPO)
                     else cfg.set_path, "sha256_12": set_digest(cfg.set_path), "triplets": len(trips),
                     "bodies": {b: int(sum(t.body == b for t in trips)) for b in PRESETS},
                     "styles": {s: int(sum(STYLES[y] == s for y in runner.style_label)) for s in STYLES
                                if any(STYLES[y] == s for y in runner.style_label)}},
        "main": main_key,
        "methods": table,
        "presets": {"morphostyle": presets, "plain": plain_presets},
        "shape_response": shape,
        "gate": gate,
        "injection": {k: float(np.mean([o.offset_ratio for o in v])) for k, v in methods.items()
                      if v and v[0] is not None and v[0].offset_ratio is not None},
        "ablations": {k: {kk: vv for kk, vv in v.items() if kk != "tsne"}
                      | {"silhouette_cosine": v["tsne"]["silhouette_cosine"]} for k, v in ablation_info.items()},
        "routing": routing,
        "tsne": {"silhouette_cosine": tsne["silhouette_cosine"], "perplexity": tsne["perplexity"],
                 "n": len(tsne["styles"])},
        "judges": judges.info | {"sanity_real_test": sanity, "evaluators": ev.source},
        "real_reference_windows": len(real_emb),
        "routing_k": stylizer.model.cfg.routing.k,
        "embed_dim": int(real_emb.shape[1]),
    }
    if cfg.references:
        results["cross_dataset"] = cross_dataset(runner, judges, cfg, real_emb)
    results["seconds"] = round(time.time() - t0, 1)
    results["_plots"] = {"tsne": tsne, "emb_styles": emb["styles"],
                         "ablation_tsne": {k: v["tsne"] for k, v in ablation_info.items()}}
    return results
