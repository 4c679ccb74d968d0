"""Evaluation measures on cases with known answers (model/measures.py)."""

import numpy as np
import pytest
import scipy.linalg

from morphostyle.model.eval import measures as M
from morphostyle.motion.skeleton import canonical_skeleton


def _psd(rng, d):
    a = rng.normal(size=(d, d))
    return a @ a.T + 0.1 * np.eye(d)


def test_sqrtm_psd_squares_back_and_matches_diagonal():
    assert np.allclose(M.sqrtm_psd(np.diag([4.0, 9.0])), np.diag([2.0, 3.0]))
    a = _psd(np.random.default_rng(0), 6)
    r = M.sqrtm_psd(a)
    assert np.allclose(r @ r, a) and np.allclose(r, r.T)
    # A rank-deficient PSD matrix (round-off negative eigenvalues) stays real and finite.
    v = np.random.default_rng(1).normal(size=(5, 2))
    assert np.isfinite(M.sqrtm_psd(v @ v.T)).all()


def test_frechet_distance_known_values():
    # 1-D: N(0, 1) vs N(3, 4): 9 + 1 + 4 - 2 * sqrt(1 * 4) = 10.
    assert M.frechet_distance(np.zeros(1), np.eye(1), np.full(1, 3.0), 4 * np.eye(1)) == pytest.approx(10.0)
    # Commuting covariances diag(1, 4), diag(4, 1): 5 + 5 - 2 (2 + 2) = 2.
    assert M.frechet_distance(np.zeros(2), np.diag([1.0, 4.0]), np.zeros(2), np.diag([4.0, 1.0])) == pytest.approx(2.0)
    # General case equals the textbook formula with scipy's sqrtm of S1 S2.
    rng = np.random.default_rng(2)
    s1, s2, m1, m2 = _psd(rng, 5), _psd(rng, 5), rng.normal(size=5), rng.normal(size=5)
    ref = (m1 - m2) @ (m1 - m2) + np.trace(s1 + s2) - 2 * np.trace(scipy.linalg.sqrtm(s1 @ s2)).real
    assert M.frechet_distance(m1, s1, m2, s2) == pytest.approx(ref, rel=1e-8)


def test_fid_of_a_shifted_sample_is_the_squared_shift():
    x = np.random.default_rng(3).normal(size=(200, 8))
    assert M.fid(x, x) == pytest.approx(0.0, abs=1e-8)
    c = np.arange(8) * 0.1
    assert M.fid(x, x + c) == pytest.approx(float(c @ c), rel=1e-8)
    assert M.fid(x, x * 2.0) > 1.0


def test_diversity_two_points():
    x = np.array([[0.0, 0.0], [3.0, 4.0]])
    assert M.diversity(x, pairs=300, seed=0) == pytest.approx(5.0)
    assert M.diversity(np.zeros((10, 3))) == 0.0


def test_r_precision_perfect_and_shuffled():
    rng = np.random.default_rng(4)
    z = rng.normal(size=(64, 16))
    assert M.r_precision(z, z)["top1"] == 1.0
    assert M.r_precision(z, z)["n"] == 64
    # Every motion's text is the farthest point: no hit in the top 3.
    r = M.r_precision(z, -z * 100)
    assert r["top3"] < 0.2
    # Identical keys count as hits: all rows share a key -> top-1 = 1 whatever the texts.
    assert M.r_precision(z, rng.normal(size=(64, 16)), keys=np.zeros(64))["top1"] == 1.0


def test_topk_sra_and_content_accuracy():
    logits = np.array([[3.0, 2.0, 1.0, 0.0], [0.0, 1.0, 2.0, 3.0], [1.0, 0.0, 0.0, 0.0]])
    labels = np.array([0, 1, -1])  # the -1 row is skipped
    assert M.topk_accuracy(logits, labels, 1) == 0.5
    assert M.sra(logits, labels) == {"top1": 0.5, "top3": 1.0}
    assert M.content_accuracy(logits, np.array([1, 3, 0])) == pytest.approx(2 / 3)


def _feet(speed_mps, height, frames=40):
    j = np.zeros((frames, 22, 3))
    j[:, :, 1] = 1.0  # everything high
    j[:, [10, 11], 1] = height
    j[:, [10, 11], 0] = (np.arange(frames) * speed_mps / M.FPS)[:, None]
    return j


def test_foot_skating_is_the_mean_contact_speed():
    v, n = M.foot_skating(_feet(1.0, 0.02))
    assert v == pytest.approx(1.0) and n == 2 * 39
    assert M.foot_skating(_feet(1.0, 0.08)) == (0.0, 0)  # above 5 cm: no contact


def test_skating_ratio_thresholds():
    assert M.skating_ratio(_feet(1.0, 0.02)) == pytest.approx(1.0)
    assert M.skating_ratio(_feet(0.4, 0.02)) == 0.0  # below 0.5 m/s
    assert M.skating_ratio(_feet(1.0, 0.10)) == 0.0  # no contact
    j = _feet(0.0, 0.02)
    j[20, [10, 11], 0] = 0.2  # a single-frame jump of 4 m/s: the 5-frame mean rules it out for one step only
    assert 0.0 < M.skating_ratio(j) <= 2 / 39


def test_bone_length_mae_and_tstd():
    sk = canonical_skeleton()
    rest = sk.rest_positions()  # (22, 3)
    joints = np.repeat(rest[None] * 1.01, 10, axis=0)
    expect = 100 * 0.01 * sk.bone_lengths[1:].mean()
    assert M.bone_length_mae(joints, sk.bone_lengths) == pytest.approx(expect)
    assert M.bone_length_mae(joints, sk.bone_lengths[1:]) == pytest.approx(expect)
    assert M.bone_length_tstd(joints) == pytest.approx(0.0, abs=1e-10)
    wobble = np.stack([rest * (1.0 + (0.01 if t % 2 else -0.01)) for t in range(10)])
    assert M.bone_length_tstd(wobble) == pytest.approx(100 * 0.01 * sk.bone_lengths[1:].mean())


def test_beta_swap_response_and_beta_corr():
    rng = np.random.default_rng(5)
    la, lb = rng.uniform(0.1, 0.5, 21), rng.uniform(0.1, 0.5, 21)
    assert M.beta_swap_response(la, lb, la, lb) == pytest.approx(1.0)
    assert M.beta_swap_response(la, la, la, lb) == pytest.approx(0.0)
    assert M.beta_swap_response(lb, la, la, lb) == pytest.approx(-1.0)
    assert M.beta_swap_response(np.stack([la, la]), np.stack([lb, lb]), la, lb) == pytest.approx(1.0)
    s = rng.normal(size=(4, 21))
    assert M.beta_corr(2 * s + 1, s) == pytest.approx(1.0)
    assert M.beta_corr(-s, s) == pytest.approx(-1.0)
    assert np.isnan(M.beta_corr(np.zeros_like(s), s))
