"""Offline and live are one pipeline: a real Bandai walk streamed through a real worker (loopback
tcp, chunk mode) equals ``Stylizer.stylize`` of the same clip with the shipped model, same style,
body and alpha, up to float rounding and the floor.

The stream carries the clip's features (``Stylizer.features_of`` of the whole clip, as offline
uses them): a stream of positions would have its features extracted window by window, which is
not the same thing near window edges (see ``model/infer/windows.py``). The floor is the one
documented difference: a stream fixes it by its first block (it cannot see the rest), the offline
clip by its lowest joint over all frames, so the two differ by one vertical offset, removed here.
Foot locking runs in both (it is frame-causal: the same frames whatever the blocks). A features
stream has no performer root to follow, so the offline side runs with ``root="model"`` too.

Tolerance 1e-5 m on positions and 1e-5 on quaternion components. Everything after the model
(window plan, cross-fade, root recovery, bones, rest fit, IK, FK) is the same code in float64;
the frames travel as float32 (6e-8 relative: the differences measured on CPU are about 1e-7).
The rest of the margin is for the model's float32 reductions, whose order may change with the
batch a window runs in (offline both windows in one forward pass, the worker each as it becomes
ready; ``stylize_windows`` pads every window to one width so that the batch does not change the
maths), and which the root integrates over the clip's 320 rows.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from morphostyle.protocol.client import Client
from morphostyle.runtime.config import WorkerConfig
from morphostyle.runtime.export import collect
from morphostyle.runtime.log import JsonLog
from morphostyle.runtime.worker import Worker

WALK = "bandai-namco/dataset-1/data.zip::data/dataset-1_walk_not-confident_001.bvh"  # 321 frames at 20 fps
TOL = 1e-5


@pytest.fixture(scope="module")
def st():
    from morphostyle.model.infer.stylizer import Stylizer, StylizerConfig
    from morphostyle.model.infer.windows import FinishConfig

    torch.set_num_threads(1)
    # (a features stream is not padded: the offline side leaves its clip unpadded too, still_pad=0)
    return Stylizer.load(config=StylizerConfig(device="cpu", finish=FinishConfig(root="model", still_pad=0)))


@pytest.fixture(scope="module")
def walk(shared_data):
    from morphostyle.motion.convert import load_canonical

    return load_canonical(f"{shared_data}/{WALK}").positions  # (T, 22, 3)


def _stream(st, feats: np.ndarray, style: str, body: str, alpha: float, window: int) -> tuple[dict, int]:
    w = Worker(st, WorkerConfig(bind="tcp://127.0.0.1:0", pub=None), log=JsonLog.null()).run_in_thread()
    try:
        c = Client(w.endpoint)
        try:
            c.open_stream("s", fps=20.0, style=style, target=body, alpha=alpha, mode="chunk")
            for i in range(0, len(feats), window):
                c.send_window("s", features=feats[i : i + window])
            c.close_stream("s")
            frames = list(c.frames("s", timeout=60))
        finally:
            c.close()
    finally:
        w.stop()
        w.join()
    return collect(frames), len(frames)


@pytest.mark.parametrize(("style", "body", "alpha"), [("proud", "tall", 0.7), ("elderly", "child", 1.5)])
def test_a_chunk_mode_stream_equals_the_offline_stylizer(st, walk, style, body, alpha):
    feats = st.features_of(walk)  # (T - 1, 263) float32, what the offline path stylises
    assert len(st.windows(len(feats))) >= 2  # more than one window: the cross-fade is exercised
    off = st.stylize(walk, style, body, alpha)
    live, blocks = _stream(st, feats, style, body, alpha, window=25)
    assert blocks >= 2 and np.array_equal(live["frame_index"], np.arange(len(walk)))

    floor = float(live["positions"][..., 1].min())  # the stream's floor offset relative to the clip's
    lift = np.array([0.0, floor, 0.0])
    pos = live["positions"].astype(np.float64) - lift  # (T, 22, 3)
    print(f"max |live - offline|: positions {np.abs(pos - off.joints).max():.2e} m, rotations "
          f"{np.abs(live['rotations'] - off.rotations).max():.2e}; floor offset {floor:+.4f} m")
    assert np.abs(pos - off.joints).max() < TOL
    assert np.abs(live["root"].astype(np.float64) - lift - off.joints[:, 0]).max() < TOL
    assert np.abs(live["rotations"].astype(np.float64) - off.rotations).max() < TOL
    # the comparison is not trivial: another alpha moves the motion by far more than the tolerance
    other = st.stylize(walk, style, body, 0.0)
    assert np.abs(other.joints - off.joints).max() > 100 * TOL
