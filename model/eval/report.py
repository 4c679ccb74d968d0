"""The evaluation report: Markdown tables, PNG plots and a JSON of every number, from ``run_evaluation``.

``write_report(results, efficiency, out_dir, command)`` writes ``out_dir/results.md``,
``out_dir/results.json`` and ``out_dir/img/eval_*.png`` (alpha trade-off, t-SNE of s_g, gate at
contact vs non-contact, routed-joint frequencies per style). Tables follow the paper's where they
apply: the methods side by side (SRA with every judge, content accuracy, FID, diversity,
R-precision, skating, shape), the per-body-preset table (the paper's Table S6), the shape response
(beta-swap, beta-corr), the alpha sweep, efficiency (parameters, FLOPs, latency) and the analysis
(gate, routing, t-SNE). The paper's figures that we know (``PAPER``) are put beside ours with their
source; where we do not know one we say so. The acceptance bars (``bars``) are checked from the numbers,
never typed in.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

PAPER = {  # figures the project's issue/design quote from the paper (nothing else is known here)
    "bone_mae_cm": 1.91,
    "beta_corr": 0.33,
    "gate_contact": 0.32,
    "gate_non_contact": 0.46,
    "sra_alpha_range": "67 % -> 86 % over its alpha sweep",
    "style_branch_params": 4.25e6,
}


def _f(x, digits: int = 3, pct: bool = False) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "n/a"
    return f"{100 * x:.1f}" if pct else f"{x:.{digits}f}"


def _clean(obj):
    """JSON-safe copy: numpy to python, nan/inf to None, private keys dropped."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items() if not str(k).startswith("_")}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def bars(results: dict) -> list[tuple[str, bool | None, str]]:
    """The evaluation's bars checked on the numbers: (bar, passed, the numbers)."""
    t = results["methods"]
    ms, plain, copy = t[results["main"]], t["plain reconstruction (alpha=0)"], t["style copy"]
    sh = results["shape_response"]
    out = []
    a, b = ms["sra_B"]["top1"], plain["sra_B"]["top1"]
    out.append(("SRA (classifier B) far above plain reconstruction (we read 'far' as >= +10 points)",
                a - b >= 0.10, f"{_f(a, pct=True)} % vs {_f(b, pct=True)} %"))
    a, b = ms["content_acc"], copy["content_acc"]
    out.append(("content accuracy far above style copy's (>= +10 points)", a - b >= 0.10,
                f"{_f(a, pct=True)} % vs {_f(b, pct=True)} %"))
    a, b = ms["foot_skate"], plain["foot_skate"]
    out.append(("foot skating <= plain reconstruction's + 10 %", a <= 1.1 * b + 1e-12,
                f"{_f(a, 4)} vs {_f(b, 4)} m/s (limit {_f(1.1 * b, 4)})"))
    a = ms.get("bone_mae_final")
    out.append(("BoneLen-MAE < 1 cm (MorphoStyle's output: the Stylizer replays the motion on the target "
                "skeleton, exact bones by construction)", a is not None and a < 1.0,
                f"{_f(a, 4)} cm (decoder output before that step: {_f(ms.get('bone_mae_decoder'), 2)} cm)"))
    a = ms.get("bone_mae_decoder")
    out.append(("BoneLen-MAE < 1 cm on the decoder output alone (our stricter reading: how well the network "
                "itself fits the body)", a is not None and a < 1.0,
                f"{_f(a, 2)} cm (plain reconstruction: {_f(plain.get('bone_mae_decoder'), 2)} cm)"))
    a = sh.get("beta_corr_decoder")
    out.append(("beta-corr > 0.9 (decoder output)", a is not None and a > 0.9,
                f"{_f(a)} (final output: {_f(sh.get('beta_corr_final'))})"))
    return out


# ----------------------------------------------------------------------------------- plots

