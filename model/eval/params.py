"""Parameter counts per module for both configurations, next to the paper's (paper Table S1).

``python -m morphostyle.model.eval.params`` prints, for ``paper`` and ``small``, the trainable and
frozen parameter counts of every module of the generator (backbone parts, alignment model, each
style-branch part) and of the three classifiers. The paper reports about 4.25 M parameters for the
style branch in its configuration; its per-module numbers do not follow from the layer sizes it
states, so we build the stated layers and report what they count.
"""

from __future__ import annotations

import argparse

from torch import nn

from morphostyle.model.config import CONFIGS, ModelConfig
from morphostyle.model.nets.classifiers import ConvAttentionClassifier, TransformerClassifier
from morphostyle.model.nets.generator import MorphoStyle

PAPER_STYLE_BRANCH = 4.25e6  # the paper's stated style-branch size


def count(module: nn.Module) -> tuple[int, int]:
    """(trainable, frozen) parameter counts."""
    t = sum(p.numel() for p in module.parameters() if p.requires_grad)
    f = sum(p.numel() for p in module.parameters() if not p.requires_grad)
    return t, f


def table(cfg: ModelConfig) -> list[tuple[str, int, int]]:
    """Rows (module, trainable, frozen) for ``cfg``; frozen = frozen in the style stage."""
    m = MorphoStyle(cfg)
    b, s = m.backbone, m.style
    rows: list[tuple[str, nn.Module]] = [
        ("backbone.encoder (+ pre-quant)", nn.ModuleList([b.encoder, b.pre_quant])),
        ("backbone.decoder (+ post-quant)", nn.ModuleList([b.decoder, b.post_quant])),
        ("backbone.shape_embed phi", b.shape_embed),
        ("alignment.motion M", m.alignment.motion),
        ("alignment.text T (projection)", m.alignment.text),
        ("style.encoder E_s", s.encoder),
        ("style.null token", s.null),
        ("style.router (f_j + identities)", s.router),
        ("style.fusion MLP", s.fusion),
        ("style.mpsm offset r (W_down, W_up, b)", nn.ModuleList([s.mpsm.down, s.mpsm.up])),
        ("style.mpsm gate f_g", s.mpsm.gate_net),
        ("style branch (total)", s),
        ("generator (total)", m),
    ]
    out = [(name, *count(mod)) for name, mod in rows]
    for name, mod in [("style classifier A", TransformerClassifier(cfg.style_clf_a, cfg.num_styles)),
                      ("style classifier B", ConvAttentionClassifier(cfg.style_clf_b, cfg.num_styles)),
                      ("content classifier", ConvAttentionClassifier(cfg.content_clf, cfg.num_contents))]:
        out.append((name, 0, sum(p.numel() for p in mod.parameters())))  # frozen in the style stage
    return out


def format_table(names: list[str] | None = None) -> str:
    names = names or list(CONFIGS)
    tables = {n: table(CONFIGS[n]) for n in names}
    head = f"{'module':40s}" + "".join(f"{n + ' trainable':>18s}{n + ' frozen':>16s}" for n in names)
    lines = [head, "-" * len(head)]
    for i, (row, *_) in enumerate(tables[names[0]]):
        line = f"{row:40s}"
        for n in names:
            _, t, f = tables[n][i]
            line += f"{t:18,d}{f:16,d}"
        lines.append(line)
    lines.append(f"{'paper, style branch (stated)':40s}{PAPER_STYLE_BRANCH:18,.0f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="morphostyle.model.eval.params", description=__doc__.splitlines()[0])
    ap.add_argument("--config", choices=list(CONFIGS), action="append", help="configuration(s) (default: all)")
    args = ap.parse_args(argv)
    print(format_table(args.config))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
