"""FSQ: codebook size, index <-> code round trip, straight-through gradient, usage statistics."""

from __future__ import annotations

import torch

from morphostyle.model.nets.fsq import FSQ, code_usage, perplexity


def test_codebook_size_and_index_round_trip():
    fsq = FSQ((8, 5, 5, 5))
    assert fsq.codebook_size == 1000 and fsq.dim == 4
    idx = torch.arange(1000)
    codes = fsq.indices_to_codes(idx)  # (1000, 4)
    assert codes.shape == (1000, 4) and codes.dtype == torch.float32
    assert torch.equal(fsq.codes_to_indices(codes), idx)
    assert len({tuple(c.tolist()) for c in codes}) == 1000
    assert codes.min() >= -1 and codes.max() <= 1
    # per dimension exactly L distinct values
    for d, level in enumerate((8, 5, 5, 5)):
        assert codes[:, d].unique().numel() == level


def test_quantize_lands_on_the_grid_and_passes_gradients():
    g = torch.Generator().manual_seed(0)
    fsq = FSQ((8, 5, 5, 5))
    z = torch.randn(64, 4, generator=g).requires_grad_(True)
    q, idx = fsq(z)
    assert idx.min() >= 0 and idx.max() < 1000
    assert torch.equal(fsq.indices_to_codes(idx), q.detach())
    q.sum().backward()
    assert z.grad is not None and (z.grad.abs() > 0).all()  # straight-through: d bound / dz > 0


def test_perplexity_and_usage():
    assert abs(perplexity(torch.arange(1000), 1000) - 1000) < 1e-6
    assert abs(perplexity(torch.zeros(50, dtype=torch.long), 1000) - 1.0) < 1e-9
    assert code_usage(torch.tensor([0, 1, 1, 999]), 1000) == 3 / 1000
