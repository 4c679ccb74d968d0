"""The compact shape model: beta -> 22-joint rest skeleton and body measurements, without Anny.

Anny's geometry is piecewise multilinear in the six phenotype parameters (``body.py``), with knots
at Anny's interpolation anchors (``shape_build.KNOTS``: 4 x 2 x 3 x 3 x 2 x 2 = 288 grid nodes).
The model stores Anny's raw joints at those 288 nodes and interpolates them with the same
tensor-product hat basis, which reproduces Anny's joints exactly (up to round-off); the spine
joints, points at fixed arc-length fractions of Anny's spine polyline, are recomputed from the
interpolated polyline. Bone lengths are then multiplied by the per-bone calibration (``neutral``
gives exactly ``skeleton.BONE_LENGTHS``) and laid along the canonical rest directions.

Measurements: arm length comes from the interpolated joints, height and leg length from the
interpolated heights of Anny's top-of-head and sole vertex candidates (exact); chest, waist and
hip circumference and mass, which are not multilinear, are the multilinear interpolation of their
node values plus a ridge-regressed correction on a finer hat basis. The asset is
``assets/shape_model.npz`` (numpy only, no pickle), built by ``shape_build.py``.

Conventions: metres and kilograms, Y up, +Z forward, +X left; skeletons in the canonical rest pose
(HumanML3D's axis-aligned one). ``python -m morphostyle.motion.body.shape_model --report`` prints the
accuracy against Anny on the stored held-out phenotypes and the timings.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import time
from pathlib import Path

import numpy as np

from morphostyle.errors import DataError
from morphostyle.motion.body.presets import BETA_DIM, as_beta
from morphostyle.motion.skeleton import BONE_LENGTHS, NUM_JOINTS, PARENTS, RAW_OFFSETS, Skeleton, canonical_skeleton

ASSET = Path(__file__).resolve().parents[1] / "assets" / "shape_model.npz"
MEASUREMENT_NAMES: tuple[str, ...] = ("height", "chest", "waist", "hip", "arm_length", "leg_length", "mass")
MEASUREMENT_UNITS: tuple[str, ...] = ("m", "m", "m", "m", "m", "m", "kg")
REGRESSED = ("chest", "waist", "hip", "mass")  # the measurements that need the regression part
SPINE_JOINTS = (3, 6, 9)
SPINE_FRACTIONS = tuple(float(x) for x in np.cumsum(BONE_LENGTHS[[3, 6, 9]]) / BONE_LENGTHS[[3, 6, 9, 12]].sum())
# Ancestor matrix: rest position of joint j = sum of the offsets of j and all its ancestors.
_ANCESTORS = np.zeros((NUM_JOINTS, NUM_JOINTS))
for _j in range(NUM_JOINTS):
    _k = _j
    while _k >= 0:
        _ANCESTORS[_j, _k] = 1.0
        _k = PARENTS[_k]


def hat_weights(x: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """Piecewise-linear interpolation weights (N, K) of values x (N,) on increasing knots (K,)."""
    lo, t = _cell(x, knots)
    w = np.zeros((len(x), len(knots)), dtype=x.dtype)
    rows = np.arange(len(x))
    w[rows, lo] = 1.0 - t
    w[rows, lo + 1] = t
    return w


def _cell(x: np.ndarray, knots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cell index (N,) and position in the cell (N,) of values x (N,) clipped to the knots."""
    x = np.clip(x, knots[0], knots[-1])
    lo = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, len(knots) - 2)
    return lo, (x - knots[lo]) / (knots[lo + 1] - knots[lo])


def hat_basis(beta: np.ndarray, knots: tuple[np.ndarray, ...]) -> np.ndarray:
    """Dense tensor-product hat basis (N, prod K_d) of betas (N, 6); the last entry varies fastest."""
    basis = np.ones((len(beta), 1), dtype=beta.dtype)
    for d, k in enumerate(knots):
        basis = (basis[:, :, None] * hat_weights(beta[:, d], k)[:, None, :]).reshape(len(beta), -1)
    return basis


