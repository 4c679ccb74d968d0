"""Distributed training with torch.distributed on 2 CPU processes (gloo), launched as a user would:
``torchrun --standalone --nproc_per_node 2 -m morphostyle.cli train <stage> ...`` on the tiny real-data setup.

Every rank draws the same global batch of ``2 x batch`` rows and keeps rows ``rank::2``, so 2 processes
with batch B see exactly the rows of 1 process with batch 2B; DDP averages the gradients, and the
backbone's loss is a mean over rows (no dropout, every row valid in 32-row windows of these clips), so
the loss curves agree up to float reduction order (tolerance below). The 2-process backbone run is
stopped after 3 of 6 steps and resumed by a second launch; the aux and style stages run on 2 processes
too, and their checkpoints load (``load_module``, ``Stylizer.load``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from train_tiny import TINY, losses, settings, tiny_overrides

LOSS_RTOL = 1e-4  # 1 vs 2 processes, per logged step (measured: <= 2e-6 on this setup)
WEIGHT_ATOL = 5e-4  # max |weight difference| after 6 steps (measured: 6e-5, one of 97,625 values above 1e-5)


def torchrun(stage: str, s, *extra: str, nproc: int = 2) -> None:
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={nproc}",
           "-m", "morphostyle.cli", "train", stage, "--config", "small", "--out", s.out, "--steps", str(s.steps),
           "--batch", str(s.batch), "--window", str(s.window), "--lr", str(s.lr), "--warmup", str(s.warmup),
           "--val-every", str(s.val_every), "--save-every", str(s.save_every), "--log-every", "1",
           "--cache", s.cache, "--pairs", s.pairs, "--threads", "1", "--no-progress", *extra]
    for item in tiny_overrides():
        cmd += ["--set", item]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, f"torchrun {stage} failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-12000:]}"


def log(run_dir) -> list[dict]:
    return [json.loads(ln) for ln in (run_dir / "log.jsonl").read_text().splitlines() if ln.strip()]


@pytest.fixture(scope="module")
def backbone_runs(tiny_data):
    """(1 process, batch 8, 6 steps) and (2 processes, batch 4 each, stopped after 3 steps, resumed)."""
    from morphostyle.model.train.backbone import train_backbone

    one = settings(tiny_data, "backbone", "bb1", steps=6, batch=8)
    train_backbone(one, model_config=TINY)
    two = settings(tiny_data, "backbone", "bb2", steps=6, batch=4)
    torchrun("backbone", two, "--stop-after", "3")
    assert not (two.run_dir / "backbone.safetensors").exists() and (two.run_dir / "last" / "state.json").is_file()
    torchrun("backbone", two, "--resume")
    return one.run_dir, two.run_dir


def test_two_processes_reach_the_loss_of_one_with_the_doubled_batch(backbone_runs):
    from morphostyle.model.checkpoint import load_module

    one, two = backbone_runs
    l1, l2 = np.array(losses(one)), np.array(losses(two))
    print("\nstep  loss 1 proc x batch 8   loss 2 procs x batch 4   rel. diff")
    for i, (a, b) in enumerate(zip(l1, l2, strict=True)):
        print(f"{i + 1:4d}  {a:.7f}              {b:.7f}               {abs(a - b) / a:.1e}")
    assert len(l1) == len(l2) == 6
    assert np.allclose(l1, l2, rtol=LOSS_RTOL, atol=0), (l1, l2)
    assert [e.get("world_size") for e in log(two) if e.get("event") == "start"] == [2, 2]  # first launch, resume
    m1, _ = load_module(one / "backbone.safetensors", "backbone")
    m2, ck = load_module(two / "backbone.safetensors", "backbone")
    assert ck.config.name == "tiny" and ck.data_fingerprint and "mpjpe_root_mm" in ck.metrics["val"]
    # Adam turns a float-order difference of a near-zero gradient into up to one lr-sized step: bound the weights
    # by a fraction of one step (lr 3e-3)
    dw = max(float((a - b).abs().max()) for a, b in zip(m1.state_dict().values(), m2.state_dict().values(),
                                                            strict=True))
    print(f"max |w(1 proc) - w(2 procs)| after 6 steps: {dw:.1e}")
    assert dw < WEIGHT_ATOL


@pytest.fixture(scope="module")
def aux_two(tiny_data):
    s = settings(tiny_data, "aux", "aux2", steps=3, batch=4)
    torchrun("aux", s)
    return s.run_dir


def test_aux_stage_on_two_processes(aux_two):
    from morphostyle.model.checkpoint import load_module, read_checkpoint

    for kind in ("alignment", "style_classifier_a", "style_classifier_b", "content_classifier"):
        ls = losses(aux_two / kind)
        assert len(ls) == 3 and np.isfinite(ls).all(), kind
        load_module(aux_two / f"{kind}.safetensors", kind)
        assert read_checkpoint(aux_two / f"{kind}.safetensors").extra["world_size"] == 2


def test_style_stage_on_two_processes_resumes_and_loads_in_the_stylizer(tiny_data, backbone_runs, aux_two):
    from morphostyle.model.infer.stylizer import Stylizer

    weights = tiny_data / "weights2"
    weights.mkdir(exist_ok=True)
    (weights / "backbone.safetensors").write_bytes((backbone_runs[1] / "backbone.safetensors").read_bytes())
    for kind in ("alignment", "style_classifier_a", "style_classifier_b", "content_classifier"):
        (weights / f"{kind}.safetensors").write_bytes((aux_two / f"{kind}.safetensors").read_bytes())
    s = replace(settings(tiny_data, "style", "style2", steps=4, batch=4, lr=2e-3), weights=str(weights))
    torchrun("style", s, "--weights", str(weights), "--stop-after", "2")
    torchrun("style", s, "--weights", str(weights), "--resume")
    ls = losses(s.run_dir, "total")
    assert len(ls) == 4 and np.isfinite(ls).all()
    st = Stylizer.load(s.run_dir, base=weights)
    assert "active" in st.style_presets
