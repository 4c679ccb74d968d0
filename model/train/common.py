"""What every training stage shares: run settings, the run folder, optimiser state, per-step seeding.

The ``morphostyle train`` command that drives the stages is ``model/train/cli.py``. A run folder holds
``log.jsonl`` (one JSON object per logged step and per validation), ``last/`` (the resume state: each
trained module as a safetensors checkpoint, each optimiser's tensors as safetensors with its non-tensor
state in ``state.json``; never pickle) and, when the stage ends, the final checkpoints
``<kind>.safetensors`` with the validation metrics, the data fingerprint and the code revision in their
metadata. Determinism: the batch of step s comes from ``numpy.random.default_rng([seed, stream, s])``
and the torch RNG (dropout, style dropout) is re-seeded from (seed, s) before every step, so a run
resumed from step k continues bit-exactly as if it had never stopped, and two runs with the same seed
give the same weights on CPU. CUDA is used when present (bfloat16 autocast there only); on CPU training
uses ``--threads`` (default 2) threads.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from morphostyle.errors import ConfigError, DataError
from morphostyle.model.checkpoint import load_checkpoint, save_checkpoint
from morphostyle.model.config import ModelConfig, OptimConfig
from morphostyle.paths import cache_dir, runs_dir

DEFAULT_CACHE = cache_dir("clips")
DEFAULT_PAIRS = cache_dir("pairs")
CAPTIONS_CACHE = cache_dir("captions")


@dataclass(frozen=True)
class TrainSettings:
    """One training run (the command's arguments)."""

    stage: str  # "backbone" | "aux" | "style"
    config: str = "small"  # named model configuration
    out: str = ""  # run folder (default runs/<stage>-<config>)
    steps: int = 0  # optimisation steps (0 = the stage's default for the config)
    batch: int = 0  # batch size (0 = the config's)
    window: int = 64  # training window rows (evaluation always uses 196)
    lr: float = 0.0  # peak learning rate (0 = the config's)
    warmup: int = -1  # warm-up steps (-1 = min(config's, steps // 10))
    seed: int = 0  # data and dropout seed
    val_every: int = 250  # steps between validations
    save_every: int = 250  # steps between resume states
    log_every: int = 10  # steps between log lines
    threads: int = 2  # torch CPU threads
    device: str = "auto"  # "auto" | "cpu" | "cuda"
    cache: str = str(DEFAULT_CACHE)  # clip cache
    pairs: str = str(DEFAULT_PAIRS)  # shape-pair pool
    weights: str = ""  # folder with the trained backbone/aux checkpoints (style stage; default runs)
    limit_clips: int = 0  # use only the first N clips per split (tests)
    snapshot_every: int = 0  # style stage: keep style + presets every N steps in <run>/snapshots/<step>/ (0 = none)
    stop_after: int = 0  # stop (after saving the resume state) once this many steps are done; 0 = run to the end
    progress: bool = True

    @property
    def run_dir(self) -> Path:
        return Path(self.out) if self.out else runs_dir(f"{self.stage}-{self.config}")


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda requested but no CUDA device is available")
    return torch.device(name)


def stage_optim(cfg: OptimConfig, s: TrainSettings, steps: int) -> OptimConfig:
    """The config's optimiser settings with the run's overrides (batch, lr, warm-up)."""
    warm = s.warmup if s.warmup >= 0 else min(cfg.warmup_steps, max(1, steps // 10))
    return replace(cfg, batch_size=s.batch or cfg.batch_size, lr=s.lr or cfg.lr, warmup_steps=warm)


def seed_step(seed: int, step: int, stream: int = 0) -> torch.Generator:
    """Seed the global torch RNG for one step and return a CPU generator of the same step."""
    value = (seed * 1_000_003 + stream * 7_919 + step) % (2**63)
    torch.manual_seed(value)
    g = torch.Generator()
    g.manual_seed(value)
    return g


# ----------------------------------------------------------------------- optimiser state

def save_optimizer(path: Path, optimizer: torch.optim.Optimizer) -> None:
    """Optimiser state: tensors to ``path`` (safetensors), the rest to ``path.json``."""
    sd = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for idx, st in sd["state"].items():
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"{idx}.{k}"] = v.detach().cpu().contiguous().clone()
            else:
                scalars.setdefault(str(idx), {})[k] = v
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(path))
    Path(str(path) + ".json").write_text(json.dumps({"param_groups": sd["param_groups"], "scalars": scalars}))


def load_optimizer(path: Path, optimizer: torch.optim.Optimizer) -> None:
    tensors = load_file(str(path))
    meta = json.loads(Path(str(path) + ".json").read_text())
    state: dict[int, dict[str, Any]] = {}
    for key, v in tensors.items():
        idx, k = key.split(".", 1)
        state.setdefault(int(idx), {})[k] = v
    for idx, st in meta["scalars"].items():
        state.setdefault(int(idx), {}).update(st)
    optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


# ------------------------------------------------------------------------------- run folder

class Run:
    """A run folder: JSON-lines log, resume state, final checkpoints."""

    def __init__(self, settings: TrainSettings, cfg: ModelConfig, fingerprint: str) -> None:
        self.settings = settings
        self.cfg = cfg
        self.fingerprint = fingerprint
        self.dir = settings.run_dir
        self.dir.mkdir(parents=True, exist_ok=True)
        self.log_path = self.dir / "log.jsonl"
        self.t0 = time.perf_counter()
        self.elapsed_before = 0.0

    def log(self, record: dict[str, Any]) -> None:
        record = {"time": round(self.elapsed(), 2), **record}
        with self.log_path.open("a") as f:
            f.write(json.dumps(record, sort_keys=True) + "\n")

    def elapsed(self) -> float:
        return self.elapsed_before + time.perf_counter() - self.t0

    def truncate_log(self, step: int) -> None:
        """Drop log lines written after the resume state's step (they will be written again)."""
        if not self.log_path.exists():
            return
        keep = [ln for ln in self.log_path.read_text().splitlines() if ln.strip()
                and json.loads(ln).get("step", 0) <= step]
        self.log_path.write_text("".join(k + "\n" for k in keep))

    def save_state(self, step: int, modules: dict[str, nn.Module], optimizers: dict[str, torch.optim.Optimizer],
                   extra: dict[str, Any] | None = None) -> None:
        last = self.dir / "last"
        tmp = self.dir / "last.tmp"
        tmp.mkdir(parents=True, exist_ok=True)
        for kind, m in modules.items():
            save_checkpoint(tmp / f"{kind}.safetensors", m, self.cfg, kind, data_fingerprint=self.fingerprint,
                            extra={"step": step})
        for name, opt in optimizers.items():
            save_optimizer(tmp / f"optim_{name}.safetensors", opt)
        state = {"step": step, "settings": asdict(self.settings), "elapsed": self.elapsed(),
                 "fingerprint": self.fingerprint, **(extra or {})}
        (tmp / "state.json").write_text(json.dumps(state, indent=1, sort_keys=True))
        if last.exists():
            old = self.dir / "last.old"
            os.replace(last, old)
            os.replace(tmp, last)
            for p in old.iterdir():
                p.unlink()
            old.rmdir()
        else:
            os.replace(tmp, last)

    def load_state(self, modules: dict[str, nn.Module],
                   optimizers: dict[str, torch.optim.Optimizer]) -> dict[str, Any] | None:
        last = self.dir / "last"
        if not (last / "state.json").is_file():
            return None
        state = json.loads((last / "state.json").read_text())
        if state.get("fingerprint") != self.fingerprint:
            raise DataError(f"{last}: saved with data {state.get('fingerprint')}, not {self.fingerprint}",
                            "resume with the same clip cache and pair pool, or start a new --out")
        for kind, m in modules.items():
            load_checkpoint(last / f"{kind}.safetensors", m, kind, self.cfg)
        for name, opt in optimizers.items():
            load_optimizer(last / f"optim_{name}.safetensors", opt)
        self.elapsed_before = float(state.get("elapsed", 0.0))
        self.truncate_log(int(state["step"]))
        return state

    def save_final(self, kind: str, module: nn.Module, metrics: dict[str, Any], extra: dict[str, Any]) -> Path:
        return save_checkpoint(self.dir / f"{kind}.safetensors", module, self.cfg, kind, metrics=metrics,
                               data_fingerprint=self.fingerprint,
                               extra={**extra, "settings": asdict(self.settings), "seconds": round(self.elapsed(), 1)})


def open_data(settings: TrainSettings):
    """(ClipCache, PairPool, fingerprint) of a run."""
    from morphostyle.model.train.data import PairPool, data_fingerprint
    from morphostyle.motion.data.dataset import ClipCache

    cache = ClipCache(settings.cache)
    pool = PairPool(settings.pairs)
    fp = data_fingerprint(cache, json.dumps(pool.meta.get("config", {}), sort_keys=True))
    return cache, pool, fp


def split_clips(cache, name: str, limit: int) -> list[dict]:
    clips = cache.split(name)
    if limit:
        by_ds: dict[str, list[dict]] = {}
        for c in clips:
            by_ds.setdefault(c["dataset"], []).append(c)
        clips = [c for v in by_ds.values() for c in v[:limit]]
    return clips
