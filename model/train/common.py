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

Distributed training (``Dist``, ``init_distributed``): launched by ``torchrun`` (RANK, WORLD_SIZE and
LOCAL_RANK in the environment, world size > 1) a stage joins a process group (gloo on CPU, nccl on
CUDA, one GPU per local rank). ``--batch`` is then the per-process batch: every rank draws the same
global batch of ``batch x world`` rows from the step's generator and keeps rows ``rank::world``
(``Dist.rows``), so the union over ranks is exactly the batch one process with ``batch x world`` draws;
the trainable modules are DDP-wrapped (``Dist.wrap``), so the averaged gradient is that global batch's.
The torch RNG (dropout, style dropout) of rank r > 0 is seeded with the rank in its key. Only rank 0
logs (the mean over ranks of the logged scalars), shows progress, validates and writes checkpoints,
between barriers; ``--resume`` makes every rank read rank 0's ``last/`` (the run folder must be visible
to every rank: a shared filesystem across nodes). One process (or world size 1) is unchanged, bit for bit.
"""

from __future__ import annotations

import gc
import json
import os
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, fields, is_dataclass, replace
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
    exclude_dataset: str = ""  # leave-dataset-out: the stage sees no clip of this dataset (e.g. "bandai-1")
    init: str = ""  # backbone stage: start from this checkpoint's weights (warm restart: new optimiser, schedule)
    kinds: str = ""  # aux stage: comma-separated models to train (default all four), e.g. "style_classifier_b"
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


def seed_step(seed: int, step: int, stream: int = 0, rank: int = 0) -> torch.Generator:
    """Seed the global torch RNG for one step and return a CPU generator of the same step (and rank)."""
    value = (seed * 1_000_003 + stream * 7_919 + step + rank * 104_729_000_003) % (2**63)
    torch.manual_seed(value)
    g = torch.Generator()
    g.manual_seed(value)
    return g


# ------------------------------------------------------------------------------ distributed

class StepModule(nn.Module):
    """The trainable module with a loss function as its forward, so that DDP can wrap any step."""

    def __init__(self, module: nn.Module, fn: Callable[..., Any]) -> None:
        super().__init__()
        self.module = module
        self.fn = fn

    def forward(self, *args: Any, **kwargs: Any) -> Any:
        return self.fn(*args, **kwargs)


@dataclass(frozen=True)
class Dist:
    """This process's place in a training run: rank, world size and local rank (one process: 0, 1, 0)."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.world > 1

    def barrier(self) -> None:
        if self.active:
            torch.distributed.barrier()

    @contextmanager
    def main_first(self) -> Iterator[None]:
        """Rank 0 runs the block first (e.g. filling a cache), the other ranks after it."""
        if not self.main:
            self.barrier()
        yield
        if self.main:
            self.barrier()

    def rows(self, batch: Any) -> Any:
        """This rank's rows ``rank::world`` of a global batch (a dataclass or dict of arrays); unchanged alone."""
        if not self.active:
            return batch
        sl = slice(self.rank, None, self.world)
        if isinstance(batch, dict):
            return {k: v[sl] for k, v in batch.items()}
        if is_dataclass(batch):
            return replace(batch, **{f.name: getattr(batch, f.name)[sl] for f in fields(batch)})
        raise TypeError(f"cannot split a {type(batch).__name__} batch")

    def wrap(self, module: nn.Module, fn: Callable[..., Any], device: torch.device) -> Callable[..., Any]:
        """``fn`` (a loss computed with ``module``'s parameters) behind DDP; ``fn`` itself alone."""
        if not self.active:
            return fn
        from torch.nn.parallel import DistributedDataParallel

        ids = [device.index] if device.type == "cuda" else None
        return DistributedDataParallel(StepModule(module, fn), device_ids=ids, broadcast_buffers=False,
                                       find_unused_parameters=True)

    def mean(self, record: dict[str, Any]) -> dict[str, Any]:
        """The record with its float values averaged over the ranks (a collective: every rank calls it)."""
        if not self.active:
            return record
        keys = [k for k, v in record.items() if isinstance(v, float)]
        t = torch.tensor([record[k] for k in keys], dtype=torch.float64)  # (K,)
        if torch.distributed.get_backend() == "nccl":
            t = t.cuda()
        torch.distributed.all_reduce(t)
        return {**record, **{k: float(v) / self.world for k, v in zip(keys, t.cpu().tolist(), strict=True)}}


