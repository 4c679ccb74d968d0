"""Efficiency of a Stylizer: parameters per module, FLOPs per 196-frame chunk, inference latency.

Parameters come from ``params.table`` (trainable = the style branch; frozen = backbone, alignment
model and the classifiers, frozen in the style stage). FLOPs are *measured* with
``torch.utils.flop_counter.FlopCounterMode`` over one real forward pass: the style code of one
196-row reference with its caption (style encoder, the 22 masked passes of M for the routing, and
the fusion; computed once per reference and cached at run time), and one chunk's stylisation
(encoder E, MPSM, decoder D; what runs per chunk). The counter counts matrix products and
convolutions; it has no formula for the fused recurrent kernel (``aten.gru``), so the alignment
model's GRU is not in the count, which we say next to the number. Latency is wall time of
``model.stylize`` per chunk at batch 1 and batched, and of the whole ``Stylizer.stylize`` call on a
196-frame clip (features, window, decoder, exact bones, IK), as medians over repeats after a
warm-up, on the threads given; this is a benchmark on a shared machine (spread reported), not a test.
"""

from __future__ import annotations

import platform
import statistics
import time

import numpy as np
import torch


def machine() -> dict:
    """The CPU model, core count, torch version and threads (and the GPU if any)."""
    cpu = platform.processor() or ""
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import os

    info = {"cpu": cpu, "cores": os.cpu_count(), "torch": torch.__version__, "threads": torch.get_num_threads(),
            "python": platform.python_version()}
    if torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    return info


def flops_of(fn) -> int:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter, torch.no_grad():
        fn()
    return int(counter.get_total_flops())


def _timed(fn, repeats: int, warmup: int = 3) -> dict:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    q = np.percentile(times, [25, 50, 75])
    return {"median_ms": 1e3 * statistics.median(times), "p25_ms": 1e3 * q[0], "p75_ms": 1e3 * q[2],
            "repeats": repeats}


def efficiency(stylizer, content: np.ndarray, reference: np.ndarray, caption: str, repeats: int = 20,
               batch: int = 8) -> dict:
    """content, reference: raw features (>= 196, 263); returns params, FLOPs and latency numbers."""
    from morphostyle.model.eval.params import table
    from morphostyle.model.nets.text_encoder import encode_texts

    st, m = stylizer, stylizer.model
    chunk = st.config.chunk
    x = st.normalize(content[:chunk])[None]  # (1, 196, 263)
    xs = st.normalize(reference[:chunk])[None]
    cap = encode_texts([caption]).to(st.device)
    beta = torch.as_tensor(st.body("tall").beta[None].astype(np.float32), device=st.device)
    drop = torch.zeros(1, dtype=torch.bool, device=st.device)
    with torch.no_grad():
        s = m.encode_style(xs, cap, drop=drop).s  # (1, S)
        c = m.encode_content(x)  # (1, 49, W)

    flops = {
        "style_code_per_reference": flops_of(lambda: m.encode_style(xs, cap, drop=drop)),
        "stylize_per_chunk": flops_of(lambda: m.stylize(x, s, beta, 0.5)),
        "reconstruct_per_chunk": flops_of(lambda: m.reconstruct(x, beta)),
        "mpsm_per_chunk": flops_of(lambda: m.style.inject(c, s, 0.5)),
    }
    xb, sb, bb = x.expand(batch, -1, -1).contiguous(), s.expand(batch, -1), beta.expand(batch, -1)

    def one():
        with torch.no_grad():
            m.stylize(x, s, beta, 0.5)

    def many():
        with torch.no_grad():
            m.stylize(xb, sb, bb, 0.5)

    def style():
        with torch.no_grad():
            m.encode_style(xs, cap, drop=drop)

    from morphostyle.motion import features as F

    pos = F.recover_all_frames(content[:chunk])  # (197, 22, 3) a real clip's joints
    st_ref = reference[:chunk]

    def end_to_end():
        st.stylize(pos, st_ref, "tall", 0.5)

    lat = {"stylize_batch1": _timed(one, repeats), f"stylize_batch{batch}": _timed(many, max(5, repeats // 2)),
           "style_code": _timed(style, max(5, repeats // 2)), "end_to_end_batch1": _timed(end_to_end, repeats)}
    lat[f"stylize_batch{batch}"]["per_chunk_ms"] = lat[f"stylize_batch{batch}"]["median_ms"] / batch
    seconds_of_motion = chunk / 20.0
    lat["real_time_factor_end_to_end"] = seconds_of_motion / (lat["end_to_end_batch1"]["median_ms"] / 1e3)
    rows = table(m.cfg)
    from morphostyle.model.config import PAPER

    paper_branch = next(t for n, t, _ in table(PAPER) if n == "style branch (total)")
    return {"machine": machine(), "device": str(st.device), "config": m.cfg.name, "batch": batch,
            "params": [{"module": n, "trainable": t, "frozen": f} for n, t, f in rows],
            "paper_config_style_branch": paper_branch,
            "flops": flops, "gflops": {k: v / 1e9 for k, v in flops.items()}, "latency": lat,
            "note": "FlopCounterMode has no formula for aten.gru: the alignment model's GRU is not counted"}