def interpolate(beta: np.ndarray, knots: tuple[np.ndarray, ...], table: np.ndarray) -> np.ndarray:
    """``hat_basis(beta, knots) @ table`` (N, F) using only the 2^6 non-zero weights per row."""
    import scipy.sparse

    n = len(beta)
    idx = np.zeros((n, 1), dtype=np.int64)
    w = np.ones((n, 1), dtype=table.dtype)
    stride = int(np.prod([len(k) for k in knots]))
    for d, k in enumerate(knots):
        stride //= len(k)
        lo, t = _cell(beta[:, d], k)
        t = t.astype(table.dtype)
        w = (w[:, :, None] * np.stack([1.0 - t, t], axis=1)[:, None, :]).reshape(n, -1)
        idx = (idx[:, :, None] + (np.stack([lo, lo + 1], axis=1) * stride)[:, None, :]).reshape(n, -1)
    corners = idx.shape[1]
    mat = scipy.sparse.csr_matrix(
        (w.ravel(), idx.ravel(), np.arange(0, n * corners + 1, corners)), shape=(n, len(table))
    )
    return np.asarray(mat @ table)


def _split_knots(flat: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, ...]:
    return tuple(np.split(np.asarray(flat, dtype=np.float64), np.cumsum(lengths)[:-1]))


# Finer knots of the measurement correction (muscle and weight at quarters, height at halves).
MEASUREMENT_KNOTS: tuple[tuple[float, ...], ...] = (
    (0.0, 1.0),
    (0.0, 1 / 3, 2 / 3, 1.0),
    (0.0, 0.25, 0.5, 0.75, 1.0),
    (0.0, 0.25, 0.5, 0.75, 1.0),
    (0.0, 0.5, 1.0),
    (0.0, 1.0),
)


def fit_measurement_model(
    beta: np.ndarray,  # (N, 6) all fitted phenotypes (nodes first)
    meas: np.ndarray,  # (N, 7) their Anny measurements
    node_knots: tuple[np.ndarray, ...],
    node_meas: np.ndarray,  # (288, 7)
    ridge: float = 1e-2,
) -> dict[str, np.ndarray]:
    """Ridge fit of the correction of the regressed measurements (build time)."""
    cols = [MEASUREMENT_NAMES.index(n) for n in REGRESSED]
    base = hat_basis(beta, node_knots) @ node_meas[:, cols]
    fk = tuple(np.asarray(k) for k in MEASUREMENT_KNOTS)
    feats = hat_basis(beta, fk)
    gram = feats.T @ feats + ridge * np.eye(feats.shape[1])
    resid = np.linalg.solve(gram, feats.T @ (meas[:, cols] - base))
    return {
        "meas_node_values": node_meas[:, cols],
        "meas_knots_flat": np.concatenate(fk),
        "meas_knots_len": np.array([len(k) for k in fk]),
        "meas_correction": resid,
    }


