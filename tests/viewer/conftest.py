"""Fixtures of the viewer tests: a real worker (untrained model) on loopback, shared by a test module."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def worker():
    import torch

    from morphostyle.model.infer.stylizer import Stylizer
    from morphostyle.runtime.config import WorkerConfig
    from morphostyle.runtime.log import JsonLog
    from morphostyle.runtime.worker import Worker

    torch.set_num_threads(1)
    w = Worker(Stylizer.untrained(), WorkerConfig(bind="tcp://127.0.0.1:0", pub="tcp://127.0.0.1:0"),
               log=JsonLog.null()).run_in_thread()
    yield w
    w.stop()
    w.join()
