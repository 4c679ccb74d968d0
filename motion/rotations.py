"""Rotations: quaternions, axis-angle, matrices, Euler angles and the 6D representation.

Every function takes numpy arrays or torch tensors (batched over any leading dimensions) and
returns the same kind, so the same code serves data preparation (numpy, float64) and the model
(torch, autograd, GPU).

Conventions: quaternions are (w, x, y, z), unit, and rotate column vectors, ``v' = q v q^-1``;
``qmul(a, b)`` applies b first, then a. Matrices act on column vectors (``v' = R @ v``). Axis-angle
is a 3-vector whose direction is the axis and whose norm is the angle in radians. The 6D
representation (Zhou et al., CVPR 2019) is the first two *columns* of the rotation matrix,
concatenated ``[R[:, 0], R[:, 1]]``, exactly as HumanML3D's ``quaternion_to_cont6d`` stores it.
Euler angles follow BVH: an order string like ``"ZXY"`` means the intrinsic rotation
``R = Rz(a0) @ Rx(a1) @ Ry(a2)`` with angles in radians in the order the letters give.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np

try:  # torch is a hard dependency of the package, but the motion core also works without it
    import torch
except ImportError:  # pragma: no cover - exercised only on numpy-only installs
    torch = None  # type: ignore[assignment]

Array = Any  # numpy.ndarray or torch.Tensor

def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` of (..., 3) vectors with the same arithmetic (a1 b2 - a2 b1, ...), without its
    axis handling: the per-joint loops of FK and IK call it tens of thousands of times per second."""
    a, b = np.asarray(a), np.asarray(b)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), np.result_type(a, b))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


_NP = SimpleNamespace(
    stack=lambda xs, dim: np.stack(xs, axis=dim),
    cat=lambda xs, dim: np.concatenate(xs, axis=dim),
    sqrt=np.sqrt, sin=np.sin, cos=np.cos, atan2=np.arctan2, abs=np.abs,
    cross=_cross,
    clip=np.clip,
    where=np.where,
    norm=lambda x, keepdim=True: np.linalg.norm(x, axis=-1, keepdims=keepdim),
    zeros_like=np.zeros_like,
    ones_like=np.ones_like,
)


def _ns(x: Array) -> SimpleNamespace:
    if torch is not None and isinstance(x, torch.Tensor):
        return _TORCH
    return _NP


if torch is not None:
    _TORCH = SimpleNamespace(
        stack=lambda xs, dim: torch.stack(xs, dim=dim),
        cat=lambda xs, dim: torch.cat(xs, dim=dim),
        sqrt=torch.sqrt, sin=torch.sin, cos=torch.cos, atan2=torch.atan2, abs=torch.abs,
        cross=lambda a, b: torch.linalg.cross(a, b, dim=-1),
        clip=torch.clamp,
        where=torch.where,
        norm=lambda x, keepdim=True: torch.linalg.norm(x, dim=-1, keepdim=keepdim),
        zeros_like=torch.zeros_like,
        ones_like=torch.ones_like,
    )


def _asarray(x: Array) -> Array:
    if torch is not None and isinstance(x, torch.Tensor):
        return x
    return np.asarray(x, dtype=np.float64) if not np.issubdtype(np.asarray(x).dtype, np.floating) \
        else np.asarray(x)


# ----------------------------------------------------------------------------------- quaternions

def qidentity(shape: tuple[int, ...] = (), like: Array | None = None) -> Array:
    """Identity quaternions of the given leading shape, (..., 4)."""
    if like is not None and torch is not None and isinstance(like, torch.Tensor):
        q = torch.zeros(shape + (4,), dtype=like.dtype, device=like.device)
    else:
        q = np.zeros(shape + (4,), dtype=np.float64 if like is None else np.asarray(like).dtype)
    q[..., 0] = 1.0
    return q


def qnormalize(q: Array, eps: float = 1e-12) -> Array:
    ns = _ns(q)
    return q / ns.clip(ns.norm(q), eps, None)


def qinv(q: Array) -> Array:
    """Inverse of a unit quaternion (its conjugate), (..., 4)."""
    ns = _ns(q)
    return ns.cat([q[..., :1], -q[..., 1:]], -1)


def qmul(a: Array, b: Array) -> Array:
    """Hamilton product a * b (apply b, then a), broadcasting, (..., 4)."""
    ns = _ns(a)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    if ns is _NP and not isinstance(b, torch.Tensor if torch is not None else ()):  # numpy: no stack (hot loop)
        a, b = np.asarray(a), np.asarray(b)
        out = np.empty(np.broadcast_shapes(a.shape, b.shape), np.result_type(a, b))
        out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
        out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
        out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
        out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
        return out
    return ns.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def qrot(q: Array, v: Array) -> Array:
    """Rotate vectors v (..., 3) by quaternions q (..., 4), broadcasting."""
    ns = _ns(v)
    qv = q[..., 1:]
    if qv.shape != v.shape:
        shape = np.broadcast_shapes(tuple(qv.shape), tuple(v.shape))
        qv = qv + ns.zeros_like(v) if tuple(qv.shape) != shape else qv
        v = v + ns.zeros_like(qv) if tuple(v.shape) != shape else v
        w = q[..., :1] + ns.zeros_like(v[..., :1])
    else:
        w = q[..., :1]
    uv = ns.cross(qv, v)
    uuv = ns.cross(qv, uv)
    return v + 2.0 * (w * uv + uuv)


