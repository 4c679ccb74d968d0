"""Checks of the model's parts on one split, measured from a checkpoint folder (``morphostyle eval --parts``).

``morphostyle eval --parts [backbone aux sra bvh] [--split test] [--weights model/weights] [--alphas 0 0.5 1]
[--out runs/report]`` (no part named: all four) runs ``run_parts``, which prints each part and writes
``<out>/report.json`` (parts already there from an earlier run are kept):

* ``backbone``: reconstruction MPJPE (mm, root-relative and global), bone-length error against the
  target body (cm), codebook perplexity and fraction of the FSQ codes used, on the first 196 rows
  of every clip of the split on every pool body (shorter clips edge-padded, padded rows not counted);
  when the style branch has its own decoder (``mpsm.decoder_tune``), the same through it
  (``tuned_decoder``: the model's plain reconstruction);
* ``aux``: alignment R@1/R@3 (groups of 32) and the accuracies of style classifiers A, B and the
  content classifier (every clip of the split on every pool body);
* ``sra``: for each labelled clip (first <= 196 rows, on its first sampled pool body) and each
  requested style y != its own, the rate at which style classifier B (never used in training) assigns
  y to the output at each alpha (default 0, 0.5, 1), and the content classifier's accuracy on those
  outputs; alpha = 0 is the un-stylised reconstruction, so its rate is the baseline; also the decoder's
  bone-length MAE against the target body (cm, before the Stylizer makes bones exact). With
  ``--split val --weights FOLDER`` it compares style-branch runs without touching the test split (a
  FOLDER holding only a run's ``style`` and ``presets`` takes the rest from the shipped weights);
* ``bvh``: a real Bandai test walk stylised (``Stylizer.stylize``, alpha 1) with every style preset onto
  the ``child`` and ``tall`` bodies and written as a BVH of the target skeleton (``motion.bvh``), as
  ``morphostyle stylize`` writes it; each BVH is read back with the motion core and checked for the
  target bone lengths (max error, mm) and feet on the floor (lowest foot height over the clip, and the
  median over frames of the lower foot's height, cm).

* ``general``: every CMU clip with every preset (B's requested-style rate) and the test references'
  nearest preset, per dataset (``report_general``);
* ``lodo``: leave-dataset-out, for a style branch and a B trained without one dataset (``report_lodo``;
  ``--lodo-dataset``, default bandai-1; not part of the default set: it needs such weights).

The backbone, aux and sra parts always run on the split given (``test`` by default); ``bvh`` always uses
a test walk.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch

from morphostyle.canonical import FPS
from morphostyle.model.checkpoint import load_module
from morphostyle.model.infer.stylizer import Stylizer
from morphostyle.model.nets.backbone import Backbone
from morphostyle.model.train.common import CAPTIONS_CACHE
from morphostyle.model.train.data import EVAL_WINDOW, PairPool, WindowData, caption_embeddings, load_clips
from morphostyle.motion.data.dataset import ClipCache
from morphostyle.motion.data.labels import STYLES

PARTS = ("backbone", "aux", "sra", "bvh", "general", "lodo")
BVH_BODIES = ("child", "tall")


def split_data(cache: ClipCache, pool: PairPool, split: str = "test") -> WindowData:
    """Every clip of ``split`` with its pool bodies, normalised with the cache's train Mean/Std."""
    return WindowData(load_clips(cache, pool, cache.split(split)), *cache.stats())


