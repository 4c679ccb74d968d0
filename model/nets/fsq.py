"""Finite Scalar Quantization (Mentzer et al., ICLR 2024), the backbone's bottleneck (paper Sec. 3.1).

Each of the ``d = len(levels)`` latent dimensions is bounded with a shifted ``tanh`` to
``(-(L-1)/2, (L-1)/2)`` (half-integer offset for even ``L``), rounded to the nearest integer with a
straight-through gradient, and rescaled to ``[-1, 1]``. The implicit codebook is the product grid,
``prod(levels)`` codes (1,000 for (8, 5, 5, 5)); a code's index is its mixed-radix number with
digit ``i`` in ``0..L_i - 1`` (dimension 0 least significant). No codebook parameters, no
commitment loss, no collapse. ``perplexity`` and ``code_usage`` measure how much of the grid a set
of indices covers.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


def round_ste(z: Tensor) -> Tensor:
    """Round with a straight-through (identity) gradient."""
    return z + (z.round() - z).detach()


class FSQ(nn.Module):
    """Quantise (..., d) latents onto the grid given by ``levels``; d = len(levels)."""

    def __init__(self, levels: tuple[int, ...] | list[int], eps: float = 1e-3) -> None:
        super().__init__()
        lv = torch.tensor(list(levels), dtype=torch.int64)
        self.levels_tuple = tuple(int(x) for x in levels)
        self.eps = float(eps)
        basis = torch.cumprod(torch.cat([torch.ones(1, dtype=torch.int64), lv[:-1]]), dim=0)
        # Non-persistent: derived from the config, never stored in checkpoints.
        self.register_buffer("levels", lv, persistent=False)  # (d,)
        self.register_buffer("basis", basis, persistent=False)  # (d,)

    @property
    def dim(self) -> int:
        return len(self.levels_tuple)

    @property
    def codebook_size(self) -> int:
        n = 1
        for x in self.levels_tuple:
            n *= x
        return n

    def bound(self, z: Tensor) -> Tensor:
        """(..., d) -> (..., d) in (-(L-1)/2 - offset, (L-1)/2 - offset), so rounding gives L values."""
        lv = self.levels.to(z.dtype)
        half_l = (lv - 1) * (1 + self.eps) / 2
        offset = torch.where(self.levels % 2 == 0, 0.5, 0.0).to(z.dtype)
        shift = torch.atanh(offset / half_l)
        return torch.tanh(z + shift) * half_l - offset

    def quantize(self, z: Tensor) -> Tensor:
        """(..., d) latents -> (..., d) codes on the grid, each coordinate in [-1, 1]."""
        half_width = (self.levels // 2).to(z.dtype)
        return round_ste(self.bound(z)) / half_width

    def codes_to_indices(self, codes: Tensor) -> Tensor:
        """(..., d) grid codes -> (...,) int64 indices in [0, codebook_size)."""
        half_width = (self.levels // 2).to(codes.dtype)
        digits = (codes * half_width + half_width).round().to(torch.int64)  # (..., d) in 0..L-1
        return (digits * self.basis).sum(dim=-1)

    def indices_to_codes(self, indices: Tensor) -> Tensor:
        """(...,) int64 indices -> (..., d) float32 grid codes."""
        digits = (indices.unsqueeze(-1) // self.basis) % self.levels  # (..., d)
        half_width = (self.levels // 2).to(torch.float32)
        return (digits.to(torch.float32) - half_width) / half_width

    def forward(self, z: Tensor) -> tuple[Tensor, Tensor]:
        """(..., d) -> quantised codes (..., d) with straight-through gradient, and indices (...,)."""
        codes = self.quantize(z.float()).to(z.dtype)
        return codes, self.codes_to_indices(codes.float())


def code_histogram(indices: Tensor, codebook_size: int) -> Tensor:
    """Counts (codebook_size,) of each code in ``indices`` (any shape)."""
    return torch.bincount(indices.reshape(-1).to(torch.int64), minlength=codebook_size)


def perplexity(indices: Tensor, codebook_size: int) -> float:
    """exp(entropy) of the empirical code distribution: 1 (one code) .. codebook_size (uniform)."""
    counts = code_histogram(indices, codebook_size).to(torch.float64)
    p = counts / counts.sum().clamp_min(1.0)
    nz = p[p > 0]
    return float(torch.exp(-(nz * nz.log()).sum()))


def code_usage(indices: Tensor, codebook_size: int) -> float:
    """Fraction of the codebook used at least once by ``indices``."""
    return float((code_histogram(indices, codebook_size) > 0).to(torch.float64).mean())