def qbetween(v0: Array, v1: Array, eps: float = 1e-12) -> Array:
    """Shortest-arc quaternion rotating direction v0 onto v1 (..., 3) -> (..., 4).

    For opposite vectors the arc is ambiguous; a rotation of pi about an axis perpendicular to
    v0 is returned.
    """
    ns = _ns(v0)
    axis = ns.cross(v0, v1)
    w = ns.sqrt((v0 * v0).sum(-1) * (v1 * v1).sum(-1)) + (v0 * v1).sum(-1)
    q = ns.cat([w[..., None], axis], -1)
    # Opposite vectors: w ~ 0 and axis ~ 0; pick an axis perpendicular to v0.
    degenerate = ns.norm(q, keepdim=False) < eps + 1e-9 * ns.sqrt((v0 * v0).sum(-1) * (v1 * v1).sum(-1))
    if bool(degenerate.any()):
        ex = ns.zeros_like(v0)
        ex[..., 0] = 1.0
        ey = ns.zeros_like(v0)
        ey[..., 1] = 1.0
        perp = ns.cross(v0, ex)
        small = ns.norm(perp) < 1e-6 * ns.clip(ns.norm(v0), eps, None)
        perp = ns.where(small, ns.cross(v0, ey), perp)
        alt = ns.cat([ns.zeros_like(w)[..., None], perp], -1)
        q = ns.where(degenerate[..., None], alt, q)
    return qnormalize(q, eps)


def qfix(q: Array) -> Array:
    """Make a quaternion sequence (T, ..., 4) continuous in time by flipping signs (numpy)."""
    q = np.asarray(q)
    out = q.copy()
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    flips = np.cumsum(dots < 0, axis=0) % 2
    out[1:][flips.astype(bool)] *= -1
    return out


def qslerp(q0: Array, q1: Array, t: Array) -> Array:
    """Spherical interpolation between unit quaternions (..., 4) at fraction t (...,) or scalar."""
    ns = _ns(q0)
    dot = (q0 * q1).sum(-1)
    q1 = ns.where((dot < 0)[..., None], -q1, q1)
    dot = ns.abs(dot)
    t = t if not isinstance(t, (int, float)) else t + 0.0 * dot
    theta = ns.atan2(ns.sqrt(ns.clip(1.0 - dot * dot, 0.0, None)), dot)
    sin_t = ns.sin(theta)
    linear = sin_t < 1e-6
    safe = ns.where(linear, ns.ones_like(sin_t), sin_t)
    w0 = ns.where(linear, 1.0 - t, ns.sin((1.0 - t) * theta) / safe)
    w1 = ns.where(linear, t, ns.sin(t * theta) / safe)
    return qnormalize(w0[..., None] * q0 + w1[..., None] * q1)


# ----------------------------------------------------------------------------------- conversions