class ShapeModel:
    """The shipped shape model; ``ShapeModel.load()`` is cached. All methods take betas (N, 6) or (6,)."""

    def __init__(self, arrays: dict[str, np.ndarray]) -> None:
        self.arrays = arrays
        self.knots = _split_knots(arrays["knots_flat"], arrays["knots_len"])
        self.meas_knots = _split_knots(arrays["meas_knots_flat"], arrays["meas_knots_len"])
        n_nodes = int(np.prod(arrays["knots_len"]))
        self._points = arrays["node_points"].reshape(n_nodes, -1)  # (288, 26*3)
        self._n_top = arrays["node_top_y"].shape[1]
        coarse = np.concatenate(
            [self._points, arrays["node_top_y"], arrays["node_bottom_y"], arrays["meas_node_values"]], axis=1
        )  # (288, F)
        # The coarse knots are a subset of the fine ones, so the coarse multilinear interpolation
        # is exactly the fine one of its values at the fine nodes: one table, one interpolation.
        fine_nodes = np.array(list(itertools.product(*self.meas_knots)))  # (M, 6)
        table = interpolate(fine_nodes, self.knots, coarse)  # (M, F)
        table[:, -len(REGRESSED) :] += arrays["meas_correction"]
        self._table = table.astype(np.float32)
        self._n_points = self._points.shape[1]
        self.calibration = arrays["calibration"]  # (22,)
        self.neutral_beta = arrays["neutral_beta"]
        self._unit = RAW_OFFSETS.astype(np.float32)  # (22, 3)
        self._ancestors32 = _ANCESTORS.astype(np.float32)
        self._knots32 = tuple(k.astype(np.float32) for k in self.knots)
        self._meas_knots32 = tuple(k.astype(np.float32) for k in self.meas_knots)

    @classmethod
    @functools.cache
    def load(cls, path: Path | None = None) -> ShapeModel:
        path = Path(path) if path is not None else ASSET
        if not path.exists():
            raise DataError(
                f"shape model file {path} is missing", hint="rebuild it with `morphostyle body build-model`"
            )
        with np.load(path, allow_pickle=False) as data:
            return cls({k: data[k] for k in data.files})

    # -- core evaluation -------------------------------------------------------------------
    def _linear(self, beta: np.ndarray) -> np.ndarray:
        beta = as_beta(beta).reshape(-1, BETA_DIM).astype(np.float32)
        return interpolate(beta, self._meas_knots32, self._table), beta

    def raw_joints(self, beta: np.ndarray) -> np.ndarray:
        """Anny's uncalibrated 22 joints in its A-pose (N, 22, 3), our frame."""
        lin, _ = self._linear(beta)
        return self._raw_joints_from(lin)

    def _raw_joints_from(self, lin: np.ndarray) -> np.ndarray:
        n = len(lin)
        pts = lin[:, : self._n_points].reshape(n, -1, 3)  # (N, 26, 3)
        joints = pts[:, :NUM_JOINTS].copy()
        poly = np.concatenate([joints[:, :1], pts[:, NUM_JOINTS:], joints[:, 12:13]], axis=1)  # (N, 6, 3)
        seg = np.linalg.norm(np.diff(poly, axis=1), axis=-1)  # (N, 5)
        cum = np.concatenate([np.zeros((n, 1), seg.dtype), np.cumsum(seg, axis=1)], axis=1)  # (N, 6)
        for joint, frac in zip(SPINE_JOINTS, SPINE_FRACTIONS, strict=True):
            s = frac * cum[:, -1:]  # (N, 1)
            k = np.clip((cum[:, 1:-1] < s).sum(axis=1), 0, 4)  # (N,) segment index
            rows = np.arange(n)
            t = (s[:, 0] - cum[rows, k]) / np.maximum(seg[rows, k], 1e-9)
            joints[:, joint] = poly[rows, k] + t[:, None] * (poly[rows, k + 1] - poly[rows, k])
        return joints

    def bone_lengths(self, beta: np.ndarray) -> np.ndarray:
        """Calibrated bone lengths (N, 22) (entry 0 is 0); neutral gives ``BONE_LENGTHS``."""
        lin, _ = self._linear(beta)
        return self._lengths_from(self._raw_joints_from(lin))

    def _lengths_from(self, raw: np.ndarray) -> np.ndarray:
        par = np.asarray(PARENTS)
        lengths = np.zeros(raw.shape[:2], dtype=raw.dtype)
        lengths[:, 1:] = np.linalg.norm(raw[:, 1:] - raw[:, par[1:]], axis=-1)
        return lengths * self.calibration.astype(raw.dtype)

    def joints(self, beta: np.ndarray) -> np.ndarray:
        """Rest joint positions (N, 22, 3) of each body's skeleton in the canonical rest pose."""
        return self.evaluate(beta)["joints"]

    def evaluate(self, beta: np.ndarray) -> dict[str, np.ndarray]:
        """Everything at once: ``bone_lengths`` (N, 22), ``joints`` (N, 22, 3), ``measurements`` (N, 7)."""
        lin, b32 = self._linear(beta)
        raw = self._raw_joints_from(lin)
        lengths = self._lengths_from(raw)
        joints = np.matmul(self._ancestors32, lengths[:, :, None] * self._unit)  # (N, 22, 3)
        return {"bone_lengths": lengths, "joints": joints, "measurements": self._measure(lin, raw, b32)}

    def _measure(self, lin: np.ndarray, raw: np.ndarray, beta: np.ndarray) -> np.ndarray:
        p = self._n_points
        top = lin[:, p : p + self._n_top].max(axis=1)
        bottom_y = lin[:, p + self._n_top : -len(REGRESSED)]
        floor = bottom_y.min(axis=1)
        regressed = lin[:, -len(REGRESSED) :]
        out = np.zeros((len(lin), len(MEASUREMENT_NAMES)), dtype=np.float32)
        out[:, 0] = top - floor
        for name, col in zip(REGRESSED, regressed.T, strict=True):
            out[:, MEASUREMENT_NAMES.index(name)] = col
        arm = [
            np.linalg.norm(raw[:, e] - raw[:, s], axis=-1) + np.linalg.norm(raw[:, w] - raw[:, e], axis=-1)
            for s, e, w in ((16, 18, 20), (17, 19, 21))
        ]
        out[:, 4] = 0.5 * (arm[0] + arm[1])
        out[:, 5] = 0.5 * (raw[:, 1, 1] + raw[:, 2, 1]) - floor
        return out

    def measurements(self, beta: np.ndarray) -> dict[str, np.ndarray]:
        """Name -> (N,) measurements in metres (mass in kg)."""
        m = self.evaluate(beta)["measurements"]
        return {name: m[:, i].astype(np.float64) for i, name in enumerate(MEASUREMENT_NAMES)}

    def skeleton(self, beta: np.ndarray) -> Skeleton:
        """The canonical skeleton with this body's bone lengths (one beta)."""
        lengths = self.bone_lengths(np.asarray(beta).reshape(1, BETA_DIM))[0].astype(np.float64)
        return canonical_skeleton().with_bone_lengths(lengths)