@torch.no_grad()
def plain_predictions(model: Backbone, data: WindowData, weights: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Classifier B's and the content classifier's labels for the plain reconstruction of every labelled
    clip's first ``EVAL_WINDOW`` rows on its first sampled pool body, edge-padded to a full window and
    cropped to a multiple of 4 as ``report_sra`` does at alpha 0 -> (clip indices, B labels, content
    labels), each (n,)."""
    clf_b, _ = load_module(Stylizer.resolve_checkpoint(weights, "style_classifier_b.safetensors"), "style_classifier_b")
    content_clf, _ = load_module(Stylizer.resolve_checkpoint(weights, "content_classifier.safetensors"),
                                 "content_classifier")
    model.eval()
    idx = np.flatnonzero(data.style >= 0)
    pred_b, pred_c = np.zeros(len(idx), np.int64), np.zeros(len(idx), np.int64)
    for k, i in enumerate(idx):
        w = np.asarray(data.clips[i].features[:EVAL_WINDOW], np.float32)  # (W, 263) raw
        x = np.pad(w, ((0, EVAL_WINDOW - len(w)), (0, 0)), mode="edge")  # (T, 263)
        beta = torch.as_tensor(np.asarray(data.clips[i].betas[1], np.float32))[None]  # (1, 6)
        x_hat = model(model.normalize(torch.from_numpy(x))[None], beta)[0].float()  # (1, T, 263) normalised
        raw = model.denormalize(x_hat)[0, : len(w)]  # (W, 263)
        z = model.normalize(raw[: max(4, len(w) - len(w) % 4)])[None]  # (1, m, 263)
        pred_b[k], pred_c[k] = int(clf_b(z).argmax(1)), int(content_clf(z).argmax(1))
    return idx, pred_b, pred_c


def plain_style_rates(model: Backbone, data: WindowData, weights: Path) -> dict:
    """How often B names the clip's own style (the issue's bar: >= 90 %) and the content classifier its
    content on the plain reconstruction (``plain_predictions``)."""
    idx, pred_b, pred_c = plain_predictions(model, data, weights)
    n = max(len(idx), 1)
    return {"own_style_b": float((pred_b == data.style[idx]).sum() / n),
            "content_accuracy": float((pred_c == data.content[idx]).sum() / n), "clips": int(len(idx))}


def report_backbone(weights: Path, data: WindowData) -> dict:
    from morphostyle.model.train.backbone import evaluate_backbone

    model, _ = load_module(weights / "backbone.safetensors", "backbone")
    out = evaluate_backbone(model, data, torch.device("cpu"), all_bodies=True)
    out["plain"] = plain_style_rates(model, data, weights)
    style_path = weights / "style.safetensors"
    if style_path.is_file():  # a style branch with its own decoder: the plain reconstruction goes through it
        branch, ck = load_module(style_path, "style")
        if branch.tuned is not None:
            model.shape_embed.load_state_dict(branch.tuned.shape_embed.state_dict())
            model.decoder.load_state_dict(branch.tuned.decoder.state_dict())
            out["tuned_decoder"] = evaluate_backbone(model, data, torch.device("cpu"), all_bodies=True)
            out["tuned_decoder"]["plain"] = plain_style_rates(model, data, weights)
    return out


def report_aux(weights: Path, data: WindowData) -> dict:
    from morphostyle.model.train.aux import KINDS, evaluate_aux

    captions = data.captions
    cap = torch.from_numpy(caption_embeddings(captions, CAPTIONS_CACHE))
    out = {}
    for kind in KINDS:
        model, _ = load_module(weights / f"{kind}.safetensors", kind)
        out[kind] = evaluate_aux(kind, model, data, cap, torch.device("cpu"))
    return out


@torch.no_grad()
def report_sra(weights: Path, data: WindowData, alphas: tuple[float, ...] = (0.0, 0.5, 1.0),
               batch: int = 64) -> dict:
    from morphostyle.model.eval import measures as M
    from morphostyle.motion.features import recover_from_ric

    st = Stylizer.load(weights)
    clf_b, _ = load_module(Stylizer.resolve_checkpoint(weights, "style_classifier_b.safetensors"), "style_classifier_b")
    content_clf, _ = load_module(Stylizer.resolve_checkpoint(weights, "content_classifier.safetensors"),
                                 "content_classifier")
    items = []  # (clip index, requested style label index)
    for i in range(len(data.clips)):
        if data.style[i] < 0:
            continue
        for y, name in enumerate(STYLES):
            if name in st.presets and y != data.style[i]:
                items.append((i, y))
    out: dict[str, dict] = {}
    for alpha in alphas:
        hits = content_hits = own_style = 0
        bone: list[float] = []
        plain_cache: dict[int, np.ndarray] = {}
        for a in range(0, len(items), batch):
            chunk = items[a:a + batch]
            if alpha == 0.0:  # the same reconstruction for every y: compute once per clip
                todo = [i for i, _ in chunk if i not in plain_cache]
                if todo:
                    wins = [data.clips[i].features[:EVAL_WINDOW] for i in todo]
                    res = st.stylize_windows(wins, [st.presets[STYLES[0]]] * len(todo),
                                             [data.clips[i].betas[1] for i in todo], [0.0] * len(todo))
                    plain_cache.update(zip(todo, res, strict=True))
                outs = [plain_cache[i] for i, _ in chunk]
            else:
                outs = st.stylize_windows([data.clips[i].features[:EVAL_WINDOW] for i, _ in chunk],
                                          [st.presets[STYLES[y]] for _, y in chunk],
                                          [data.clips[i].betas[1] for i, _ in chunk], [alpha] * len(chunk))
            for (i, y), o in zip(chunk, outs, strict=True):
                n = max(4, len(o) - len(o) % 4)
                x = st.normalize(o[:n])[None]  # (1, n, 263)
                pb = int(clf_b(x).argmax(1))
                hits += pb == y
                own_style += pb == data.style[i]
                content_hits += int(content_clf(x).argmax(1)) == data.content[i]
                bone.append(M.bone_length_mae(recover_from_ric(np.asarray(o, np.float32)), data.clips[i].bones[1]))
        n = len(items)
        out[f"alpha={alpha:g}"] = {"sra_requested": hits / n, "rate_own_style": own_style / n,
                                   "content_accuracy": content_hits / n, "pairs": n,
                                   "bone_mae_decoder_cm": float(np.mean(bone))}
    out["clips"] = len({i for i, _ in items})
    out["body"] = "each clip's first sampled pool body"
    return out


def nearest_preset(st: Stylizer, names: list[str], code: torch.Tensor) -> str:
    """The preset among ``names`` whose code is nearest (cosine) to a style code (S,)."""
    presets = torch.stack([st.presets[n] for n in names])  # (P, S)
    cos = (presets / presets.norm(dim=1, keepdim=True).clamp_min(1e-12)) @ (code / code.norm().clamp_min(1e-12))
    return names[int(cos.argmax())]


def report_general(weights: Path, cache: ClipCache, alpha: float | None = None, batch: int = 64) -> dict:
    """Beyond the training performers: (1) every CMU clip (other performers, another rig) stylised with every
    preset on the neutral body at the shipped default alpha, classifier B's requested-style rate; (2) the style
    codes of the labelled test references (no caption) against the presets: the nearest preset (cosine) is the
    reference's own style how often, per dataset (Bandai 1 and 2 were performed by different people)."""
    st = Stylizer.load(weights)
    clf_b, _ = load_module(Stylizer.resolve_checkpoint(weights, "style_classifier_b.safetensors"), "style_classifier_b")
    a = st.default_alpha if alpha is None else float(alpha)
    beta = st.body("neutral").beta
    names = [n for n in STYLES if n in st.presets]
    items = [(c["clip_id"], y) for c in cache.clips if c["dataset"] == "cmu" for y in names]
    hits, per_style = 0, {n: [0, 0] for n in names}
    for k in range(0, len(items), batch):
        chunk = items[k : k + batch]
        wins = [cache.load(cid)["features"][:EVAL_WINDOW] for cid, _ in chunk]
        outs = st.stylize_windows(wins, [st.presets[y] for _, y in chunk], [beta] * len(chunk), [a] * len(chunk))
        for (_, y), o in zip(chunk, outs, strict=True):
            n = max(4, len(o) - len(o) % 4)
            ok = STYLES[int(clf_b(st.normalize(o[:n])[None]).argmax(1))] == y
            hits += ok
            per_style[y][0] += ok
            per_style[y][1] += 1
    nearest: dict[str, list[int]] = {}
    for c in cache.split("test"):
        if not c.get("style") or c["style"] not in names:
            continue
        code = st.style_code(cache.load(c["clip_id"])["features"][:EVAL_WINDOW])  # (S,)
        pick = nearest_preset(st, names, code)
        nearest.setdefault(c["dataset"], [0, 0])
        nearest[c["dataset"]][0] += pick == c["style"]
        nearest[c["dataset"]][1] += 1
    return {"alpha": a, "cmu_pairs": len(items), "cmu_sra_requested": hits / max(len(items), 1),
            "cmu_sra_per_style": {k: v[0] / max(v[1], 1) for k, v in per_style.items()},
            "nearest_preset_accuracy": {d: v[0] / max(v[1], 1) for d, v in sorted(nearest.items())},
            "nearest_preset_references": {d: v[1] for d, v in sorted(nearest.items())},
            "chance": 1 / len(names)}