def _plots(results: dict, img: Path) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    img.mkdir(parents=True, exist_ok=True)
    files = {}
    t = results["methods"]
    # alpha trade-off
    alphas = [0.0] + list(results["config"]["alphas"])
    keys = ["plain reconstruction (alpha=0)"] + [f"MorphoStyle alpha={a:g}" for a in results["config"]["alphas"]]
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for judge, mk in (("B", "o-"), ("B-LCO", "s--"), ("A", "^:")):
        fid = [t[k]["fid"] for k in keys]
        sra = [100 * t[k][f"sra_{judge}"]["top1"] for k in keys]
        ax.plot(fid, sra, mk, label=f"classifier {judge}" + (" (training guidance)" if judge == "A" else ""))
        if judge == "B":
            for a, x, y in zip(alphas, fid, sra, strict=True):
                ax.annotate(f"{a:g}", (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xlabel("FID (alignment space, lower is better)")
    ax.set_ylabel("SRA top-1 (%)")
    ax.set_title("alpha trade-off (labels: alpha)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(img / "eval_alpha_tradeoff.png", dpi=120)
    plt.close(fig)
    files["alpha"] = "eval_alpha_tradeoff.png"
    # t-SNE
    panels = [("MorphoStyle (shipped)", results["_plots"]["tsne"])]
    panels += [(f"ablation: {k}", v) for k, v in results["_plots"].get("ablation_tsne", {}).items()]
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 5), squeeze=False)
    cmap = plt.get_cmap("tab20")
    for ax, (title, ts) in zip(axes[0], panels, strict=True):
        xy, styles = np.asarray(ts["xy"]), np.array(ts["styles"])
        for i, s in enumerate(sorted(set(styles))):
            sel = styles == s
            ax.scatter(xy[sel, 0], xy[sel, 1], s=10, color=cmap(i % 20), label=f"{s} ({sel.sum()})")
        ax.set_title(f"t-SNE of s_g, {title}\nsilhouette (cosine) {_f(ts['silhouette_cosine'])}", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0][0].legend(fontsize=6, markerscale=1.5, loc="best")
    fig.tight_layout()
    fig.savefig(img / "eval_tsne.png", dpi=120)
    plt.close(fig)
    files["tsne"] = "eval_tsne.png"
    # gate
    g = results["gate"]
    fig, ax = plt.subplots(figsize=(4.5, 3.5))
    ours = [g["contact"] or 0.0, g["non_contact"] or 0.0]
    x = np.arange(2)
    ax.bar(x - 0.18, ours, 0.36, label="ours")
    ax.bar(x + 0.18, [PAPER["gate_contact"], PAPER["gate_non_contact"]], 0.36, label="paper (claimed)")
    ax.set_xticks(x, [f"foot contact (n={g['n_contact']})", f"no contact (n={g['n_non_contact']})"])
    ax.set_ylabel("mean temporal gate g")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(img / "eval_gate.png", dpi=120)
    plt.close(fig)
    files["gate"] = "eval_gate.png"
    # routing
    from morphostyle.motion.skeleton import JOINT_NAMES

    rt = results["routing"]
    styles_r = sorted(rt)
    mat = np.array([rt[s]["freq"] for s in styles_r])
    fig, ax = plt.subplots(figsize=(9, 0.35 * len(styles_r) + 2))
    im = ax.imshow(mat, aspect="auto", vmin=0, vmax=1, cmap="viridis")
    ax.set_yticks(range(len(styles_r)), [f"{s} ({rt[s]['n']})" for s in styles_r], fontsize=7)
    ax.set_xticks(range(len(JOINT_NAMES)), JOINT_NAMES, rotation=90, fontsize=7)
    ax.set_title(f"fraction of references routing each joint (K = {results['routing_k']})")
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    fig.savefig(img / "eval_routing.png", dpi=120)
    plt.close(fig)
    files["routing"] = "eval_routing.png"
    return files


# -------------------------------------------------------------------------------- markdown

def _methods_table(results: dict) -> list[str]:
    t = results["methods"]
    head = ("| method | n | SRA B top-1 | SRA B top-3 | SRA B-LCO top-1 | SRA B-LCO top-3 | SRA A top-1 (training "
            "judge) | SRA LR stats | SRA LR stats LCO | content acc | FID | diversity | R-prec top-1/2/3 | foot skate "
            "(m/s) | skating ratio | BoneLen-MAE dec. (cm) | BoneLen-T-Std dec. (cm) |")
    ncol = head.count("|") - 1
    lines = [head, "|" + "---|" * ncol]
    for name, r in t.items():
        if not r.get("n"):
            lines.append(f"| {name} | 0 |" + " n/a |" * (ncol - 2))
            continue
        rp = r["r_precision"]
        bold = "**" if name == results["main"] else ""
        lines.append(
            f"| {bold}{name}{bold} | {r['n']} | {_f(r['sra_B']['top1'], pct=True)} "
            f"| {_f(r['sra_B']['top3'], pct=True)} "
            f"| {_f(r['sra_B-LCO']['top1'], pct=True)} | {_f(r['sra_B-LCO']['top3'], pct=True)} "
            f"| {_f(r['sra_A']['top1'], pct=True)} | {_f(r['sra_LR']['top1'], pct=True)} "
            f"| {_f(r['sra_LR-LCO']['top1'], pct=True)} | {_f(r['content_acc'], pct=True)} | {_f(r['fid'])} "
            f"| {_f(r['diversity'])} | {_f(rp.get('top1'), 2)}/{_f(rp.get('top2'), 2)}/{_f(rp.get('top3'), 2)} "
            f"| {_f(r['foot_skate'], 4)} | {_f(r['skating_ratio'], 3)} | {_f(r.get('bone_mae_decoder'), 2)} "
            f"| {_f(r.get('bone_tstd_decoder'), 2)} |")
    return lines


def markdown(results: dict, eff: dict | None, command: str, files: dict[str, str]) -> str:
    cfg = results["config"]
    t = results["methods"]
    main = results["main"]
    L: list[str] = ["# MorphoStyle evaluation results", ""]
    L += [f"Regenerate with `{command}`. On the same machine every number except the timing rows is "
          "deterministic (seeded; the leave-content-out judges are cached in `.cache/eval-judges` and retrained "
          "identically from their seed when that folder is deleted; checked by running the command twice, once "
          "with `--judge-cache` elsewhere, and comparing the two `results.json`: only timings differ). On another "
          "CPU the judges trained during the evaluation (B-LCO and the LR-stats judges) can come out slightly "
          "different (floating-point kernels differ): between an AMD EPYC and an Intel Xeon run of the rows whose "
          "model did not change, up to 1.4 points on those judges' columns, FID and diversity equal to the printed "
          "digits, every other number identical. Timings vary with the load of the shared machine.", ""]
    if eff:
        m = eff["machine"]
        L += [f"Machine: {m['cpu']}, {m['cores']} cores, torch {m['torch']} ({m['threads']} thread(s)), "
              f"device {eff['device']}" + (f", GPU {m['gpu']}" if m.get("gpu") else ", no GPU") + ".", ""]
    es = results["eval_set"]
    L += [f"Evaluation set: `{es['path']}` (sha256 {es['sha256_12']}), {es['triplets']} triplets from the test "
          f"split; bodies {', '.join(f'{k} {v}' for k, v in es['bodies'].items())}; reference styles "
          f"{', '.join(f'{k} {v}' for k, v in es['styles'].items())}. Every method sees the same triplets, each input "
          f"cut to its first {cfg['window']} feature rows. Main row: **{main}** (the shipped inference default). "
          f"Generator: checkpoint `{results.get('checkpoint', {}).get('id', 'n/a')}` "
          f"({json.dumps(results.get('checkpoint', {}).get('style', {}))}); evaluators: "
          f"{json.dumps(results['judges']['evaluators'])}. Run time {results['seconds']} s.",
          ""]
    L += ["Judges: **B** = the shipped independent style classifier B (standard take-based split; never used in "
          "training). **B-LCO** = classifier B retrained leave-content-out: content families "
          f"{'; '.join(', '.join(v['held_out_families']) for v in results['judges']['folds'].values())} "
          f"dealt into {cfg['lco_folds']} folds, each judged by a B trained ({cfg['lco_steps']} steps) without its "
          "fold's families. **A** = style classifier A, the generator's training guidance: labelled as such, it is "
          "not an independent judge. **LR stats** = logistic regression on 88 per-clip statistics of joint heights "
          "and speeds (sanity judge), standard and leave-content-out. FID, diversity and R-precision (groups of 32, "
          f"the content clip's caption) are in the frozen alignment model's {results['embed_dim']}-dim motion space "
          f"(the `small` configuration's; the paper's is 512), against {results['real_reference_windows']} real test "
          "windows on their pair-pool bodies. Foot skating = mean horizontal toe speed over frames with a toe "
          "below 5 cm in two adjacent frames; skating ratio = SMooDi's (0.5 m/s, 5-frame mean). BoneLen on the "
          "decoder's own output (\"dec.\"), before the Stylizer makes bones exact.", ""]
    L += ["## Methods side by side", ""] + _methods_table(results) + [""]
    L += ["Final-output BoneLen-MAE (after exact bones; by construction): "
          + ", ".join(f"{k}: {_f(v.get('bone_mae_final'), 4)} cm" for k, v in t.items() if v.get("n")) + ".", ""]
    L += ["## The paper's claims beside ours", "", "| claim | paper | ours |", "|---|---|---|"]
    ms, sh, g = t[main], results["shape_response"], results["gate"]
    lo, hi = t[f"MorphoStyle alpha={cfg['alphas'][0]:g}"], t[f"MorphoStyle alpha={cfg['alphas'][-1]:g}"]
    L += [f"| BoneLen-MAE (cm) | {PAPER['bone_mae_cm']} | {_f(ms.get('bone_mae_decoder'), 2)} decoder output; "
          f"{_f(ms['bone_mae_final'], 4)} final (exact bones by construction) |",
          f"| beta-corr | {PAPER['beta_corr']} | {_f(sh['beta_corr_decoder'])} decoder; "
          f"{_f(sh['beta_corr_final'])} final |",
          f"| gate at contact / non-contact | {PAPER['gate_contact']} / {PAPER['gate_non_contact']} | "
          f"{_f(g['contact'])} / {_f(g['non_contact'])} |",
          f"| SRA over the alpha sweep | {PAPER['sra_alpha_range']} | B: {_f(lo['sra_B']['top1'], pct=True)} % -> "
          f"{_f(hi['sra_B']['top1'], pct=True)} % (alpha {cfg['alphas'][0]:g} -> {cfg['alphas'][-1]:g}); B-LCO: "
          f"{_f(lo['sra_B-LCO']['top1'], pct=True)} % -> {_f(hi['sra_B-LCO']['top1'], pct=True)} % |"]
    if eff:
        L.append(f"| style-branch parameters | {PAPER['style_branch_params'] / 1e6:.2f} M | "
                 f"{eff['paper_config_style_branch'] / 1e6:.2f} M in our `paper` configuration; "
                 + next(f"{r['trainable'] / 1e6:.2f} M" for r in eff["params"] if r["module"] == "style branch (total)")
                 + f" in the evaluated `{eff['config']}` one |")
    L += [""]
    L += ["## Bars (issue 5)", "", "| bar | passed | numbers |", "|---|---|---|"]
    for bar, ok, nums in bars(results):
        L.append(f"| {bar} | {'yes' if ok else 'NO'} | {nums} |")
    L += [""]
    # presets
    L += ["## Per body preset (cf. the paper's Table S6)", "",
          "| body | n | SRA B top-1 | content acc | FID | foot skate (m/s) | BoneLen-MAE dec. (cm) "
          "| BoneLen-T-Std dec. (cm) | plain recon. BoneLen-MAE dec. (cm) |", "|---|---|---|---|---|---|---|---|---|"]
    for b, r in results["presets"]["morphostyle"].items():
        p = results["presets"]["plain"].get(b, {})
        L.append(f"| {b} | {r['n']} | {_f(r['sra_B_top1'], pct=True)} | {_f(r['content_acc'], pct=True)} | "
                 f"{_f(r['fid'])} | {_f(r['foot_skate'], 4)} | {_f(r['bone_mae_decoder'], 2)} | "
                 f"{_f(r['bone_tstd_decoder'], 2)} | {_f(p.get('bone_mae_decoder'), 2)} |")
    L += ["", "FID per preset uses ~1/5 of the samples in a many-dimensional space: compare presets with each other, "
          "not with the full-set FID.", ""]
    sh = results["shape_response"]
    L += ["## Shape response", "",
          f"The first {sh['n']} triplets, MorphoStyle at alpha = {cfg['alpha']:g}, on each of "
          f"{', '.join(sh['bodies'])}.", "", "| measure | decoder output | final output | paper |", "|---|---|---|---|",
          f"| beta-corr (bone-length shifts from neutral) | {_f(sh['beta_corr_decoder'])} "
          f"| {_f(sh['beta_corr_final'])} | {PAPER['beta_corr']} |"]
    for a, b in (("thin", "heavy"), ("short", "tall")):
        d, f = sh[f"swap_{a}_{b}_decoder"], sh[f"swap_{a}_{b}_final"]
        L.append(f"| beta-swap response {a} <-> {b} (gain, 1 = exact) | {_f(d['mean'])} +- {_f(d['std'])} | "
                 f"{_f(f['mean'])} +- {_f(f['std'])} | not available here |")
    for b in sh["bodies"]:
        L.append(f"| BoneLen-MAE {b} (cm, time-averaged lengths) | {_f(sh['bone_mae_decoder_per_body'][b], 2)} | "
                 f"{_f(sh['bone_mae_final_per_body'][b], 4)} | {PAPER['bone_mae_cm']} (overall) |")
    L += ["", "Size of each body's bone-length change from neutral (cm, norm over 21 bones): "
          + ", ".join(f"{k} {_f(v, 2)}" for k, v in sh["target_shift_norm_cm"].items())
          + ". Thin <-> heavy changes bone lengths very little (weight changes girth, not bones), so its gain is "
          "a ratio of small numbers.", ""]
    # alpha
    L += ["## Alpha sweep (style strength vs realism)", "", "| alpha | SRA B top-1 | SRA B-LCO top-1 | SRA A top-1 | "
          "content acc | FID | foot skate (m/s) |", "|---|---|---|---|---|---|---|"]
    keys = [("0", "plain reconstruction (alpha=0)")] + [(f"{a:g}", f"MorphoStyle alpha={a:g}") for a in cfg["alphas"]]
    for a, k in keys:
        r = t[k]
        L.append(f"| {a} | {_f(r['sra_B']['top1'], pct=True)} | {_f(r['sra_B-LCO']['top1'], pct=True)} | "
                 f"{_f(r['sra_A']['top1'], pct=True)} | {_f(r['content_acc'], pct=True)} | {_f(r['fid'])} | "
                 f"{_f(r['foot_skate'], 4)} |")
    L += ["", f"Paper: SRA {PAPER['sra_alpha_range']}.", "", f"![alpha trade-off](img/{files['alpha']})", ""]
    # judges sanity
    san = results["judges"]["sanity_real_test"]
    if san:
        L += ["## How easy is each judge? (real test clips on their pool bodies)", "",
              "| judge | all | bandai-1 | bandai-2 |", "|---|---|---|---|"]
        for k, v in san.items():
            if k == "n":
                continue
            L.append(f"| {k} | {_f(v.get('all'), pct=True)} | {_f(v.get('bandai-1'), pct=True)} | "
                     f"{_f(v.get('bandai-2'), pct=True)} |")
        L += ["", f"n = {san['n']} windows. Top-1 accuracy against each clip's own label.", ""]
    # efficiency
    if eff:
        L += ["## Efficiency", "", f"Configuration `{eff['config']}`.", "", "| module | trainable | frozen |",
              "|---|---|---|"]
        for r in eff["params"]:
            L.append(f"| {r['module']} | {r['trainable']:,} | {r['frozen']:,} |")
        L += [f"| (paper, stated: style branch of its full-size configuration) | {PAPER['style_branch_params']:,.0f} "
              "| |", ""]
        L += ["| GFLOPs (FlopCounterMode, one 196-frame chunk) | ours |", "|---|---|"]
        for k, v in eff["gflops"].items():
            L.append(f"| {k.replace('_', ' ')} | {v:.3f} |")
        L += ["", f"{eff['note']}. Paper's GFLOPs: not available here.", "",
              f"| latency on {eff['machine']['cpu']} ({eff['machine']['threads']} thread(s), shared with other jobs) "
              "| median ms | p25-p75 ms |", "|---|---|---|"]
        for k, v in eff["latency"].items():
            if isinstance(v, dict):
                extra = f" ({_f(v['per_chunk_ms'], 1)} ms per chunk)" if "per_chunk_ms" in v else ""
                L.append(f"| {k.replace('_', ' ')}{extra} | {_f(v['median_ms'], 1)} | {_f(v['p25_ms'], 1)}-"
                         f"{_f(v['p75_ms'], 1)} |")
        rtf = _f(eff["latency"]["real_time_factor_end_to_end"], 0)
        L += ["", f"End to end, one 196-frame (9.8 s) chunk is stylised {rtf}x faster than real time. "
              "Timing noise: the machine is shared (training jobs ran beside it); "
              "repeat runs agree within the p25-p75 spread shown, not exactly. Paper's latency and hardware: "
              "not available here. GPU: not measured in this run.", ""]
    # analysis
    g = results["gate"]
    L += ["## Analysis", "", "### Temporal gate at foot contact", "",
          "| | ours | paper (claimed) |", "|---|---|---|",
          f"| gate mean at foot-contact code steps (n={g['n_contact']}) | {_f(g['contact'])} "
          f"| {PAPER['gate_contact']} |",
          f"| gate mean at non-contact code steps (n={g['n_non_contact']}) | {_f(g['non_contact'])} | "
          f"{PAPER['gate_non_contact']} |", "",
          "A code step (4 frames) counts as contact when most of its frames have a toe below 5 cm in the "
          "MorphoStyle output.", "", f"![gate](img/{files['gate']})", "",
          f"### Top-5 routed joints per style (K = {results['routing_k']}, test references, first caption)", "",
          "| style | n | top-5 joints (fraction of references) |", "|---|---|---|"]
    for s, r in results["routing"].items():
        L.append(f"| {s} | {r['n']} | " + ", ".join(f"{j} ({f:.2f})" for j, f in r["top"]) + " |")
    ts = results["tsne"]
    abl = results.get("ablations", {})
    if "no-contrastive" in abl:
        other = (f"beside the ablation trained without the contrastive loss (silhouette "
                 f"{_f(abl['no-contrastive']['silhouette_cosine'])})")
    else:
        other = "only ours: no checkpoint trained without the contrastive loss exists (that ablation was not run)"
    L += ["", f"![routing](img/{files['routing']})", "", "### t-SNE of global style embeddings", "",
          f"{ts['n']} labelled test clips; silhouette of the style labels in s_g space (cosine): "
          f"{_f(ts['silhouette_cosine'])}; {other}.", "", f"![t-SNE](img/{files['tsne']})", ""]
    inj = results.get("injection", {})
    if inj:
        L += ["### How far MPSM moves the content code", "", "| row | mean over code steps of abs(c' - c) / abs(c) |",
              "|---|---|"] + [f"| {k} | {_f(v, 4)} |" for k, v in inj.items()] + [""]
    if "cross_dataset" in results:
        cd = results["cross_dataset"]
        L += ["## Cross-dataset style references", "",
              f"{cd['references']} BVH references from `{cd['folder']}` paired with {cd['pairs']} content clips.", "",
              "| method | SRA B top-1 | SRA B-LCO top-1 | SRA LR | content acc | FID | foot skate |",
              "|---|---|---|---|---|---|---|"]
        for meth in ("morphostyle", "style_copy"):
            r = cd[meth]
            L.append(f"| {meth} | {_f(r['sra_B']['top1'], pct=True)} | {_f(r['sra_B-LCO']['top1'], pct=True)} | "
                     f"{_f(r['sra_LR']['top1'], pct=True)} | {_f(r['content_acc'], pct=True)} | {_f(r['fid'])} | "
                     f"{_f(r['foot_skate'], 4)} |")
        L += [""]
    all_abl = {"concatenation injection (w/o MPSM)": "concat", "AdaIN injection": "adain",
               "no temporal gate": "no-gate", "no routing": "no-routing", "K = 22": "k22",
               "no contrastive loss": "no-contrastive", "no shape loss": "no-shape-loss"}
    ran = [k for k, v in all_abl.items() if v in abl]
    missing = [k for k, v in all_abl.items() if v not in abl]
    if abl:
        L += ["## Ablations run", "", "Each is a style-stage run in the `small` configuration with one configuration "
              "change (below: the checkpoint's configuration against the shipped one's; the commands are in "
              "docs/model.md), on the backbone it was trained with (column backbone: `model/weights/v1/` holds the "
              "first backbone, of 2026-12-12, beside the variants trained on it) and the shipped alignment model "
              "and classifiers; its full row is in the methods table.", "",
              "| ablation | backbone | configuration vs shipped | SRA B top-1 | content acc | FID | foot skate (m/s) | "
              "BoneLen-MAE dec. (cm) | gate contact / non-contact | mean offset ratio | s_g silhouette |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
        L.append(f"| shipped | `{results.get('backbone_file', 'model/weights/backbone.safetensors')}` | - | "
                 f"{_f(ms['sra_B']['top1'], pct=True)} | {_f(ms['content_acc'], pct=True)} | "
                 f"{_f(ms['fid'])} | {_f(ms['foot_skate'], 4)} | {_f(ms.get('bone_mae_decoder'), 2)} | "
                 f"{_f(results['gate']['contact'])} / {_f(results['gate']['non_contact'])} | "
                 f"{_f(results.get('injection', {}).get(main), 4)} | "
                 f"{_f(results['tsne']['silhouette_cosine'])} |")
        for k, v in abl.items():
            r = t[v["row"]]
            change = "; ".join(f"`{c}`" for c in v.get("change", [])) or "none"
            L.append(f"| {k} | `{v.get('backbone', '?')}` | {change} | {_f(r['sra_B']['top1'], pct=True)} | "
                     f"{_f(r['content_acc'], pct=True)} | "
                     f"{_f(r['fid'])} | {_f(r['foot_skate'], 4)} | {_f(r.get('bone_mae_decoder'), 2)} | "
                     f"{_f(v['gate']['contact'])} / {_f(v['gate']['non_contact'])} | "
                     f"{_f(v['offset_ratio'], 4)} | {_f(v['silhouette_cosine'])} |")
        L += [""]
    sweeps = [k for k in abl if k not in all_abl.values()]
    L += ["## Rows not run", "",
          f"Ablations run: {', '.join(ran) or 'none'}. Not run: {', '.join(missing) or 'none'}. Further "
          f"configuration rows (sweeps) run: {', '.join(sweeps) or 'none'}; other values of rank, K and style "
          "dropout: not run. Each row costs a style-stage training run (about 8-12 min on this CPU). "
          "GPU latency: no GPU was available.", ""]
    return "\n".join(L)


def write_report(results: dict, eff: dict | None, out_dir: Path | str, command: str) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = _plots(results, out / "img")
    (out / "results.md").write_text(markdown(results, eff, command, files))
    data = _clean({"command": command, "results": results, "efficiency": eff,
                   "bars": [{"bar": b, "passed": p, "numbers": n} for b, p, n in bars(results)]})
    (out / "results.json").write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    return out / "results.md"
