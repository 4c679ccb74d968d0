"""Shared fixtures: where the real data lives, and a skip with a stated reason when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # the sentence encoder ships its weights; never reach a hub

REPO = Path(__file__).resolve().parents[1]


from morphostyle.paths import data_root  # noqa: E402  ($MORPHOSTYLE_DATA or ../shared/data beside the checkout)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    root = data_root()
    if not (root / "README.md").is_file():
        pytest.skip(f"real motion data not found at {root} (set MORPHOSTYLE_DATA to its folder)")
    return root


@pytest.fixture(scope="session")
def hml_sample(shared_data: Path) -> Path:
    sample = shared_data / "humanml3d-sample"
    if not (sample / "new_joint_vecs" / "012314.npy").is_file():
        pytest.skip(f"HumanML3D conformance sample missing under {sample}")
    return sample


@pytest.fixture(scope="module")
def st():
    """The untrained, seeded ``small`` Stylizer (one per test module; a module that needs the shipped model
    defines its own ``st``)."""
    import torch

    from morphostyle.model.infer.stylizer import Stylizer

    torch.set_num_threads(1)
    return Stylizer.untrained(seed=0)
