"""Scoring: every measure of one method over the evaluation set, per body preset, and the shape response.

``score`` applies every judge (``judges.Judges``: classifiers A, B, B leave-content-out, the statistics
judges) and every measure of ``measures`` to one method's outputs; ``group_scores`` splits the main
numbers by body preset (the paper's Table S6); ``shape_response`` runs the first ``n_swap`` triplets on
six bodies (beta-swap, beta-corr). Shape measures are taken both on the decoder's own output (positions
recovered from its features, before ``finish`` replaces bone lengths: the model's real shape error) and on
the final joints (exact by construction).
"""

from __future__ import annotations

import numpy as np

from morphostyle.model.eval import measures as M
from morphostyle.model.eval.evalset import PRESETS, SWAP_BODIES, EvalConfig
from morphostyle.model.eval.judges import Judges
from morphostyle.model.eval.runner import Output, Runner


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


def group_scores(per: dict, outs: list[Output], runner: Runner, targets: list[np.ndarray],
                 real_emb: np.ndarray) -> dict:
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