def quat_to_matrix(q: Array) -> Array:
    """(..., 4) unit quaternions -> (..., 3, 3) rotation matrices."""
    ns = _ns(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    two_s = 2.0 / (q * q).sum(-1)
    rows = [
        1 - two_s * (y * y + z * z), two_s * (x * y - z * w), two_s * (x * z + y * w),
        two_s * (x * y + z * w), 1 - two_s * (x * x + z * z), two_s * (y * z - x * w),
        two_s * (x * z - y * w), two_s * (y * z + x * w), 1 - two_s * (x * x + y * y),
    ]
    m = ns.stack(rows, -1)
    return m.reshape(tuple(q.shape[:-1]) + (3, 3))


def matrix_to_quat(m: Array) -> Array:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions with w >= 0.

    Uses the numerically stable branch choice (largest diagonal term) of Shepperd's method.
    """
    ns = _ns(m)
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    cands = ns.stack(
        [
            ns.stack([1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], -1),
            ns.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], -1),
            ns.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], -1),
            ns.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], -1),
        ],
        -2,
    )  # (..., 4, 4): row k is 4 * q_k * q
    diag = ns.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    if ns is _NP:
        k = np.argmax(diag, axis=-1)
        best = np.take_along_axis(cands, k[..., None, None].repeat(4, -1), axis=-2)[..., 0, :]
    else:
        k = torch.argmax(diag, dim=-1)
        best = torch.gather(cands, -2, k[..., None, None].expand(tuple(k.shape) + (1, 4)))[..., 0, :]
    q = qnormalize(best)
    return ns.where(q[..., :1] < 0, -q, q)


def axis_angle_to_quat(aa: Array) -> Array:
    """(..., 3) axis-angle -> (..., 4) quaternion."""
    ns = _ns(aa)
    angle = ns.norm(aa)  # (..., 1)
    half = 0.5 * angle
    small = angle < 1e-8
    safe = ns.where(small, ns.ones_like(angle), angle)
    k = ns.where(small, 0.5 - angle * angle / 48.0, ns.sin(half) / safe)
    return ns.cat([ns.cos(half), aa * k], -1)


def quat_to_axis_angle(q: Array) -> Array:
    """(..., 4) quaternion -> (..., 3) axis-angle with angle in [0, pi]."""
    ns = _ns(q)
    q = ns.where(q[..., :1] < 0, -q, q)
    s = ns.norm(q[..., 1:])
    angle = 2.0 * ns.atan2(s, q[..., :1])
    small = s < 1e-8
    safe = ns.where(small, ns.ones_like(s), s)
    k = ns.where(small, 2.0 + 0.0 * s, angle / safe)
    return q[..., 1:] * k


def matrix_to_cont6d(m: Array) -> Array:
    """(..., 3, 3) -> (..., 6): first two columns, concatenated (HumanML3D's layout)."""
    ns = _ns(m)
    return ns.cat([m[..., :, 0], m[..., :, 1]], -1)


def cont6d_to_matrix(d6: Array) -> Array:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt, as HumanML3D's ``cont6d_to_matrix``."""
    ns = _ns(d6)
    x_raw, y_raw = d6[..., 0:3], d6[..., 3:6]
    x = x_raw / ns.norm(x_raw)
    z = ns.cross(x, y_raw)
    z = z / ns.norm(z)
    y = ns.cross(z, x)
    return ns.stack([x, y, z], -1)


def quat_to_cont6d(q: Array) -> Array:
    return matrix_to_cont6d(quat_to_matrix(q))


def cont6d_to_quat(d6: Array) -> Array:
    return matrix_to_quat(cont6d_to_matrix(d6))


def _axis_matrix(axis: str, angle: Array) -> Array:
    ns = _ns(angle)
    c, s = ns.cos(angle), ns.sin(angle)
    one, zero = ns.ones_like(angle), ns.zeros_like(angle)
    if axis == "X":
        rows = [one, zero, zero, zero, c, -s, zero, s, c]
    elif axis == "Y":
        rows = [c, zero, s, zero, one, zero, -s, zero, c]
    elif axis == "Z":
        rows = [c, -s, zero, s, c, zero, zero, zero, one]
    else:
        raise ValueError(f"unknown rotation axis {axis!r}; use X, Y or Z")
    return ns.stack(rows, -1).reshape(tuple(angle.shape) + (3, 3))


def euler_to_matrix(angles: Array, order: str) -> Array:
    """(..., 3) Euler angles in radians, intrinsic ``order`` (e.g. "ZXY") -> (..., 3, 3)."""
    order = order.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise ValueError(f"Euler order {order!r} must be a permutation of XYZ")
    m = _axis_matrix(order[0], angles[..., 0])
    m = m @ _axis_matrix(order[1], angles[..., 1])
    return m @ _axis_matrix(order[2], angles[..., 2])


def euler_to_quat(angles: Array, order: str) -> Array:
    return matrix_to_quat(euler_to_matrix(angles, order))


def matrix_to_euler(m: Array, order: str) -> Array:
    """(..., 3, 3) -> (..., 3) intrinsic Euler angles (radians) for ``order``; inverse of
    ``euler_to_matrix`` (middle angle in [-pi/2, pi/2]; at gimbal lock the third angle is 0)."""
    order = order.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise ValueError(f"Euler order {order!r} must be a permutation of XYZ")
    ns = _ns(m)
    i, j, k = ("XYZ".index(a) for a in order)
    # Parity of the permutation decides the signs (Tait-Bryan angles, all three axes distinct).
    sign = 1.0 if (j - i) % 3 == 1 else -1.0
    sj = sign * m[..., i, k]
    sj = ns.clip(sj, -1.0, 1.0)
    a1 = ns.atan2(sj, ns.sqrt(ns.clip(1.0 - sj * sj, 0.0, None)))
    cos1 = ns.sqrt(m[..., j, k] ** 2 + m[..., k, k] ** 2)
    locked = cos1 < 1e-9
    a0 = ns.atan2(-sign * m[..., j, k], m[..., k, k])
    a2 = ns.atan2(-sign * m[..., i, j], m[..., i, i])
    # Gimbal lock: put the whole remaining rotation in a0.
    a0_lock = ns.atan2(sign * m[..., k, j], m[..., j, j])
    a0 = ns.where(locked, a0_lock, a0)
    a2 = ns.where(locked, ns.zeros_like(a2), a2)
    return ns.stack([a0, a1, a2], -1)


def quat_to_euler(q: Array, order: str) -> Array:
    return matrix_to_euler(quat_to_matrix(q), order)


def yaw_quat(angle: Array) -> Array:
    """Rotation by ``angle`` radians about +Y, (...,) -> (..., 4)."""
    ns = _ns(angle)
    half = 0.5 * angle
    zero = ns.zeros_like(half)
    return ns.stack([ns.cos(half), zero, ns.sin(half), zero], -1)
