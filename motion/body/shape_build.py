"""Build the compact shape model (``assets/shape_model.npz``) from the Anny body model.

This is the only module that imports Anny (lazily, inside functions; install the ``body`` extra).
It evaluates Anny's rest body (``rig="anny"``, ``skinning_method="lbs"``, default phenotypes) on
the 288 nodes of Anny's own phenotype interpolation grid plus a few hundred random phenotypes,
maps each body's rig onto the 22 canonical joints (``JOINT_MAP`` below), measures the body, and
writes a numpy file that ``shape_model.ShapeModel`` evaluates without Anny.

Frames: Anny is Z up, facing -Y, +X on the body's left, in an A-pose; we convert to Y up, +Z
forward, +X left with ``(x, y, z)_ours = (x, z, -y)_anny`` (a proper rotation), metres.

Joint map (Anny "anny"/MakeHuman default rig bone heads -> SMPL joints):

* ``left_hip``/``right_hip``: ``upperleg01.L/R`` head (hip joint centre);
  ``pelvis``: the midpoint of the two hip joints (HumanML3D's hips sit level with the pelvis);
* ``*_knee``: ``lowerleg01`` head; ``*_ankle``: ``foot`` head; ``*_foot``: the mean of the five
  ``toeN-1`` heads (the ball of the foot, where SMPL's foot joint is);
* ``spine1/2/3``: points on the polyline pelvis -> spine04 -> spine03 -> spine02 -> spine01 ->
  neck01 at the arc-length fractions of the canonical skeleton (0.239, 0.498, 0.602), so every
  body's spine is divided the same way;
* ``neck``: ``neck01`` head; ``head``: ``head`` head (skull base);
* ``*_collar``: the middle of the ``clavicle`` bone (its head and ``shoulder01``'s head);
  ``*_shoulder``: ``upperarm01`` head; ``*_elbow``: ``lowerarm01`` head; ``*_wrist``: ``wrist`` head.

Calibration: one factor per bone, ``BONE_LENGTHS[b] / anny_length_b(neutral)``, so that the
``neutral`` preset gives exactly the canonical skeleton; every body's rest skeleton is the
canonical rest directions times its calibrated bone lengths.

Measurements (metres, kg) on Anny's rest mesh (before calibration): height (top of head to sole),
chest circumference (convex hull of the torso cross-section at the ``spine01`` joint level, arms
excluded by skinning weight), waist circumference (``anny.Anthropometry``'s waist loop), hip
circumference (largest convex-hull girth of pelvis and thighs between the hip joints and 30 % of
the thigh below them), arm length (shoulder -> elbow -> wrist along the rig), leg length (hip joint
height above the sole), mass (``anny.Anthropometry``: mesh volume x 980 kg/m^3).

Usage: ``morphostyle body build-model`` or ``python -m morphostyle.motion.body.shape_build``; about a
minute for Anny's first build (cached in ``ANNY_CACHE_DIR``), then about a minute of sampling.
"""

from __future__ import annotations

import argparse
import itertools
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from morphostyle.errors import ConfigError
from morphostyle.motion.body.presets import BETA_DIM, BETA_NAMES, NEUTRAL_BETA
from morphostyle.motion.skeleton import BONE_LENGTHS, NUM_JOINTS, PARENTS

# Anny's phenotype interpolation knots inside [0, 1] for each beta entry (see anny.models.phenotype).
KNOTS: tuple[tuple[float, ...], ...] = (
    (0.0, 1.0),  # gender: male, female
    (0.0, 1 / 3, 2 / 3, 1.0),  # age: baby, child, young, old (newborn sits at -1/3, outside)
    (0.0, 0.5, 1.0),  # muscle
    (0.0, 0.5, 1.0),  # weight
    (0.0, 1.0),  # height
    (0.0, 1.0),  # proportions
)
MEASUREMENT_NAMES: tuple[str, ...] = ("height", "chest", "waist", "hip", "arm_length", "leg_length", "mass")
SPINE_FRACTIONS = tuple(
    float(x) for x in np.cumsum(BONE_LENGTHS[[3, 6, 9]]) / BONE_LENGTHS[[3, 6, 9, 12]].sum()
)
KNOTS_ARRAYS = tuple(np.asarray(k) for k in KNOTS)
DEFAULT_OUT = Path(__file__).resolve().parents[1] / "assets" / "shape_model.npz"


@dataclass(frozen=True)
class BuildConfig:
    """Settings of the shape-model build."""

    n_random: int = 600  # random phenotypes (uniform in [0, 1]^6) to fit the measurement model
    n_realistic: int = 300  # phenotypes from the realistic sampler, added to the fit set
    n_heldout: int = 200  # held-out phenotypes (half uniform, half realistic) stored for the report
    seed: int = 0  # seed of every random draw
    batch: int = 50  # bodies per Anny evaluation (memory: ~0.35 MB per body)