@torch.no_grad()
def report_lodo(weights: Path, cache: ClipCache, dataset: str = "bandai-1", alpha: float | None = None,
                batch: int = 64) -> dict:
    """Leave-dataset-out: ``weights`` holds a style branch (style + presets) and a classifier B trained
    without any clip of ``dataset`` (``morphostyle train style|aux --exclude-dataset``). Every clip of
    ``dataset`` (all its splits: neither the branch nor B saw any) whose style is one both it and the other
    datasets have is a content; each is stylised on the neutral body, at the shipped default alpha, with a
    reference of every other such style from ``dataset`` (rotating through that style's clips); B's
    requested-style rate and the content classifier's accuracy on the outputs (and on the same pairs at
    alpha 0, the plain reconstruction), and how often the reference's code lands nearest (cosine) the preset
    of its own style; and B's rate on the held-out clips themselves (``real_own_style_b``: what the judge can
    recognise of those performers' styles at all). ``alpha`` None: the branch's own default."""
    from morphostyle.errors import DataError
    from morphostyle.model.checkpoint import read_checkpoint

    b_path = Stylizer.resolve_checkpoint(weights, "style_classifier_b.safetensors")
    for name, path in (("style branch", weights / "style.safetensors"), ("classifier B", b_path)):
        left = read_checkpoint(path).extra.get("exclude_dataset") if path.is_file() else None
        if left != dataset:
            raise DataError(f"the {name} at {path} was not trained without {dataset!r} (exclude_dataset: {left!r})",
                            f"train it with --exclude-dataset {dataset} and put it in {weights}")
    st = Stylizer.load(weights)
    clf_b, _ = load_module(b_path, "style_classifier_b")
    content_clf, _ = load_module(Stylizer.resolve_checkpoint(weights, "content_classifier.safetensors"),
                                 "content_classifier")
    from morphostyle.motion.data.labels import CONTENTS

    others = {c["style"] for c in cache.clips if c["dataset"] != dataset and c.get("style")}
    held = [c for c in cache.clips if c["dataset"] == dataset and c.get("style") in others]
    shared = sorted({c["style"] for c in held})
    if len(shared) < 2:
        raise DataError(f"{dataset!r} has {len(shared)} style label(s) the other datasets also have: nothing to "
                        "transfer between", "leave out a labelled dataset (bandai-1 or bandai-2)")
    by_style = {y: [c for c in held if c["style"] == y] for y in shared}
    a = st.check_alpha(alpha)  # None: the branch's own default
    beta = st.body("neutral").beta
    codes = {c["clip_id"]: st.style_code(cache.load(c["clip_id"])["features"][:EVAL_WINDOW]) for c in held}
    items, turn = [], dict.fromkeys(shared, 0)
    for c in held:
        for y in shared:
            if y != c["style"]:
                ref = by_style[y][turn[y] % len(by_style[y])]
                turn[y] += 1
                items.append((c, y, ref["clip_id"]))
    def score(alpha: float) -> tuple[float, float]:
        hits = content_hits = content_n = 0
        for k in range(0, len(items), batch):
            chunk = items[k : k + batch]
            wins = [cache.load(c["clip_id"])["features"][:EVAL_WINDOW] for c, _, _ in chunk]
            outs = st.stylize_windows(wins, [codes[r] for _, _, r in chunk], [beta] * len(chunk),
                                      [alpha] * len(chunk))
            for (c, y, _), o in zip(chunk, outs, strict=True):
                n = max(4, len(o) - len(o) % 4)
                x = st.normalize(o[:n])[None]
                hits += STYLES[int(clf_b(x).argmax(1))] == y
                if c.get("content") in CONTENTS:
                    content_n += 1
                    content_hits += CONTENTS[int(content_clf(x).argmax(1))] == c["content"]
        return hits / max(len(items), 1), content_hits / max(content_n, 1)

    (sra, content), (sra0, content0) = score(a), score(0.0)
    # the judge's own reach: how often B (trained without the dataset) names the style of the held-out clips as
    # they were performed. Outputs that carry a held-out reference's style as its performer showed it are
    # recognised about as often; a rate above it needs outputs more typical of a style than the real clips.
    real_hits = 0
    for c in held:
        w = cache.load(c["clip_id"])["features"][:EVAL_WINDOW]
        n = max(4, len(w) - len(w) % 4)
        real_hits += STYLES[int(clf_b(st.normalize(w[:n])[None]).argmax(1))] == c["style"]
    names = [n for n in shared if n in st.presets]
    near = [nearest_preset(st, names, codes[c["clip_id"]]) == c["style"] for c in held]
    return {"dataset": dataset, "alpha": a, "styles": shared, "clips": len(held), "pairs": len(items),
            "sra_requested": sra, "content_accuracy": content,
            "plain": {"sra_requested": sra0, "content_accuracy": content0},  # the same pairs at alpha 0
            "real_own_style_b": real_hits / max(len(held), 1),  # B on the held-out clips themselves (its reach)
            "nearest_preset_accuracy": float(np.mean(near)) if near else 0.0, "chance": 1 / max(len(shared), 1)}


