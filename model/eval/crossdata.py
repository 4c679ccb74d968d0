"""Cross-dataset style references: MorphoStyle and style copy scored with references from a BVH folder.

``load_label_map`` reads the JSON or TOML map from BVH file name to style label; ``cross_dataset`` converts
each reference with ``motion.convert.load_canonical`` (any rig), pairs it with content clips of the
evaluation set (seeded), bodies round-robin over the presets, and scores both methods with the judges.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from morphostyle.errors import DataError
from morphostyle.model.eval import measures as M
from morphostyle.model.eval.evalset import PRESETS, EvalConfig
from morphostyle.model.eval.judges import Judges
from morphostyle.model.eval.runner import Output, Runner, judge_features
from morphostyle.motion.data.labels import STYLES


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
        fin = st.finish(st.denormalize(x_hat)[0, : len(w)], body, cfg.alpha, source=w)
        rows["morphostyle"].append(Output(fin.joints, judge_features(fin.joints)))
        copy = retarget(pos, body.skeleton).positions
        rows["style_copy"].append(Output(copy, judge_features(copy)))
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
