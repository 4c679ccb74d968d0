"""The offline sentence encoder wrapper: (N, 384) float32 unit vectors, cached, offline."""

from __future__ import annotations

import torch

# The encoder package is a hard dependency (pyproject): a missing install must fail, not skip.
from morphostyle.model.nets.text_encoder import SentenceEncoder


def test_encode_shapes_cache_and_meaning():
    torch.set_num_threads(1)
    enc = SentenceEncoder()
    e = enc.encode(["a person walks proudly", "someone kicks with the right leg", "a person walks proudly"])
    assert e.shape == (3, 384) and e.dtype == torch.float32
    assert torch.allclose(e.norm(dim=-1), torch.ones(3), atol=1e-4)
    assert torch.equal(e[0], e[2])
    again = enc.encode("a person walks proudly")
    assert torch.equal(again[0], e[0])
    near = enc.encode("a man walks with pride")[0]
    assert float(near @ e[0]) > float(near @ e[1])  # a real sentence encoder, not a hash