def _anny_model():
    """Anny with this project's settings (first build ~1 min, cached under ANNY_CACHE_DIR)."""
    try:
        import anny  # noqa: F401
        import torch
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ConfigError(
            "building the shape model needs Anny", hint="pip install 'morphostyle[body]' (anny==0.6.2)"
        ) from err
    torch.set_num_threads(max(1, int(os.environ.get("OMP_NUM_THREADS", "1"))))
    import anny

    return anny.Anny(rig="anny", topology="anny", skinning_method="lbs")


def _to_ours(x):  # (..., 3) Anny (Z up, -Y forward) -> ours (Y up, +Z forward)
    return np.stack([x[..., 0], x[..., 2], -x[..., 1]], axis=-1)


class AnnyBodies:
    """Evaluates Anny rest bodies for phenotype batches and measures them (build time only)."""

    def __init__(self) -> None:
        import anny
        import torch

        self.torch = torch
        self.model = _anny_model()
        self.anthro = anny.Anthropometry(self.model)
        labels = list(self.model.bone_labels)
        if list(self.model.phenotype_labels) != list(BETA_NAMES):
            raise RuntimeError(f"Anny phenotype labels changed: {self.model.phenotype_labels}")
        self.labels = labels
        ix = labels.index
        self.ix = {
            "hip": (ix("upperleg01.L"), ix("upperleg01.R")),
            "knee": (ix("lowerleg01.L"), ix("lowerleg01.R")),
            "ankle": (ix("foot.L"), ix("foot.R")),
            "toes": tuple([ix(f"toe{k}-1.{s}") for k in range(1, 6)] for s in "LR"),
            "spine": [ix(n) for n in ("spine04", "spine03", "spine02", "spine01")],
            "neck": ix("neck01"),
            "head": ix("head"),
            "clav": (ix("clavicle.L"), ix("clavicle.R")),
            "scap": (ix("shoulder01.L"), ix("shoulder01.R")),
            "shoulder": (ix("upperarm01.L"), ix("upperarm01.R")),
            "elbow": (ix("lowerarm01.L"), ix("lowerarm01.R")),
            "wrist": (ix("wrist.L"), ix("wrist.R")),
        }
        faces = self.model.faces.cpu().numpy()
        edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        self.edges = np.unique(np.sort(edges, axis=1), axis=0)  # (E, 2)
        w = self.model.vertex_bone_weights.cpu().numpy()
        bi = self.model.vertex_bone_indices.cpu().numpy()
        dominant = np.array([labels[i] for i in bi[np.arange(len(bi)), w.argmax(1)]])
        arm = np.array([d.startswith(("upperarm", "lowerarm", "wrist", "finger", "metacarpal")) for d in dominant])
        self.torso_edges = ~arm[self.edges].any(1)  # (E,) edges not on an arm or hand

    def rest(self, betas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """betas (N, 6) -> rest vertices (N, V, 3) and bone heads (N, 104, 3), our frame."""
        torch = self.torch
        ph = torch.as_tensor(betas, dtype=self.model.dtype)
        empty = torch.zeros(len(ph), 0, dtype=ph.dtype)
        with torch.no_grad():
            coeffs = self.model._get_phenotype_blendshape_coefficients(ph, empty, empty)
            rest = self.model.get_rest_model(coeffs)
        return _to_ours(rest["rest_vertices"].numpy()), _to_ours(rest["rest_bone_heads"].numpy())

    def joints22(self, heads: np.ndarray) -> np.ndarray:
        """Bone heads (N, 104, 3) -> raw (uncalibrated) 22 canonical joints (N, 22, 3)."""
        ix = self.ix
        j = np.zeros(heads.shape[:1] + (NUM_JOINTS, 3))
        for side, (hip, knee, ankle, foot, collar, sh, el, wr) in enumerate(
            [(1, 4, 7, 10, 13, 16, 18, 20), (2, 5, 8, 11, 14, 17, 19, 21)]
        ):
            j[:, hip] = heads[:, ix["hip"][side]]
            j[:, knee] = heads[:, ix["knee"][side]]
            j[:, ankle] = heads[:, ix["ankle"][side]]
            j[:, foot] = heads[:, ix["toes"][side]].mean(1)
            j[:, collar] = 0.5 * (heads[:, ix["clav"][side]] + heads[:, ix["scap"][side]])
            j[:, sh] = heads[:, ix["shoulder"][side]]
            j[:, el] = heads[:, ix["elbow"][side]]
            j[:, wr] = heads[:, ix["wrist"][side]]
        j[:, 0] = 0.5 * (j[:, 1] + j[:, 2])
        j[:, 12] = heads[:, ix["neck"]]
        j[:, 15] = heads[:, ix["head"]]
        poly = np.concatenate([j[:, None, 0], heads[:, ix["spine"]], j[:, None, 12]], axis=1)  # (N, 6, 3)
        seg = np.linalg.norm(np.diff(poly, axis=1), axis=-1)  # (N, 5)
        cum = np.concatenate([np.zeros((len(seg), 1)), np.cumsum(seg, 1)], 1)  # (N, 6)
        for joint, frac in zip((3, 6, 9), SPINE_FRACTIONS, strict=True):
            for n in range(len(poly)):
                s = frac * cum[n, -1]
                k = int(np.clip(np.searchsorted(cum[n], s) - 1, 0, 4))
                t = (s - cum[n, k]) / max(seg[n, k], 1e-12)
                j[n, joint] = poly[n, k] + t * (poly[n, k + 1] - poly[n, k])
        return j

    def _girth(self, verts: np.ndarray, level: float, edge_mask: np.ndarray) -> float:
        """Convex-hull perimeter of the mesh cross-section at height ``level`` (edges in mask)."""
        from scipy.spatial import ConvexHull

        e = self.edges[edge_mask]
        y0, y1 = verts[e[:, 0], 1], verts[e[:, 1], 1]
        cross = (y0 - level) * (y1 - level) < 0
        e, y0, y1 = e[cross], y0[cross], y1[cross]
        t = (level - y0) / (y1 - y0)
        pts = verts[e[:, 0]] + t[:, None] * (verts[e[:, 1]] - verts[e[:, 0]])
        xz = pts[:, [0, 2]]
        if len(xz) < 3:
            return 0.0
        hull = ConvexHull(xz)
        ring = xz[hull.vertices]
        return float(np.linalg.norm(ring - np.roll(ring, 1, axis=0), axis=1).sum())

    def measure(self, verts: np.ndarray, heads: np.ndarray, raw22: np.ndarray) -> np.ndarray:
        """Rest vertices (N, V, 3), bone heads, raw joints -> measurements (N, 7), see module doc."""
        torch = self.torch
        ix = self.ix
        # Anthropometry works in Anny's frame; waist and volume do not depend on the frame.
        anny_v = torch.as_tensor(np.stack([verts[..., 0], -verts[..., 2], verts[..., 1]], -1))
        waist = self.anthro.waist_circumference(anny_v).numpy()
        mass = self.anthro.mass(anny_v).numpy()
        out = np.zeros((len(verts), len(MEASUREMENT_NAMES)))
        hip_mask = self.torso_edges
        for n in range(len(verts)):
            v = verts[n]
            floor = v[:, 1].min()
            out[n, 0] = v[:, 1].max() - floor
            out[n, 1] = self._girth(v, heads[n, ix["spine"][3], 1], self.torso_edges)
            hip_y = 0.5 * (raw22[n, 1, 1] + raw22[n, 2, 1])
            thigh = 0.5 * (raw22[n, 1, 1] - raw22[n, 4, 1] + raw22[n, 2, 1] - raw22[n, 5, 1])
            out[n, 3] = max(self._girth(v, hip_y - f * thigh, hip_mask) for f in np.linspace(0.0, 0.3, 7))
            arm = [
                np.linalg.norm(raw22[n, el] - raw22[n, sh]) + np.linalg.norm(raw22[n, wr] - raw22[n, el])
                for sh, el, wr in ((16, 18, 20), (17, 19, 21))
            ]
            out[n, 4] = 0.5 * sum(arm)
            out[n, 5] = hip_y - floor
        out[:, 2] = waist
        out[:, 6] = mass
        return out

    def evaluate(self, betas: np.ndarray, batch: int = 50, keep_y: bool = False) -> dict[str, np.ndarray]:
        """betas (N, 6) -> raw 22 joints (N, 22, 3), spine polyline points (N, 4, 3), measurements
        (N, 7), index of the top and bottom vertex (N,), and the vertex heights (N, V) if keep_y."""
        parts: dict[str, list[np.ndarray]] = {k: [] for k in ("joints", "spine", "meas", "top", "bottom", "y")}
        for s in range(0, len(betas), batch):
            verts, heads = self.rest(betas[s : s + batch])
            raw = self.joints22(heads)
            parts["joints"].append(raw)
            parts["spine"].append(heads[:, self.ix["spine"]])
            parts["meas"].append(self.measure(verts, heads, raw))
            parts["top"].append(verts[..., 1].argmax(1))
            parts["bottom"].append(verts[..., 1].argmin(1))
            if keep_y:
                parts["y"].append(verts[..., 1].copy())
        return {k: np.concatenate(v) for k, v in parts.items() if v}


def grid_nodes() -> np.ndarray:
    """(288, 6) the phenotype grid nodes, in the order used by ``shape_model.hat_basis``."""
    return np.array(list(itertools.product(*KNOTS)), dtype=np.float64)


def raw_bone_lengths(joints: np.ndarray) -> np.ndarray:
    """(N, 22, 3) -> (N, 22) bone lengths (entry 0 zero)."""
    par = np.asarray(PARENTS)
    out = np.zeros(joints.shape[:-1])
    out[:, 1:] = np.linalg.norm(joints[:, 1:] - joints[:, par[1:]], axis=-1)
    return out


def solve_neutral_height(bodies: AnnyBodies) -> float:
    """Height entry making the neutral body's raw total bone length equal the canonical one."""
    hs = np.linspace(0.0, 1.0, 21)
    betas = np.tile(NEUTRAL_BETA, (len(hs), 1))
    betas[:, 4] = hs
    joints, _ = bodies.evaluate(betas)
    total = raw_bone_lengths(joints).sum(1)
    return float(np.interp(BONE_LENGTHS.sum(), total, hs))


def build(out: Path = DEFAULT_OUT, config: BuildConfig = BuildConfig(), log=print) -> dict:
    """Run the whole build and write ``out``; returns the arrays written."""
    from morphostyle.motion.body import shape_model as sm
    from morphostyle.motion.body.presets import sample_betas

    t0 = time.perf_counter()
    bodies = AnnyBodies()
    log(f"anny ready in {time.perf_counter() - t0:.1f} s")
    rng = np.random.default_rng(config.seed)
    nodes = grid_nodes()
    fit = np.concatenate(
        [rng.uniform(size=(config.n_random, BETA_DIM)), sample_betas(config.n_realistic, rng)]
    )
    half = config.n_heldout // 2
    held = np.concatenate([rng.uniform(size=(half, BETA_DIM)), sample_betas(config.n_heldout - half, rng)])
    t1 = time.perf_counter()
    ev_nodes = bodies.evaluate(nodes, config.batch, keep_y=True)
    ev_fit = bodies.evaluate(fit, config.batch)
    ev_held = bodies.evaluate(held, config.batch)
    ev_neutral = bodies.evaluate(NEUTRAL_BETA[None], config.batch)
    n_bodies = len(nodes) + len(fit) + len(held) + 1
    log(f"{n_bodies} Anny bodies evaluated and measured in {time.perf_counter() - t1:.1f} s")

    raw_neutral_len = raw_bone_lengths(ev_neutral["joints"])[0]
    calib = np.ones(NUM_JOINTS)
    calib[1:] = BONE_LENGTHS[1:] / raw_neutral_len[1:]
    # Top-of-head and sole vertex candidates: every vertex that was highest or lowest on any body.
    top_ids = np.unique(np.concatenate([e["top"] for e in (ev_nodes, ev_fit, ev_held)]))
    bottom_ids = np.unique(np.concatenate([e["bottom"] for e in (ev_nodes, ev_fit, ev_held)]))
    node_points = np.concatenate([ev_nodes["joints"], ev_nodes["spine"]], axis=1)  # (288, 26, 3)
    arrays = {
        "version": np.array(1),
        "knots_flat": np.concatenate(KNOTS),
        "knots_len": np.array([len(k) for k in KNOTS]),
        "node_points": node_points,
        "node_top_y": ev_nodes["y"][:, top_ids],  # (288, K_top)
        "node_bottom_y": ev_nodes["y"][:, bottom_ids],  # (288, K_bottom)
        "calibration": calib,  # (22,)
        "neutral_beta": NEUTRAL_BETA,
    }
    arrays.update(
        sm.fit_measurement_model(
            np.concatenate([nodes, fit]),
            np.concatenate([ev_nodes["meas"], ev_fit["meas"]]),
            KNOTS_ARRAYS,
            ev_nodes["meas"],
        )
    )
    arrays.update(
        {
            "heldout_beta": held,
            "heldout_bone_lengths": raw_bone_lengths(ev_held["joints"]) * calib,
            "heldout_raw_joints": ev_held["joints"],
            "heldout_measurements": ev_held["meas"],
        }
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **{k: np.asarray(v) for k, v in arrays.items()})
    log(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB) in {time.perf_counter() - t0:.1f} s")
    return arrays


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--solve-neutral", action="store_true", help="print the neutral height entry")
    args = parser.parse_args(argv)
    if args.solve_neutral:
        print(f"neutral height entry: {solve_neutral_height(AnnyBodies()):.4f}")
        return 0
    build(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
