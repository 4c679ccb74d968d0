"""Checkpoints: safetensors round trip with config and provenance, refusals with what differs."""

from __future__ import annotations

import json
import struct

import pytest
import torch

from morphostyle.errors import ConfigError, DataError
from morphostyle.model.checkpoint import load_checkpoint, load_module, read_checkpoint, save_checkpoint
from morphostyle.model.config import PAPER, SMALL
from morphostyle.model.nets.backbone import Backbone
from morphostyle.model.nets.style import StyleBranch
from morphostyle.model.seeding import seeded


def test_round_trip_with_metadata(tmp_path):
    with seeded(3):
        style = StyleBranch(SMALL)
    path = save_checkpoint(tmp_path / "style.safetensors", style, SMALL, "style",
                           metrics={"val_loss": 0.25}, data_fingerprint="abc123", extra={"step": 7})
    # a plain safetensors file: 8-byte little-endian header length, then a JSON header (no pickle)
    raw = path.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8:8 + n])
    assert header["__metadata__"]["kind"] == "style"
    with seeded(4):
        fresh = StyleBranch(SMALL)
    assert not torch.equal(fresh.encoder.mlp[0].weight, style.encoder.mlp[0].weight)
    ck = load_checkpoint(path, fresh, "style", expected_config=SMALL)
    for k, v in style.state_dict().items():
        assert torch.equal(v, fresh.state_dict()[k]), k
    assert ck.config == SMALL and ck.metrics == {"val_loss": 0.25} and ck.extra == {"step": 7}
    assert ck.data_fingerprint == "abc123"
    rev = ck.code_revision
    assert rev is None or len(rev.split("+")[0]) == 40
    module, ck2 = load_module(path, "style")
    assert isinstance(module, StyleBranch) and not module.training and ck2.kind == "style"


def test_mismatched_config_is_refused_with_the_difference(tmp_path):
    path = save_checkpoint(tmp_path / "backbone.safetensors", Backbone(SMALL.backbone), SMALL, "backbone")
    with pytest.raises(ConfigError, match=r"backbone\.width: 128 != 512"):
        load_checkpoint(path, Backbone(PAPER.backbone), "backbone", expected_config=PAPER)
    with pytest.raises(ConfigError, match="shape mismatches"):  # no config given: the tensors still disagree
        load_checkpoint(path, Backbone(PAPER.backbone), "backbone")
    with pytest.raises(ConfigError, match="not 'style'"):
        load_checkpoint(path, StyleBranch(SMALL), "style")


def test_unknown_and_missing_tensors_are_refused(tmp_path):
    bb = Backbone(SMALL.backbone)
    state = dict(bb.state_dict())
    state["extra.weight"] = torch.zeros(3)
    path = save_checkpoint(tmp_path / "b.safetensors", state, SMALL, "backbone")
    with pytest.raises(ConfigError, match="unknown tensors: extra.weight"):
        load_checkpoint(path, Backbone(SMALL.backbone), "backbone", expected_config=SMALL)
    del state["extra.weight"], state["feat_mean"]
    path = save_checkpoint(tmp_path / "c.safetensors", state, SMALL, "backbone")
    with pytest.raises(ConfigError, match="missing tensors: feat_mean"):
        load_checkpoint(path, Backbone(SMALL.backbone), "backbone")


def test_not_a_checkpoint(tmp_path):
    bad = tmp_path / "x.safetensors"
    bad.write_bytes(b"not a safetensors file at all")
    with pytest.raises(DataError):
        read_checkpoint(bad)
    with pytest.raises(DataError, match="not found"):
        read_checkpoint(tmp_path / "missing.safetensors")
