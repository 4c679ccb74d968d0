"""Learning curves of style-stage experiments (scripts/style_experiments.sh) on the validation split.

    python scripts/plot_style_curves.py runs/exp-base runs/exp-film ... [-o docs/img/style_curves.png]
    python scripts/plot_style_curves.py runs/exp-film-tune --store docs/style_curves.json

``--store FILE`` keeps every run's curve in a JSON file (runs measured on an earlier machine, whose folders
are gone, stay in the picture): the runs given replace their entries, the file's other runs are plotted too.

For every run folder: classifier B's requested-style rate and the content classifier's accuracy at
alpha 0.5 and 1 for each measured snapshot (``val-STEP/report.json``, written by the evaluation's
``sra`` part on the val split), and classifier A's accuracy on stylised validation windows from the
training log. Prints the table it plots (Markdown) so the numbers can be quoted with the picture.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def curves(run: Path) -> dict:
    rows = []
    for d in sorted(run.glob("val-*")):
        f = d / "report.json"
        if not f.is_file() or not d.name.split("-", 1)[1].isdigit():  # val-STEP only (not e.g. val-final-alphas)
            continue
        sra = json.loads(f.read_text()).get("sra", {})
        step = int(d.name.split("-", 1)[1])
        row = {"step": step}
        for a in ("0.5", "1"):
            r = sra.get(f"alpha={a}")
            if r:
                row[f"sra@{a}"] = 100 * r["sra_requested"]
                row[f"content@{a}"] = 100 * r["content_accuracy"]
        rows.append(row)
    acc_a = []
    log = run / "log.jsonl"
    if log.is_file():
        for line in log.read_text().splitlines():
            rec = json.loads(line)
            if "val" in rec and "style_acc_a" in rec["val"]:
                acc_a.append((rec["step"], 100 * rec["val"]["style_acc_a"]))
    return {"rows": rows, "acc_a": acc_a}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="*", type=Path)
    ap.add_argument("-o", "--out", type=Path, default=Path("docs/img/style_curves.png"))
    ap.add_argument("--store", type=Path, default=None, help="JSON of every run's curve, read and rewritten")
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = json.loads(args.store.read_text()) if args.store and args.store.is_file() else {}
    data.update({r.name.removeprefix("exp-"): curves(r) for r in args.runs})
    if args.store:
        args.store.write_text(json.dumps(data, indent=1) + "\n")
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.6))
    palette = plt.get_cmap("tab20")
    for i, (name, c) in enumerate(data.items()):
        steps = [r["step"] for r in c["rows"]]
        color = palette(i % 20)  # one colour per run (one legend entry); solid alpha 0.5, dashed alpha 1
        labelled = False
        for a, ls in (("0.5", "-"), ("1", "--")):
            if any(f"sra@{a}" in r for r in c["rows"]):  # the run's first curve carries its legend entry
                axes[0].plot(steps, [r.get(f"sra@{a}") for r in c["rows"]], ls, marker="o", color=color,
                             label=None if labelled else name)
                labelled = True
                axes[1].plot(steps, [r.get(f"content@{a}") for r in c["rows"]], ls, marker="o", color=color)
        if c["acc_a"]:
            axes[2].plot(*zip(*c["acc_a"], strict=True), marker=".", color=color)
    axes[0].set(title="classifier B: requested style (val, %)", xlabel="step")
    axes[1].set(title="content accuracy (val, %)", xlabel="step")
    axes[2].set(title="classifier A on stylised val windows (%)", xlabel="step")
    for ax in axes:
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    handles += [plt.Line2D([], [], color="k", ls="-"), plt.Line2D([], [], color="k", ls="--")]
    labels += ["alpha 0.5 (solid)", "alpha 1 (dashed)"]
    fig.legend(handles, labels, loc="lower center", ncol=7, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.14, 1, 1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print("| run | step | SRA-B a0.5 | content a0.5 | SRA-B a1 | content a1 |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, c in data.items():
        for r in c["rows"]:
            cells = [f"{r[k]:.1f}" if k in r else "" for k in ("sra@0.5", "content@0.5", "sra@1", "content@1")]
            print(f"| {name} | {r['step']} | " + " | ".join(cells) + " |")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
