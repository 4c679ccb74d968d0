"""A picture of the presets' rest skeletons side by side (matplotlib, headless Agg backend).

Each preset's skeleton (canonical rest pose, Y up, seen from the front) is drawn at its own
horizontal slot, feet on a common floor, with its name and height. Metres on the axes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from morphostyle.motion.body.presets import PRESETS
from morphostyle.motion.body.shape_model import ShapeModel
from morphostyle.motion.skeleton import PARENTS


def presets_picture(out: str | Path = "docs/img/body_presets.png") -> Path:
    """Write the PNG and return its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    model = ShapeModel.load()
    names = list(PRESETS)
    betas = np.stack([PRESETS[n].array for n in names])
    ev = model.evaluate(betas)
    joints = ev["joints"].astype(np.float64)  # (P, 22, 3)
    heights = ev["measurements"][:, 0]
    fig, ax = plt.subplots(figsize=(1.6 * len(names), 4.2), dpi=110)
    for i, (name, pos) in enumerate(zip(names, joints, strict=True)):
        pos = pos - np.array([0.0, pos[:, 1].min(), 0.0])
        x0 = 0.75 * i
        for j, p in enumerate(PARENTS):
            if p >= 0:
                ax.plot([x0 - pos[p, 0], x0 - pos[j, 0]], [pos[p, 1], pos[j, 1]], color="tab:blue", lw=2)
        ax.scatter(x0 - pos[:, 0], pos[:, 1], s=6, color="k", zorder=3)
        ax.text(x0, -0.12, f"{name}\n{heights[i] * 100:.0f} cm", ha="center", va="top", fontsize=9)
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_aspect("equal")
    ax.set_ylim(-0.35, 1.75)
    ax.set_xlim(-0.5, 0.75 * (len(names) - 1) + 0.5)
    ax.set_xticks([])
    ax.set_ylabel("m (joint heights; the head top is above the head joint)")
    ax.set_title("MorphoStyle body presets: 22-joint rest skeletons from the Anny shape model")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
