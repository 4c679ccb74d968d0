"""The tiny model configuration and run helpers shared by the training tests (stages, distributed)."""

from __future__ import annotations

import json
from dataclasses import replace

import torch

from morphostyle.model.checkpoint import read_checkpoint
from morphostyle.model.config import (
    AlignmentConfig,
    BackboneConfig,
    ConvClassifierConfig,
    FusionConfig,
    MPSMConfig,
    RoutingConfig,
    StyleEncoderConfig,
    TransformerClassifierConfig,
    get_config,
    to_dict,
)
from morphostyle.model.train.common import TrainSettings

TINY = replace(
    get_config("small"), name="tiny",
    backbone=BackboneConfig(width=32, depth=1),
    style_encoder=StyleEncoderConfig(channels=(16, 16, 16), mlp_hidden=16, style_dim=16),
    routing=RoutingConfig(k=4, hidden=8, joint_dim=8), fusion=FusionConfig(hidden=16),
    mpsm=MPSMConfig(rank=4, gate_channels=(16, 8)),
    alignment=AlignmentConfig(movement_channels=16, gru_hidden=16, embed_dim=16, text_hidden=16),
    style_clf_a=TransformerClassifierConfig(d_model=16, layers=1, heads=2, ff=32),
    style_clf_b=ConvClassifierConfig(channels=(16, 16, 16)),
    content_clf=ConvClassifierConfig(channels=(16, 16, 16), seed=41),
)


def tiny_overrides() -> list[str]:
    """``--set`` assignments that turn the ``small`` configuration into ``TINY`` (for the command line)."""
    out: list[str] = []

    def walk(a: dict, b: dict, path: str) -> None:
        for k in b:
            sub = f"{path}.{k}" if path else k
            if isinstance(b[k], dict):
                walk(a[k], b[k], sub)
            elif a[k] != b[k]:
                out.append(f"{sub}={json.dumps(b[k])}")

    walk(to_dict(get_config("small")), to_dict(TINY), "")
    return out


def settings(root, stage, name, **kw) -> TrainSettings:
    base = dict(stage=stage, config="small", out=str(root / name), steps=8, batch=8, window=32, lr=3e-3, warmup=1,
                val_every=1000, save_every=1000, log_every=1, cache=str(root / "clips"), pairs=str(root / "pairs"),
                progress=False)
    base.update(kw)
    return TrainSettings(**base)


def losses(run_dir, key="loss"):
    return [r[key] for r in map(json.loads, (run_dir / "log.jsonl").read_text().splitlines()) if key in r]


def state(path):
    return read_checkpoint(path).state


def same(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
