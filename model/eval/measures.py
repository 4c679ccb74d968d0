"""Evaluation measures of the paper (its supplementary S3), each a plain numpy function with its formula.

Distribution and retrieval (in the frozen alignment model's motion-embedding space): FID (Frechet
distance between Gaussian fits, square root by eigendecomposition of a symmetric PSD product),
diversity and R-precision. Recognition: top-k accuracy (SRA with a style classifier, content
accuracy with the content classifier). Physical plausibility: the paper's foot skating (mean
horizontal foot speed over contact frames) and SMooDi's / GMD's skating ratio. Shape: BoneLen-MAE
against the target body, BoneLen-T-Std, the beta-swap response and beta-corr. Motion arrays are
joint positions (T, 22, 3) in metres, Y up, at ``fps`` = 20; toes are joints 10 and 11 (SMPL order).
Every function is deterministic (random pairings take a seed).
"""

from __future__ import annotations

import numpy as np

from morphostyle.canonical import FPS

FOOT_TOES = (10, 11)  # left_foot, right_foot (SMPL order): GMD / SMooDi's skating joints


# ------------------------------------------------------------------------- distributions

def gaussian_fit(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, D) samples -> mean mu (D,) and unbiased covariance Sigma (D, D) = (X - mu)^T (X - mu) / (N - 1)."""
    x = np.asarray(x, np.float64)
    if x.ndim != 2 or len(x) < 2:
        raise ValueError(f"need (N >= 2, D) samples, got {x.shape}")
    return x.mean(axis=0), np.cov(x, rowvar=False)


def sqrtm_psd(a: np.ndarray) -> np.ndarray:
    """Square root of a symmetric positive semi-definite matrix: A = V diag(l) V^T -> V diag(sqrt(max(l, 0))) V^T.

    Symmetrised first ((A + A^T) / 2); negative round-off eigenvalues are clipped to 0.
    """
    a = np.asarray(a, np.float64)
    w, v = np.linalg.eigh(0.5 * (a + a.T))
    return (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T


def frechet_distance(mu1: np.ndarray, s1: np.ndarray, mu2: np.ndarray, s2: np.ndarray) -> float:
    """Frechet distance of N(mu1, S1) and N(mu2, S2):

        d^2 = |mu1 - mu2|^2 + tr(S1) + tr(S2) - 2 tr( (sqrt(S1) S2 sqrt(S1))^(1/2) ).

    tr((S1 S2)^(1/2)) equals tr((sqrt(S1) S2 sqrt(S1))^(1/2)), whose argument is symmetric PSD, so
    both square roots are taken by ``sqrtm_psd`` (no complex round-off, unlike scipy's sqrtm of S1 S2).
    """
    r1 = sqrtm_psd(s1)
    cross = sqrtm_psd(r1 @ np.asarray(s2, np.float64) @ r1)
    d = np.asarray(mu1, np.float64) - np.asarray(mu2, np.float64)
    return float(max(d @ d + np.trace(s1) + np.trace(s2) - 2.0 * np.trace(cross), 0.0))


def fid(a: np.ndarray, b: np.ndarray) -> float:
    """FID between two sets of embeddings (N_a, D), (N_b, D): ``frechet_distance`` of their Gaussian fits."""
    return frechet_distance(*gaussian_fit(a), *gaussian_fit(b))


def diversity(x: np.ndarray, pairs: int = 300, seed: int = 0) -> float:
    """Diversity (Guo et al.): mean_i |x_{p_i} - x_{q_i}|_2 over ``pairs`` random pairs (p, q) of
    distinct rows, i.e. two seeded random index sets of size min(pairs, N)."""
    x = np.asarray(x, np.float64)
    n = len(x)
    if n < 2:
        return 0.0
    rng = np.random.default_rng(seed)
    k = min(pairs, n)
    p = rng.choice(n, k, replace=False)
    q = rng.choice(n, k, replace=False)
    same = p == q
    q[same] = (q[same] + 1) % n
    return float(np.linalg.norm(x[p] - x[q], axis=1).mean())


def r_precision(motion: np.ndarray, text: np.ndarray, keys: np.ndarray | None = None, group: int = 32,
                top_k: tuple[int, ...] = (1, 2, 3), seed: int = 0) -> dict[str, float]:
    """R-precision (Guo et al.): rows are shuffled (seed) into groups of ``group``; in each group every
    motion ranks the group's texts by Euclidean distance; top-k is the fraction of motions whose own
    text (or one with the same ``key``, e.g. an identical caption) is among the k nearest. Rows that
    do not fill a last group are dropped."""
    motion, text = np.asarray(motion, np.float64), np.asarray(text, np.float64)
    keys = np.arange(len(motion)) if keys is None else np.asarray(keys)
    order = np.random.default_rng(seed).permutation(len(motion))
    hits = {k: 0 for k in top_k}
    n = 0
    for a in range(0, len(order) - group + 1, group):
        idx = order[a:a + group]
        d = np.linalg.norm(motion[idx][:, None] - text[idx][None], axis=-1)  # (g, g)
        ranks = np.argsort(d, axis=1, kind="stable")
        match = keys[idx][ranks] == keys[idx][:, None]  # (g, g) in rank order
        for k in top_k:
            hits[k] += int(match[:, :k].any(axis=1).sum())
        n += len(idx)
    return {f"top{k}": (hits[k] / n if n else float("nan")) for k in top_k} | {"n": n}


# ---------------------------------------------------------------------------- recognition

def topk_accuracy(logits: np.ndarray, labels: np.ndarray, k: int = 1) -> float:
    """Fraction of rows whose label is among the k largest logits (N, C); rows with label < 0 are skipped."""
    logits, labels = np.asarray(logits), np.asarray(labels)
    keep = labels >= 0
    if not keep.any():
        return float("nan")
    top = np.argsort(-logits[keep], axis=1, kind="stable")[:, :k]
    return float((top == labels[keep, None]).any(axis=1).mean())


def sra(logits: np.ndarray, labels: np.ndarray) -> dict[str, float]:
    """Style recognition accuracy: top-1 and top-3 accuracy of a style classifier's logits against the
    style reference's label."""
    return {"top1": topk_accuracy(logits, labels, 1), "top3": topk_accuracy(logits, labels, 3)}


def content_accuracy(logits: np.ndarray, labels: np.ndarray) -> float:
    """Content accuracy: top-1 accuracy of the content classifier against the content clip's label."""
    return topk_accuracy(logits, labels, 1)


# ------------------------------------------------------------------------------ foot skating

def _toe_speed_and_contact(joints: np.ndarray, fps: float, height: float, feet: tuple[int, ...]):
    feet_pos = np.asarray(joints, np.float64)[:, list(feet)]  # (T, F, 3)
    speed = np.linalg.norm(feet_pos[1:, :, [0, 2]] - feet_pos[:-1, :, [0, 2]], axis=-1) * fps  # (T-1, F) m/s
    low = feet_pos[..., 1] < height  # (T, F)
    contact = low[:-1] & low[1:]  # (T-1, F): below ``height`` in both adjacent frames
    return speed, contact


def foot_skating(joints: np.ndarray, fps: float = FPS, height: float = 0.05,
                 feet: tuple[int, ...] = FOOT_TOES) -> tuple[float, int]:
    """The paper's foot skating: mean horizontal foot speed (m/s) over contact frames,

        skate = sum_{t,f} c_{t,f} |p_{t+1,f}^{xz} - p_{t,f}^{xz}| fps / sum_{t,f} c_{t,f},

    with contact c_{t,f} = (y_{t,f} < height and y_{t+1,f} < height). Returns (skate, number of
    contact frame-pairs) so that clips can be pooled; (0.0, 0) when there is no contact."""
    speed, contact = _toe_speed_and_contact(joints, fps, height, feet)
    n = int(contact.sum())
    return (float(speed[contact].mean()) if n else 0.0), n


def skating_ratio(joints: np.ndarray, fps: float = FPS, height: float = 0.05, threshold: float = 0.5,
                  window: int = 5, feet: tuple[int, ...] = FOOT_TOES) -> float:
    """SMooDi's (GMD's) skating ratio: the fraction of the T-1 frame steps where either toe skates,
    skating_{t,f} = c_{t,f} and v_{t,f} > threshold and vbar_{t,f} > threshold, with c the two-frame
    contact of ``foot_skating``, v the horizontal speed (m/s) and vbar its ``window``-frame mean
    (scipy ``uniform_filter1d``, mode "constant", as GMD's code)."""
    from scipy.ndimage import uniform_filter1d

    speed, contact = _toe_speed_and_contact(joints, fps, height, feet)
    if len(speed) == 0:
        return 0.0
    mean = uniform_filter1d(speed, size=window, axis=0, mode="constant", origin=0)
    skating = contact & (speed > threshold) & (mean > threshold)
    return float(skating.any(axis=1).mean())


# ------------------------------------------------------------------------------------ shape

def bone_lengths(joints: np.ndarray, parents: tuple[int, ...] | None = None) -> np.ndarray:
    """(T, 22, 3) -> (T, 21) lengths of the bones to joints 1..21 (metres)."""
    from morphostyle.motion.skeleton import PARENTS

    parents = PARENTS if parents is None else parents
    j = np.asarray(joints, np.float64)
    return np.linalg.norm(j[:, 1:] - j[:, list(parents[1:])], axis=-1)


def bone_length_mae(joints: np.ndarray, target: np.ndarray) -> float:
    """BoneLen-MAE (cm): 100 * mean_{t,b} |l_{t,b} - l*_b| over frames and the 21 bones, l* the target
    body's bone lengths (21,) (or (22,) with the root's 0 first)."""
    target = np.asarray(target, np.float64)
    target = target[1:] if target.shape[-1] == 22 else target
    return float(100.0 * np.abs(bone_lengths(joints) - target).mean())


def bone_length_tstd(joints: np.ndarray) -> float:
    """BoneLen-T-Std (cm): 100 * mean_b std_t(l_{t,b}), the temporal wobble of each bone's length."""
    return float(100.0 * bone_lengths(joints).std(axis=0).mean())


def beta_swap_response(out_a: np.ndarray, out_b: np.ndarray, target_a: np.ndarray, target_b: np.ndarray) -> float:
    """Response of the output's bone lengths to swapping body a for body b, as a gain:

        gain = <dl_out, dl_target> / |dl_target|^2,  dl_out = l(out_b) - l(out_a), dl_target = l*_b - l*_a,

    with l the per-bone lengths (21,) (time-averaged if (T, 21)); 1 = the output changes exactly as
    the bodies do, 0 = it ignores the body, < 0 = it moves the wrong way."""
    def mean_len(x):
        x = np.asarray(x, np.float64)
        return x.mean(axis=0) if x.ndim == 2 else x

    d_out = mean_len(out_b) - mean_len(out_a)
    d_tgt = mean_len(target_b) - mean_len(target_a)
    den = float(d_tgt @ d_tgt)
    return float(d_out @ d_tgt / den) if den > 0 else float("nan")


def pearson(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation r = cov(a, b) / (std(a) std(b)) of two flattened arrays (nan if either is constant)."""
    a, b = np.asarray(a, np.float64).ravel(), np.asarray(b, np.float64).ravel()
    a, b = a - a.mean(), b - b.mean()
    den = np.sqrt((a @ a) * (b @ b))
    return float(a @ b / den) if den > 0 else float("nan")


def beta_corr(shift_out: np.ndarray, shift_target: np.ndarray) -> float:
    """beta-corr: Pearson correlation, pooled over bones, bodies and clips, between the output's
    bone-length shifts from the neutral body's output, l(out_beta) - l(out_neutral), and the target
    bodies' shifts from the neutral body, l*_beta - l*_neutral (arrays of equal shape, e.g. (N, 21))."""
    return pearson(shift_out, shift_target)
