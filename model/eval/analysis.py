"""Analysis of the style branch: the MPSM gate at foot contact, routed joints per style, t-SNE of s_g.

``gate_contact`` compares the mean gate at code steps that are mostly foot contact with the rest;
``style_embeddings`` encodes every labelled test clip (first window, first caption) into its global style
code s_g and routed joints, which ``routing_table`` (the joints most often routed, per style) and
``tsne_of`` (a seeded 2-D t-SNE and the silhouette of the style labels) summarise.
"""

from __future__ import annotations

import numpy as np
import torch

from morphostyle.model.eval import measures as M
from morphostyle.model.eval.evalset import EvalConfig, labelled
from morphostyle.model.eval.runner import Output


def finite_or_none(x: float | None) -> float | None:
    """``x`` as a float, or None when it is missing or not finite (JSON-safe)."""
    return None if x is None or not np.isfinite(x) else float(x)


def gate_contact(outs: list[Output], down: int) -> dict:
    """Mean MPSM gate at code steps whose frames are mostly foot contact (a toe below 5 cm) vs the rest."""
    on, off = [], []
    for o in outs:
        low = (o.joints[:, list(M.FOOT_TOES), 1] < 0.05).any(axis=1)  # (T,)
        for t, g in enumerate(o.gate):
            frames = low[t * down:(t + 1) * down]
            if len(frames):
                (on if frames.mean() >= 0.5 else off).append(float(g))
    return {"contact": finite_or_none(np.mean(on)) if on else None,
            "non_contact": finite_or_none(np.mean(off)) if off else None,
            "n_contact": len(on), "n_non_contact": len(off),
            "overall": finite_or_none(np.mean(on + off)) if on + off else None}


def style_embeddings(stylizer, cache, cfg: EvalConfig, limit: int | None = None) -> dict:
    """s_g and routed joints of every labelled test clip (first window, first caption)."""
    from morphostyle.model.nets.text_encoder import encode_texts

    clips = sorted(labelled(cache.split("test")), key=lambda c: c["clip_id"])[:limit]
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