def find_walk(cache: ClipCache) -> dict:
    """A Bandai test walk (neutral-style if there is one)."""
    walks = [c for c in cache.split("test") if c["dataset"].startswith("bandai") and c["content"] == "walk"]
    if not walks:
        walks = [c for c in cache.clips if c["dataset"].startswith("bandai") and c["content"] == "walk"]
    walks.sort(key=lambda c: (c["style"] != "normal", c["clip_id"]))
    return walks[0]


def report_bvh(weights: Path, cache: ClipCache, out_dir: Path, data_root: Path) -> dict:
    from morphostyle.motion.body.presets import preset
    from morphostyle.motion.body.shape_model import skeleton_for
    from morphostyle.motion.bvh import BVH, read_bvh, write_bvh
    from morphostyle.motion.convert import load_canonical
    from morphostyle.motion.retarget import FOOT_JOINTS
    from morphostyle.motion.skeleton import bone_lengths_of

    walk = find_walk(cache)
    source = f"{data_root / walk['archive']}::{walk['member']}"
    st = Stylizer.load(weights)
    content = load_canonical(source).positions  # (T, 22, 3)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for body in BVH_BODIES:
        skel = skeleton_for(preset(body))
        target, names = skel.bone_lengths, skel.names
        for style in st.presets:
            path = out_dir / f"walk_{style}_{body}.bvh"
            res = st.stylize(content, style, body, 1.0)
            write_bvh(path, BVH.from_skeleton(res.rest, res.rotations, res.joints[:, 0], fps=FPS))
            bvh = read_bvh(path, units="m").reordered(names)  # the canonical joint order
            pos, _ = bvh.global_positions()  # (T, 22, 3)
            bone_err = float(np.abs(bone_lengths_of(pos, bvh.parents)[:, 1:] - target[1:]).max())
            feet = pos[:, list(FOOT_JOINTS), 1]  # (T, 4)
            rows.append({"style": style, "body": body, "frames": int(len(pos)),
                         "bone_err_max_mm": bone_err * 1000, "lowest_foot_cm": float(feet.min() * 100),
                         "median_lower_foot_cm": float(np.median(feet.min(axis=1)) * 100)})
    return {"clip": walk["clip_id"], "source": source, "files": len(rows),
            "bone_err_max_mm": max(r["bone_err_max_mm"] for r in rows),
            "lowest_foot_cm_range": [min(r["lowest_foot_cm"] for r in rows), max(r["lowest_foot_cm"] for r in rows)],
            "median_lower_foot_cm_max": max(r["median_lower_foot_cm"] for r in rows), "rows": rows}


