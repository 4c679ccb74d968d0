"""The bounded least-recently-used map of inference: the one cache class of the Stylizer and the runtime.

One instance per kind of cached thing: the Stylizer's style codes (by reference, caption and
checkpoint) and bodies (by spec), and the worker's style-id table (the references a client may
name again by ``style_id``). ``get`` counts hits and misses, ``put`` evicts the least recently used
entries beyond ``size``.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Hashable
from typing import Generic, TypeVar

V = TypeVar("V")


class LRU(Generic[V]):
    """At most ``size`` entries; ``get`` and ``put`` make an entry the most recently used."""

    def __init__(self, size: int) -> None:
        self.size = int(size)
        self.hits = 0
        self.misses = 0
        self._items: OrderedDict[Hashable, V] = OrderedDict()

    def __len__(self) -> int:
        return len(self._items)

    def __contains__(self, key: Hashable) -> bool:
        return key in self._items

    def get(self, key: Hashable) -> V | None:
        """The value under ``key`` (now the most recent), or None (a miss)."""
        if key in self._items:
            self._items.move_to_end(key)
            self.hits += 1
            return self._items[key]
        self.misses += 1
        return None

    def put(self, key: Hashable, value: V) -> None:
        """Store ``value`` as the most recent entry; evict the oldest beyond ``size``."""
        self._items[key] = value
        self._items.move_to_end(key)
        self._evict()

    def resize(self, size: int) -> None:
        """A new bound (the oldest entries beyond it go now)."""
        self.size = int(size)
        self._evict()

    def _evict(self) -> None:
        while len(self._items) > self.size:
            self._items.popitem(last=False)