def init_distributed(device_name: str) -> tuple[Dist, torch.device]:
    """(Dist, device) of this process; joins the process group when torchrun started several processes."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1 or "RANK" not in os.environ:
        return Dist(), resolve_device(device_name)
    rank, local = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
    device = resolve_device(device_name)
    if device.type == "cuda":
        if local >= torch.cuda.device_count():
            raise ConfigError(f"local rank {local} but only {torch.cuda.device_count()} CUDA devices",
                              "start at most one process per GPU (torchrun --nproc_per_node <= GPUs)")
        device = torch.device("cuda", local)
        torch.cuda.set_device(device)
    if not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return Dist(rank, world, local), device


def close_distributed() -> bool:
    """Leave the process group (after a stage, when one was joined), once every rank got there.

    Garbage is collected first, so DDP wrappers left in reference cycles (and the gloo process group they
    hold) are freed while the interpreter is fully alive, not during its shutdown. True when a group was
    left: the caller should then end the process with ``exit_distributed_child``.
    """
    if not (torch.distributed.is_available() and torch.distributed.is_initialized()):
        return False
    gc.collect()
    torch.distributed.barrier()
    torch.distributed.destroy_process_group()
    gc.collect()
    return True


def exit_distributed_child(code: int = 0) -> None:
    """End a torchrun child at once, after flushing its output: no interpreter teardown.

    A rank that returned normally was seen aborting in that teardown (SIGABRT, "terminate called without an
    active exception", once in a CI run, torch 2.13 gloo on CPU), which torchrun reports as a failed
    run although every step and checkpoint was written. Everything the stage writes is closed by then
    (checkpoints and log lines are written and closed one by one).
    """
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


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

    def __init__(self, settings: TrainSettings, cfg: ModelConfig, fingerprint: str, dist: Dist = Dist()) -> None:
        self.settings = settings
        self.dist = dist
        self.cfg = cfg
        self.fingerprint = fingerprint
        self.dir = settings.run_dir
        self.dir.mkdir(parents=True, exist_ok=True)
        self.log_path = self.dir / "log.jsonl"
        self.t0 = time.perf_counter()
        self.elapsed_before = 0.0

    @property
    def main(self) -> bool:
        return self.dist.main

    def log(self, record: dict[str, Any]) -> None:
        if not self.main:
            return
        record = {"time": round(self.elapsed(), 2), **record}
        with self.log_path.open("a") as f:
            f.write(json.dumps(record, sort_keys=True) + "\n")

    def elapsed(self) -> float:
        return self.elapsed_before + time.perf_counter() - self.t0

    def truncate_log(self, step: int) -> None:
        """Drop log lines written after the resume state's step (they will be written again)."""
        if not self.main or not self.log_path.exists():
            return
        keep = [ln for ln in self.log_path.read_text().splitlines() if ln.strip()
                and json.loads(ln).get("step", 0) <= step]
        self.log_path.write_text("".join(k + "\n" for k in keep))

    def save_state(self, step: int, modules: dict[str, nn.Module], optimizers: dict[str, torch.optim.Optimizer],
                   extra: dict[str, Any] | None = None) -> None:
        """Rank 0 writes ``last/`` (between barriers when distributed)."""
        self.dist.barrier()
        if self.main:
            self.write_state(step, modules, optimizers, extra)
        self.dist.barrier()

    def write_state(self, step: int, modules: dict[str, nn.Module], optimizers: dict[str, torch.optim.Optimizer],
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
        """Rank 0 writes ``<kind>.safetensors`` (between barriers when distributed); returns its path."""
        path = self.dir / f"{kind}.safetensors"
        self.dist.barrier()
        if self.main:
            extra = {**extra, "settings": asdict(self.settings), "seconds": round(self.elapsed(), 1)}
            if self.dist.active:
                extra["world_size"] = self.dist.world
            save_checkpoint(path, module, self.cfg, kind, metrics=metrics, data_fingerprint=self.fingerprint,
                            extra=extra)
        self.dist.barrier()
        return path


def open_data(settings: TrainSettings):
    """(ClipCache, PairPool, fingerprint) of a run."""
    from morphostyle.model.train.data import PairPool, data_fingerprint
    from morphostyle.motion.data.dataset import ClipCache

    cache = ClipCache(settings.cache)
    pool = PairPool(settings.pairs)
    fp = data_fingerprint(cache, json.dumps(pool.meta.get("config", {}), sort_keys=True))
    return cache, pool, fp


def split_clips(cache, name: str, limit: int, exclude_dataset: str = "") -> list[dict]:
    """The clips of split ``name`` (at most ``limit`` per dataset when given), without ``exclude_dataset``'s."""
    if exclude_dataset and exclude_dataset not in {c["dataset"] for c in cache.clips}:
        known = ", ".join(sorted({c["dataset"] for c in cache.clips}))
        raise DataError(f"--exclude-dataset {exclude_dataset!r}: no such dataset in the cache", f"one of: {known}")
    clips = [c for c in cache.split(name) if c["dataset"] != exclude_dataset]
    if limit:
        by_ds: dict[str, list[dict]] = {}
        for c in clips:
            by_ds.setdefault(c["dataset"], []).append(c)
        clips = [c for v in by_ds.values() for c in v[:limit]]
    return clips