def run_parts(parts: list[str], weights: Path, cache: ClipCache, pool: PairPool, data_root: Path, out: Path,
              split: str = "test", alphas: tuple[float, ...] = (0.0, 0.5, 1.0), lodo_dataset: str = "bandai-1",
              lodo_alpha: float | None = None) -> dict:
    """Run ``parts`` in order, printing each and rewriting ``out/report.json`` after each; returns the report."""
    out.mkdir(parents=True, exist_ok=True)
    data = split_data(cache, pool, split) if set(parts) & {"backbone", "aux", "sra"} else None
    path = out / "report.json"
    result = json.loads(path.read_text()) if path.exists() else {}
    for part in parts:
        t0 = time.perf_counter()
        if part == "backbone":
            r = report_backbone(weights, data)
        elif part == "aux":
            r = report_aux(weights, data)
        elif part == "sra":
            r = report_sra(weights, data, tuple(alphas))
        elif part == "general":
            r = report_general(weights, cache)
        elif part == "lodo":
            r = report_lodo(weights, cache, lodo_dataset, lodo_alpha)
        else:
            r = report_bvh(weights, cache, out / "bvh", data_root)
        r["seconds"] = round(time.perf_counter() - t0, 1)
        r["split"] = split
        result[part] = r
        print(json.dumps({part: {k: v for k, v in r.items() if k != "rows"}}, indent=1, default=float))
        path.write_text(json.dumps(result, indent=1, default=float))
    return result


if __name__ == "__main__":
    raise SystemExit("python -m morphostyle.model.eval.parts is now 'morphostyle eval --parts [PART ...]' "
                     "(same options; see morphostyle eval --help)")
