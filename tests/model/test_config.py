"""Model configurations: named lookup, dict round trip, unknown keys refused, paper sizes."""

from __future__ import annotations

import json

import pytest

from morphostyle.errors import ConfigError
from morphostyle.model.config import PAPER, SMALL, ModelConfig, diff, get_config


def test_named_configs_and_round_trip():
    assert get_config("paper") is PAPER and get_config("small") is SMALL
    for cfg in (PAPER, SMALL):
        d = json.loads(json.dumps(cfg.to_dict()))
        assert ModelConfig.from_dict(d) == cfg
        assert diff(cfg, ModelConfig.from_dict(d)) == []
    with pytest.raises(ConfigError, match="unknown model configuration"):
        get_config("huge")


def test_unknown_key_is_refused_with_its_path():
    d = SMALL.to_dict()
    d["backbone"]["widht"] = 64
    with pytest.raises(ConfigError, match=r"backbone.*widht"):
        ModelConfig.from_dict(d)
    with pytest.raises(ConfigError, match="frobnicate"):
        ModelConfig.from_dict({"frobnicate": 1})
    with pytest.raises(ConfigError, match="backbone.width"):
        ModelConfig.from_dict({"backbone": {"width": "wide"}})


def test_invalid_values_are_refused():
    with pytest.raises(ConfigError, match="padding"):
        ModelConfig.from_dict({"backbone": {"padding": "reflect"}})
    with pytest.raises(ConfigError, match="routing.k"):
        ModelConfig.from_dict({"routing": {"k": 0}})


def test_paper_sizes():
    b = PAPER.backbone
    assert (b.width, b.down_t, b.stride_t, b.depth, b.dilation_growth) == (512, 2, 2, 3, 3)
    assert b.fsq.levels == (8, 5, 5, 5) and b.shape.dim == 32
    assert PAPER.style_encoder.channels == (64, 128, 256) and PAPER.style_dim == 256
    assert (PAPER.routing.k, PAPER.routing.kin_dim, PAPER.routing.joint_dim) == (8, 12, 128)
    assert PAPER.mpsm.rank == 16 and PAPER.backbone.width + PAPER.style_dim == 768
    assert PAPER.mpsm.gate_channels == (256, 128)
    o = PAPER.style_optim
    assert (o.lr, o.betas, o.weight_decay, o.lr_mult_routing_fusion) == (1.5e-5, (0.9, 0.99), 1e-4, 5.0)
    assert (o.warmup_steps, o.lr_min, o.batch_size, o.grad_clip) == (50, 1e-6, 24, 5.0)
    lc = PAPER.loss
    assert (lc.w_rec_code, lc.w_supcon, lc.supcon_tau, lc.w_content, lc.w_style) == (0.5, 0.15, 0.1, 0.05, 0.05)
    assert (lc.w_dir, lc.w_mag, lc.mag_gamma, lc.style_ramp_epochs) == (0.5, 0.25, 1.5, 3.0)
    # small: same architecture, narrower, and a wider FSQ code (ours: 8 dims, the paper's 4 levels kept in each)
    assert SMALL.backbone.down_t == b.down_t and b.fsq.levels == (8, 5, 5, 5)
    assert SMALL.backbone.fsq.levels == (8, 8, 8, 8, 5, 5, 5, 5)
    assert SMALL.backbone.width < b.width


def test_beta_dim_matches_the_body_model():
    body = pytest.importorskip("morphostyle.motion.body.presets")
    assert PAPER.backbone.shape.beta_dim == body.BETA_DIM
