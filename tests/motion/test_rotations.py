"""Rotation conversions: round trips, agreement between representations, numpy == torch."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from morphostyle.motion import rotations as R

ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]


def _quats(n=64, seed=0):
    return R.qnormalize(np.random.default_rng(seed).normal(size=(n, 4)))


def test_quat_matrix_round_trip_and_action():
    q = _quats()
    m = R.quat_to_matrix(q)
    assert np.allclose(m @ np.swapaxes(m, -1, -2), np.eye(3), atol=1e-12)
    assert np.allclose(np.abs((R.matrix_to_quat(m) * q).sum(-1)), 1.0, atol=1e-12)
    v = np.random.default_rng(1).normal(size=(64, 3))
    assert np.allclose(R.qrot(q, v), (m @ v[..., None])[..., 0], atol=1e-12)


def test_qmul_composes_like_matrices_and_qinv_inverts():
    a, b = _quats(seed=2), _quats(seed=3)
    assert np.allclose(R.quat_to_matrix(R.qmul(a, b)), R.quat_to_matrix(a) @ R.quat_to_matrix(b))
    ident = R.qmul(a, R.qinv(a))
    assert np.allclose(np.abs(ident[:, 0]), 1.0)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_round_trip(order):
    rng = np.random.default_rng(4)
    angles = rng.uniform(-np.pi, np.pi, size=(200, 3))
    angles[:, 1] = rng.uniform(-1.5, 1.5, size=200)  # away from gimbal lock
    m = R.euler_to_matrix(angles, order)
    back = R.matrix_to_euler(m, order)
    assert np.allclose(R.euler_to_matrix(back, order), m, atol=1e-10)
    assert np.allclose(back, angles, atol=1e-9)


def test_euler_order_is_intrinsic_product():
    a = np.array([0.3, -0.4, 1.1])
    rz = R.euler_to_matrix(np.array([a[0], 0, 0]), "ZXY")
    rx = R.euler_to_matrix(np.array([0, a[1], 0]), "ZXY")
    ry = R.euler_to_matrix(np.array([0, 0, a[2]]), "ZXY")
    assert np.allclose(R.euler_to_matrix(a, "ZXY"), rz @ rx @ ry)
    with pytest.raises(ValueError):
        R.euler_to_matrix(a, "XXY")


def test_axis_angle_and_6d_round_trips():
    q = _quats(seed=5)
    aa = R.quat_to_axis_angle(q)
    assert np.allclose(R.quat_to_matrix(R.axis_angle_to_quat(aa)), R.quat_to_matrix(q), atol=1e-12)
    assert np.allclose(R.quat_to_axis_angle(R.qidentity((3,))), 0.0)
    d6 = R.quat_to_cont6d(q)
    assert np.allclose(R.cont6d_to_matrix(d6), R.quat_to_matrix(q), atol=1e-12)
    assert np.allclose(d6[:, :3], R.quat_to_matrix(q)[:, :, 0])  # first column first


def test_qbetween_including_opposite_vectors():
    rng = np.random.default_rng(6)
    a, b = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    rot = R.qrot(R.qbetween(a, b), a)
    assert np.allclose(rot / np.linalg.norm(rot, axis=-1, keepdims=True),
                       b / np.linalg.norm(b, axis=-1, keepdims=True), atol=1e-12)
    up = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    q = R.qbetween(up, -up)
    assert np.isfinite(q).all() and np.allclose(R.qrot(q, up), -up, atol=1e-12)


def test_slerp_endpoints_and_midpoint():
    q0, q1 = _quats(8, 7), _quats(8, 8)
    assert np.allclose(np.abs((R.qslerp(q0, q1, 0.0) * q0).sum(-1)), 1)
    assert np.allclose(np.abs((R.qslerp(q0, q1, 1.0) * q1).sum(-1)), 1)
    mid = R.qslerp(q0, q1, 0.5)
    d0 = np.abs((mid * q0).sum(-1))
    d1 = np.abs((mid * q1).sum(-1))
    assert np.allclose(d0, d1)
    same = R.qslerp(q0, q0, 0.3)  # degenerate arc stays finite
    assert np.isfinite(same).all()


def test_qfix_removes_sign_flips():
    q = _quats(1, 9).repeat(6, axis=0)
    q[[1, 3, 4]] *= -1
    fixed = R.qfix(q)
    assert (np.sum(fixed[1:] * fixed[:-1], axis=-1) > 0).all()


def test_torch_matches_numpy_and_has_gradients():
    q = _quats(seed=10)
    v = np.random.default_rng(11).normal(size=(64, 3))
    qt = torch.tensor(q, requires_grad=True)
    out = R.qrot(qt, torch.tensor(v))
    assert np.allclose(out.detach().numpy(), R.qrot(q, v))
    out.sum().backward()
    assert qt.grad is not None and torch.isfinite(qt.grad).all()
    for fn in (R.quat_to_matrix, R.quat_to_cont6d, R.quat_to_axis_angle):
        assert np.allclose(fn(torch.tensor(q)).numpy(), fn(q), atol=1e-12)
    m = R.quat_to_matrix(q)
    assert np.allclose(R.matrix_to_quat(torch.tensor(m)).numpy(), R.matrix_to_quat(m))


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, (4,), elements=st.floats(-10, 10)).filter(lambda x: np.linalg.norm(x) > 1e-3))
def test_matrix_to_quat_property(raw):
    q = R.qnormalize(raw)
    back = R.matrix_to_quat(R.quat_to_matrix(q))
    assert abs(abs(float((back * q).sum())) - 1.0) < 1e-9
