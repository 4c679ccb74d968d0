"""What a live view keeps per frame, shared between its threads (each class is thread-safe).

:class:`Timeline`: the style, body and alpha in force from an output frame on (set from acks'
``effective_frame``), for the labels and the overlay. :class:`InputLog`: the source poses a stream
controller sent, by source frame, with their send times, so that the viewer can draw the input an
output frame answers and measure the end-to-end latency.
"""

from __future__ import annotations

import threading

import numpy as np


class Timeline:
    """Style, body and alpha in force from an output frame on; thread-safe."""

    def __init__(self, style: str = "?", body: str = "?", alpha: float | None = None) -> None:
        self._lock = threading.Lock()
        self._changes: list[tuple[int, dict[str, object]]] = [(0, {"style": style, "body": body, "alpha": alpha})]

    def set(self, frame: int, **fields: object) -> None:
        with self._lock:
            self._changes.append((int(frame), fields))
            self._changes.sort(key=lambda c: c[0])

    def at(self, frame: int) -> dict[str, object]:
        out: dict[str, object] = {}
        with self._lock:
            for f, fields in self._changes:
                if f <= frame:
                    out.update(fields)
        return out


class InputLog:
    """Source poses the controller sent, by source frame, with their send times (bounded; thread-safe)."""

    def __init__(self, keep: int = 4096) -> None:
        self._lock = threading.Lock()
        self._poses: dict[int, tuple[np.ndarray, float]] = {}
        self._keep = keep

    def add(self, first: int, poses: np.ndarray, t: float) -> None:
        with self._lock:
            for i, p in enumerate(poses):
                self._poses[first + i] = (p, t)
            for k in [k for k in self._poses if k < first + len(poses) - self._keep]:
                del self._poses[k]

    def get(self, frame: int) -> tuple[np.ndarray, float] | None:
        with self._lock:
            return self._poses.get(int(frame))