def skeleton_for(beta: np.ndarray) -> Skeleton:
    """Shortcut: the rest skeleton of one body (6,)."""
    return ShapeModel.load().skeleton(beta)


def measurements_for(beta: np.ndarray) -> dict[str, float]:
    """Shortcut: name -> measurement of one body (metres, kg)."""
    return {k: float(v[0]) for k, v in ShapeModel.load().measurements(np.asarray(beta).reshape(1, -1)).items()}


def accuracy_report(model: ShapeModel | None = None) -> dict[str, float]:
    """Errors against the held-out Anny bodies stored in the asset, and timings (CPU)."""
    model = model or ShapeModel.load()
    a = model.arrays
    beta = a["heldout_beta"]
    ev = model.evaluate(beta)
    ref_joints = np.einsum(
        "jk,nkc->njc", _ANCESTORS, a["heldout_bone_lengths"][:, :, None] * RAW_OFFSETS
    )
    out = {
        "n_heldout": float(len(beta)),
        "joint_err_mean_mm": float(np.linalg.norm(ev["joints"] - ref_joints, axis=-1).mean() * 1000),
        "joint_err_max_mm": float(np.linalg.norm(ev["joints"] - ref_joints, axis=-1).max() * 1000),
        "raw_joint_err_mean_mm": float(
            np.linalg.norm(model.raw_joints(beta) - a["heldout_raw_joints"], axis=-1).mean() * 1000
        ),
        "bone_err_max_mm": float(np.abs(ev["bone_lengths"] - a["heldout_bone_lengths"]).max() * 1000),
    }
    err = np.abs(ev["measurements"] - a["heldout_measurements"])
    for i, name in enumerate(MEASUREMENT_NAMES):
        scale, unit = (1.0, "kg") if name == "mass" else (100.0, "cm")
        out[f"{name}_err_mean_{unit}"] = float(err[:, i].mean() * scale)
        out[f"{name}_err_max_{unit}"] = float(err[:, i].max() * scale)
    neutral = model.bone_lengths(model.neutral_beta)[0]
    out["neutral_bone_err_max_mm"] = float(np.abs(neutral[1:] - BONE_LENGTHS[1:]).max() * 1000)
    rng = np.random.default_rng(0)
    batch = rng.uniform(size=(1000, BETA_DIM))
    model.evaluate(batch)
    times = []
    for _ in range(20):
        t = time.perf_counter()
        model.evaluate(batch)
        times.append(time.perf_counter() - t)
    out["eval_1000_ms_median"] = float(np.median(times) * 1000)
    out["asset_mb"] = ASSET.stat().st_size / 1e6 if ASSET.exists() else float("nan")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Accuracy and speed of the compact shape model.")
    parser.add_argument("--report", action="store_true", help="print errors vs Anny and timings")
    args = parser.parse_args(argv)
    if args.report or not argv:
        import os

        os.environ.setdefault("OMP_NUM_THREADS", "1")
        for k, v in accuracy_report().items():
            print(f"{k:28s} {v:10.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
