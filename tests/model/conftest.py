"""Fixtures of the model tests: a tiny real-data setup (clip cache and pair pool) for the training tests."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(scope="module")
def tiny_data(shared_data, tmp_path_factory):
    """A clip cache of 3 real clips per dataset and a one-body shape-pair pool (``<root>/clips``, ``<root>/pairs``)."""
    from morphostyle.model.train.data import PoolConfig, build_pair_pool
    from morphostyle.motion.data.dataset import build_cache

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("train")
    build_cache(shared_data, root / "clips", jobs=1, limit_per_dataset=3, progress=False)
    build_pair_pool(root / "clips", root / "pairs", PoolConfig(bodies=1), progress=False)
    return root
