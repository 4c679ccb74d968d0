"""What a client keeps so that its streams survive a worker restart: ``ResumeBook``.

For every open stream the book holds how it was opened, the windows sent whose frames have not all
come back, the next output frame the user expects and the offsets of the current incarnation of
the stream. When the worker comes back (a new process on the same endpoint knows nothing of the
client), the client says ``hello`` again, re-opens each stream with the same parameters and sends
the windows again from the first source frame not yet answered, renumbered from 0 as a new stream
needs; ``remap`` turns the new incarnation's frame numbers back into the original ones and drops
any frame the user already has, so frames are neither lost nor repeated. The motion after the
restart is stylised without the context before it (a new stream starts cold).
"""

from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from morphostyle.protocol import messages as m

ARRAYS = ("positions", "rotations", "root", "features")


@dataclass
class Resumable:
    """One stream as the client sees it."""

    open_kw: dict[str, Any]  # the keywords of open_stream
    windows: deque[m.Window] = field(default_factory=deque)  # sent, not all answered (original numbering)
    next_out: int = 0  # the next output frame index the user gets (original numbering)
    answered_src: int = -1  # the last source frame an output frame answered (original numbering)
    src_offset: int = 0  # original source frame of the current incarnation's frame 0
    out_offset: int = 0  # original output frame of the current incarnation's frame 0
    close: m.Close | None = None  # a close sent and not yet answered by closed


class ResumeBook:
    """Streams of one client, as far as resuming them needs (see the module docstring)."""

    def __init__(self, max_frames: int = 1 << 20) -> None:
        self.streams: dict[str, Resumable] = {}
        self.max_frames = max_frames  # source frames kept per stream at most (older ones are forgotten)

    def opened(self, stream: str, open_kw: dict[str, Any]) -> None:
        self.streams[stream] = Resumable(dict(open_kw))

    def sent(self, msg: m.Message) -> m.Message:
        """Note a window or close as sent (in the original numbering); returns the message as the current
        incarnation of its stream numbers it (a window's ``first_frame`` less the source offset)."""
        st = self.streams.get(msg.stream) if msg.stream is not None else None
        if st is None:
            return msg
        if isinstance(msg, m.Window):
            st.windows.append(msg)
            while sum(w.num_frames for w in st.windows) > self.max_frames and len(st.windows) > 1:
                st.windows.popleft()
            if st.src_offset:
                return dataclasses.replace(msg, first_frame=msg.first_frame - st.src_offset)
        elif isinstance(msg, m.Close):
            st.close = msg
        return msg

    def remap(self, msg: m.Message) -> m.Message | None:
        """The message as the user should see it: frames renumbered to the original numbering, frames the
        user already has dropped (None when nothing is left); a ``closed`` ends the stream's book."""
        st = self.streams.get(msg.stream) if msg.stream is not None else None
        if st is None:
            return msg
        if isinstance(msg, m.Closed):
            del self.streams[msg.stream]
            return msg
        if not isinstance(msg, m.Frames):
            return msg
        if st.src_offset or st.out_offset:
            msg = dataclasses.replace(msg, frame_index=msg.frame_index + st.out_offset,
                                      source_frame=msg.source_frame + st.src_offset)
        keep = msg.frame_index >= st.next_out  # (N,) frames the user does not have yet
        if not keep.all():
            if not keep.any():
                return None
            cut = int(np.argmax(keep))
            msg = dataclasses.replace(msg, **{k: getattr(msg, k)[cut:] for k in
                                              ("frame_index", "source_frame", "positions", "rotations", "root",
                                               "heading")})
        st.next_out = int(msg.frame_index[-1]) + 1
        st.answered_src = max(st.answered_src, int(msg.source_frame[-1]))
        while st.windows and st.windows[0].first_frame + st.windows[0].num_frames <= st.answered_src + 1:
            st.windows.popleft()
        return msg

    def plan(self, stream: str) -> tuple[dict[str, Any], list[m.Window], m.Close | None]:
        """How to bring ``stream`` back on a new worker: (open keywords, windows renumbered from 0,
        the close to send after them or None). Sets the new incarnation's offsets."""
        st = self.streams[stream]
        start = st.answered_src + 1  # the first source frame not answered
        if st.windows:
            start = max(start, st.windows[0].first_frame)
        st.src_offset, st.out_offset = start, st.next_out
        out: list[m.Window] = []
        for w in st.windows:
            end = w.first_frame + w.num_frames
            if end <= start:
                continue
            cut = max(start - w.first_frame, 0)
            arrays = {k: None if getattr(w, k) is None else getattr(w, k)[cut:] for k in ARRAYS}
            out.append(m.Window(stream=stream, first_frame=w.first_frame + cut - start, **arrays))
        close = None if st.close is None else m.Close(stream=stream, flush=st.close.flush)
        return st.open_kw, out, close
