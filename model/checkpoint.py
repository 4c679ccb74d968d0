"""Checkpoints: safetensors weights with their configuration and provenance (paper S1).

One file per trained component (``kind``: backbone, alignment, style, style_classifier_a,
style_classifier_b, content_classifier). The tensors are the module's ``state_dict`` (contiguous CPU
copies; never pickled); the safetensors header metadata (string -> string) holds ``format``,
``kind``, ``config`` (the full ``ModelConfig`` as sorted JSON), ``config_name``, ``code_revision``
(``git rev-parse HEAD`` when available, ``+dirty`` when the tree has local changes),
``data_fingerprint`` (given by the trainer), ``metrics`` (validation metrics at save time, JSON),
``created`` (UTC ISO time), ``torch`` and ``extra`` (JSON, e.g. the training step). Loading refuses,
with a ``ConfigError`` that lists every difference, a file whose kind is not the requested one,
whose configuration differs from the expected one in the sections that shape that component
(e.g. ``backbone.width: 512 != 128``), or whose tensors do not match the module (unknown, missing
or mis-shaped keys). ``load_module`` builds a component from the file's own config.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, safe_open, save_file
from torch import nn

from morphostyle.errors import ConfigError, DataError
from morphostyle.model.config import ModelConfig, diff, to_dict

FORMAT = "morphostyle-checkpoint/1"

# Config sections that determine each component's tensors (and behaviour).
SECTIONS: dict[str, tuple[str, ...]] = {
    "backbone": ("backbone",),
    "alignment": ("alignment",),
    "style": ("backbone", "style_encoder", "routing", "fusion", "mpsm", "alignment"),
    "style_classifier_a": ("style_clf_a", "num_styles"),
    "style_classifier_b": ("style_clf_b", "num_styles"),
    "content_classifier": ("content_clf", "num_contents"),
}


def code_revision(repo: Path | None = None) -> str | None:
    """``git rev-parse HEAD`` of the source tree (``+dirty`` if modified); outside git (an installed copy, e.g.
    a long run from a ``git archive`` of a commit), ``$MORPHOSTYLE_CODE_REVISION`` when set, else None."""
    import os

    repo = repo or Path(__file__).resolve().parents[1]
    if not (repo / ".git").exists() and os.environ.get("MORPHOSTYLE_CODE_REVISION"):
        return os.environ["MORPHOSTYLE_CODE_REVISION"]
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True, timeout=5)
        if rev.returncode != 0:
            return None
        st = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=repo,
                            capture_output=True, text=True, timeout=5)
        return rev.stdout.strip() + ("+dirty" if st.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"  # the shipped checkpoints (package data)


@dataclass
class Checkpoint:
    path: Path
    kind: str
    config: ModelConfig
    state: dict[str, torch.Tensor]
    metadata: dict[str, str]
    metrics: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def code_revision(self) -> str | None:
        return self.metadata.get("code_revision") or None

    @property
    def data_fingerprint(self) -> str | None:
        return self.metadata.get("data_fingerprint") or None


def save_checkpoint(path: str | Path, module: nn.Module | dict[str, torch.Tensor], config: ModelConfig, kind: str,
                    metrics: dict[str, Any] | None = None, data_fingerprint: str | None = None,
                    extra: dict[str, Any] | None = None) -> Path:
    """Write ``module``'s state dict and provenance to ``path`` (atomically)."""
    if kind not in SECTIONS:
        raise ConfigError(f"unknown checkpoint kind {kind!r}", hint=f"use one of {', '.join(SECTIONS)}")
    state = module.state_dict() if isinstance(module, nn.Module) else module
    tensors = {k: v.detach().to("cpu").contiguous().clone() for k, v in state.items()}
    meta = {
        "format": FORMAT,
        "kind": kind,
        "config": json.dumps(to_dict(config), sort_keys=True),
        "config_name": config.name,
        "code_revision": code_revision() or "",
        "data_fingerprint": data_fingerprint or "",
        "metrics": json.dumps(metrics or {}, sort_keys=True),
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "torch": torch.__version__,
        "extra": json.dumps(extra or {}, sort_keys=True),
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    save_file(tensors, str(tmp), metadata=meta)
    os.replace(tmp, path)
    return path


def read_checkpoint(path: str | Path) -> Checkpoint:
    """Read a checkpoint file without building anything."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"checkpoint not found: {path}")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = dict(f.metadata() or {})
        state = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as err:
        raise DataError(f"{path} is not a readable safetensors checkpoint: {err}") from err
    if meta.get("format") != FORMAT:
        raise DataError(f"{path} is not a MorphoStyle checkpoint (format {meta.get('format')!r}, expected {FORMAT!r})")
    try:
        cfg_dict = json.loads(meta["config"])
        metrics = json.loads(meta.get("metrics") or "{}")
        extra = json.loads(meta.get("extra") or "{}")
    except (KeyError, json.JSONDecodeError) as err:
        raise DataError(f"{path}: malformed checkpoint metadata ({err})") from err
    try:
        cfg = ModelConfig.from_dict(cfg_dict)
    except ConfigError as err:
        raise ConfigError(f"{path}: its stored configuration is not valid here: {err}",
                          hint="the checkpoint was written by another version of MorphoStyle") from err
    return Checkpoint(path, meta.get("kind", ""), cfg, state, meta, metrics, extra)


def config_differences(stored: ModelConfig, expected: ModelConfig, kind: str) -> list[str]:
    """Differences between two configs in the sections that shape ``kind``."""
    a, b = to_dict(stored), to_dict(expected)
    keys = SECTIONS[kind]
    return diff({k: a[k] for k in keys}, {k: b[k] for k in keys})


def check_state(state: dict[str, torch.Tensor], module: nn.Module, where: str) -> None:
    """ConfigError unless ``state`` has exactly ``module``'s keys and shapes."""
    own = module.state_dict()
    unknown = sorted(set(state) - set(own))
    missing = sorted(set(own) - set(state))
    shapes = [f"{k}: {tuple(state[k].shape)} != {tuple(own[k].shape)}" for k in sorted(set(state) & set(own))
              if tuple(state[k].shape) != tuple(own[k].shape)]
    problems = []
    if unknown:
        problems.append(f"unknown tensors: {', '.join(unknown[:10])}" + (" ..." if len(unknown) > 10 else ""))
    if missing:
        problems.append(f"missing tensors: {', '.join(missing[:10])}" + (" ..." if len(missing) > 10 else ""))
    if shapes:
        problems.append(f"shape mismatches: {'; '.join(shapes[:10])}")
    if problems:
        raise ConfigError(f"{where} does not match the model: " + " | ".join(problems),
                          hint="load it with the configuration it was trained with")


def load_checkpoint(path: str | Path, module: nn.Module, kind: str,
                    expected_config: ModelConfig | None = None) -> Checkpoint:
    """Load ``path`` into ``module`` after checking its kind, config and tensors; returns the Checkpoint."""
    ck = read_checkpoint(path)
    if ck.kind != kind:
        raise ConfigError(f"{ck.path} holds a {ck.kind!r} checkpoint, not {kind!r}")
    if expected_config is not None:
        differences = config_differences(ck.config, expected_config, kind)
        if differences:
            raise ConfigError(
                f"{ck.path} was trained with a different configuration (checkpoint != expected): "
                + "; ".join(differences),
                hint=f"use the configuration {ck.config.name!r} stored in the checkpoint",
            )
    check_state(ck.state, module, str(ck.path))
    module.load_state_dict(ck.state, strict=True)
    return ck


def build_module(kind: str, cfg: ModelConfig) -> nn.Module:
    """A fresh component of ``kind`` for ``cfg``."""
    from morphostyle.model.nets.alignment import AlignmentModel
    from morphostyle.model.nets.backbone import Backbone
    from morphostyle.model.nets.classifiers import ConvAttentionClassifier, TransformerClassifier
    from morphostyle.model.nets.style import StyleBranch

    builders = {
        "backbone": lambda: Backbone(cfg.backbone),
        "alignment": lambda: AlignmentModel(cfg.alignment, cfg.backbone.feature_dim),
        "style": lambda: StyleBranch(cfg),
        "style_classifier_a": lambda: TransformerClassifier(cfg.style_clf_a, cfg.num_styles),
        "style_classifier_b": lambda: ConvAttentionClassifier(cfg.style_clf_b, cfg.num_styles),
        "content_classifier": lambda: ConvAttentionClassifier(cfg.content_clf, cfg.num_contents),
    }
    if kind not in builders:
        raise ConfigError(f"unknown checkpoint kind {kind!r}", hint=f"use one of {', '.join(builders)}")
    return builders[kind]()


def load_module(path: str | Path, kind: str,
                expected_config: ModelConfig | None = None) -> tuple[nn.Module, Checkpoint]:
    """Build the component from the checkpoint's own config, load it, return (module in eval mode, Checkpoint)."""
    ck = read_checkpoint(path)
    module = build_module(kind, ck.config)
    load_checkpoint(path, module, kind, expected_config)
    return module.eval(), ck
