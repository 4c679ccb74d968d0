"""Bounds on the native caches of a serving process: oneDNN's primitive cache.

torch runs its CPU convolutions through oneDNN, which keeps one compiled primitive (with its
scratch and reordered weights) per distinct input shape, up to ``ONEDNN_PRIMITIVE_CACHE_CAPACITY``
primitives (oneDNN's default: 1,024). The worker batches 1 to ``max_batch`` windows per forward,
so every batch size is a new shape, and a serving process's memory grows for minutes until the
cache is full: that was the soak's RSS growth after warm-up. Measured (1,200 forwards of the shipped
model with batch sizes drawn from 1-48, one process each: ``scripts/rss_batch_shapes.py``):
RSS 304 -> 727 MiB at the default capacity, 301 -> 417 MiB with the cache off.

``bound_native_caches`` sets a smaller capacity unless the user set one: the primitives of the
batch sizes in use stay cached (LRU), and the memory they hold is bounded and reached during the
warm-up. It must run before the process's first convolution (oneDNN reads the variable when it
creates its cache), so the runtime's commands call it first, and so does the offload process.
"""

from __future__ import annotations

import os

PRIMITIVE_CACHE = 128  # oneDNN primitives kept per process (each about 0.3 MiB here); oneDNN's default is 1,024
ENV = "ONEDNN_PRIMITIVE_CACHE_CAPACITY"


def bound_native_caches() -> None:
    """Bound oneDNN's primitive cache (``PRIMITIVE_CACHE``) unless ``$ONEDNN_PRIMITIVE_CACHE_CAPACITY`` is set."""
    os.environ.setdefault(ENV, str(PRIMITIVE_CACHE))
