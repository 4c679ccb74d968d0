"""Render docs/img/results.png: a real Bandai walk (input) and the shipped model's output for two
style/body pairs at the model's default strength, side by side, at three moments of the clip
(``python scripts/render_results.py``)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from PIL import Image

from morphostyle.model.infer.stylizer import Stylizer
from morphostyle.motion.convert import load_canonical
from morphostyle.viewer.renderer import Renderer
from morphostyle.viewer.scene import Actor, Overlay, side_by_side

REPO = Path(__file__).resolve().parents[1]
DATA = Path(sys.argv[1]) if len(sys.argv) > 1 else REPO.parent / "shared" / "data"
WALK = f"{DATA}/bandai-namco/dataset-2/data.zip::data/dataset-2_walk_normal_001.bvh"
PAIRS = (("elderly", "child"), ("exhausted", "tall"))


def main() -> int:
    st = Stylizer.load()
    walk = load_canonical(WALK).positions  # (T, 22, 3)
    alpha = st.default_alpha  # what a user gets without asking
    outs = [st.stylize(walk, style, body, alpha).joints for style, body in PAIRS]
    r = Renderer(480, 360, headless=True)
    tiles = []
    for t in (40, 90, 140):
        actors = [Actor(walk[t] - walk[t, 0] * [1, 0, 1], "input (normal walk)")]
        actors += [Actor(o[t] - o[t, 0] * [1, 0, 1], f"{s} / {b}") for o, (s, b) in zip(outs, PAIRS, strict=True)]
        label = Overlay.status(style=f"alpha {alpha:g}", body=f"frame {t}")
        tiles.append(r.render_frame(side_by_side(actors, 1.0), label))
    out = REPO / "docs" / "img" / "results.png"
    Image.fromarray(np.concatenate(tiles, axis=1)).save(out)
    print(f"wrote {out} (checkpoint {st.checkpoint_id})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
