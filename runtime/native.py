"""Bounds on the native caches of a serving process: oneDNN's primitive cache.

torch runs its CPU convolutions through oneDNN, which keeps one compiled primitive (with its
scratch and reordered weights) per distinct input shape, up to ``ONEDNN_PRIMITIVE_CACHE_CAPACITY``
primitives (oneDNN's default: 1,024). A forward of the shipped model creates 13-36 primitives per
batch size, and the worker batches 1 to ``max_batch`` windows, so a serving process's memory grew
for minutes as rarer batch sizes came. Measured with ``scripts/rss_batch_shapes.py`` (1,200 forwards,
batch sizes drawn from 1-48, ``--no-buckets``): RSS 304 -> 727 MiB at the default capacity, rising until
about 600 forwards; 301 -> 417 MiB flat with the cache off (every primitive recompiled each time).

Two bounds together: ``Stylizer.stylize_windows`` pads every forward to one of few batch shapes
(``batch_bucket``: 11 up to a batch of 32), and ``bound_native_caches`` sets a capacity of 512, above
what those shapes need, so nothing is recompiled once each shape was seen and the memory the cache holds
is bounded: measured so, RSS over batch sizes 1-32 stays level at 341-368 MiB. It must run before the
process's first convolution (oneDNN reads the variable when it creates its cache), so the runtime's
commands call it first, and so does the offload process.
"""

from __future__ import annotations

import os

PRIMITIVE_CACHE = 512  # oneDNN primitives kept per process (11 batch shapes x <= 36); oneDNN's default is 1,024
ENV = "ONEDNN_PRIMITIVE_CACHE_CAPACITY"


def bound_native_caches() -> None:
    """Bound oneDNN's primitive cache (``PRIMITIVE_CACHE``) unless ``$ONEDNN_PRIMITIVE_CACHE_CAPACITY`` is set."""
    os.environ.setdefault(ENV, str(PRIMITIVE_CACHE))
