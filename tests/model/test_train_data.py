"""Training data helpers without the real data: DTW on known warps, crops, per-step generators,
optimiser state round trip through safetensors + JSON."""

import numpy as np
import torch

from morphostyle.model.train.common import load_optimizer, save_optimizer
from morphostyle.model.train.data import crop, dtw_path, phase_features, step_rng


def test_dtw_recovers_a_known_monotone_warp():
    rng = np.random.default_rng(0)
    b = np.cumsum(rng.normal(size=(60, 5)), axis=0)  # distinct rows
    steps = rng.permutation(np.r_[np.ones(59, int), np.zeros(30, int)])  # increments of 0 or 1
    m = np.concatenate([[0], np.cumsum(steps)])  # (90,) from 0 to 59, every row of b used
    a = b[m]
    assert np.array_equal(dtw_path(a, b), m)


def test_dtw_of_identical_sequences_is_the_identity_and_monotone_on_a_sine():
    t = np.linspace(0, 4 * np.pi, 120)
    a = np.stack([np.sin(t), np.cos(t)], 1)
    assert np.array_equal(dtw_path(a, a), np.arange(120))
    u = np.linspace(0, 1, 90) ** 1.3 * 4 * np.pi  # a slower start
    match = dtw_path(a, np.stack([np.sin(u), np.cos(u)], 1))
    assert (np.diff(match) >= 0).all() and match[0] == 0 and match[-1] == 89
    assert np.abs(u[match] - t).max() < 0.2  # within about one sample of the true alignment


def test_phase_features_ignore_the_global_position():
    rng = np.random.default_rng(1)
    raw = rng.normal(size=(30, 263))
    moved = raw.copy()
    moved[:, 1:3] += 5.0  # root planar velocity is not part of the phase features
    assert np.allclose(phase_features(raw), phase_features(moved))


def test_crop_edge_pads_and_reports_valid_rows():
    x = np.arange(10, dtype=np.float32)[:, None]
    w, valid = crop(x, 6, 8)
    assert valid == 4 and w.shape == (8, 1) and (w[4:] == 9).all()
    w, valid = crop(x, 2, 4)
    assert valid == 4 and (w[:, 0] == [2, 3, 4, 5]).all()


def test_step_generators_depend_only_on_seed_and_step():
    assert step_rng(3, 10).random() == step_rng(3, 10).random()
    assert step_rng(3, 10).random() != step_rng(3, 11).random()
    assert step_rng(3, 10, 1).random() != step_rng(3, 10, 2).random()


def test_optimizer_state_round_trips_without_pickle(tmp_path):
    torch.manual_seed(0)
    net = torch.nn.Linear(4, 3)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-2)
    for _ in range(3):
        opt.zero_grad()
        net(torch.randn(8, 4)).pow(2).mean().backward()
        opt.step()
    save_optimizer(tmp_path / "o.safetensors", opt)
    net2 = torch.nn.Linear(4, 3)
    net2.load_state_dict(net.state_dict())
    opt2 = torch.optim.AdamW(net2.parameters(), lr=1e-2)
    load_optimizer(tmp_path / "o.safetensors", opt2)
    x = torch.randn(8, 4)
    for o, n in ((opt, net), (opt2, net2)):
        o.zero_grad()
        n(x).pow(2).mean().backward()
        o.step()
    assert all(torch.equal(p, q) for p, q in zip(net.parameters(), net2.parameters(), strict=True))
