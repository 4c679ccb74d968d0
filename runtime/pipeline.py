"""One stream's motion path: canonical frames in, model windows planned, stylised frames out.

``StreamPipeline`` holds a stream's ring buffer of canonical 20 fps frames and plans its model
windows (``Job``s) the moment their last input frame arrives, with the parameters in force at that
moment, so that what a window computes depends only on the order of the stream's messages, never
on timing (replays are exact up to batch-size rounding). The worker runs the jobs of all streams
in batches and hands each result back with ``complete``, in order.

The window plan, the cross-fades and the finishing are ``model/infer/windows.py`` (shared with the
offline ``Stylizer``, which stylises a clip exactly as a chunk-mode stream of it):

* ``chunk`` mode: windows of exactly 196 feature rows (the paper's chunk) starting every
  ``196 - overlap`` rows; each job emits the rows up to the next window's start; the ``overlap``
  rows two windows share are cross-faded linearly in feature space. Latency: 196 frames.
* ``stream`` mode: a sliding window ending ``lookahead`` rows after the ``hop`` rows it emits (at
  most ``stream_window`` rows, 96 by default, or ``hop + lookahead`` if more; fewer at the start), run at
  its own width; the rows the previous window predicted as its lookahead are cross-faded into the new
  ones. Latency: ``hop + lookahead`` frames.

Features of a window are extracted from its canonical frames plus up to ``past_context`` frames
before it (HumanML3D's uniform skeleton and placement, as for a clip); a features stream's rows
are used as they come. Emitted rows are recovered block by block with one continuous root
trajectory, bones get the target body's exact lengths, the floor is fixed by the first block,
and local rotations come from IK on the target skeleton with branch directions fitted once per
stream; positions are FK of those rotations, so both always agree (``windows.Finisher``).

``set_style`` / ``set_body`` / ``set_alpha`` take effect from the next window not yet planned and
are cross-faded in feature space over ``crossfade`` rows: the windows in the fade run under both
the old and the new parameters in the same batch and are blended row by row (bone lengths too).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from morphostyle.canonical import CHUNK, STREAM_WINDOW
from morphostyle.model.infer import windows as W
from morphostyle.model.infer.stylizer import Body
from morphostyle.motion import features as F
from morphostyle.motion.resample import Resampler
from morphostyle.motion.skeleton import NUM_JOINTS
from morphostyle.protocol.errors import ErrorCode, ProtocolError
from morphostyle.protocol.messages import Window
from morphostyle.runtime.banks import StyleRef
from morphostyle.runtime.source import CANONICAL_FPS, SourceConverter

E = ErrorCode


@dataclass(frozen=True)
class Params:
    """What a window is stylised with."""

    style: StyleRef
    body_id: str
    body: Body
    alpha: float


@dataclass
class Fade:
    """A change in progress: ``old`` params fade into the new over rows [start, start + length)."""

    old: Params
    start: int
    length: int

    def weights(self, a: int, b: int) -> np.ndarray:
        """Weight of the new params for rows a..b-1: 0 before the fade, 1 after it, linear inside."""
        return W.fade_weights(self.start, self.length, a, b)


@dataclass
class Job:
    """One model window of one stream: rows [start, stop), of which [emit_from, emit_to) go out."""

    pipe: StreamPipeline
    index: int
    start: int
    stop: int
    emit_from: int
    emit_to: int
    params: Params
    fade: Fade | None
    final: bool
    ready_t: float  # clock time the last input it needs arrived
    feats: np.ndarray | None = None  # (W, 263) raw content features, filled by prepare()
    cancelled: bool = False
    weights: np.ndarray | None = field(default=None, repr=False)  # (W,) new-params weight, None: all new

    @property
    def span(self) -> W.Span:
        return W.Span(self.start, self.stop, self.emit_from, self.emit_to, self.final)

    @property
    def width(self) -> int:
        """Rows the forward pass pads this job's window to: its stream's window length (``stylize_windows``)."""
        return self.pipe.plan.chunk

    def runs(self) -> list[tuple[np.ndarray, Params]]:
        """The (features, params) forward-pass inputs of this job: one, or two during a fade."""
        if self.start == self.stop:  # only the stream's very last frame is left (see flush)
            return []
        assert self.feats is not None
        if self.weights is None:
            return [(self.feats, self.params)]
        return [(self.feats, self.fade.old), (self.feats, self.params)]  # type: ignore[union-attr]


@dataclass
class Block:
    """Output frames of one completed job."""

    frame_index: np.ndarray  # (N,) int64
    source_frame: np.ndarray  # (N,) int64
    positions: np.ndarray  # (N, 22, 3) float32
    rotations: np.ndarray  # (N, 22, 4) float32
    root: np.ndarray  # (N, 3) float32
    heading: np.ndarray  # (N,) float32
    final: bool
    ready_t: float


class StreamPipeline:
    """A stream's buffer, window plan and output recovery (see the module docstring)."""

    def __init__(self, stream: str, converter: SourceConverter, fps: float, params: Params, *,
                 mode: str = "chunk", hop: int | None = None, lookahead: int | None = None, overlap: int = 32,
                 past_context: int = 64, max_queue_frames: int = 4096, finish: W.FinishConfig | None = None,
                 stream_window: int = STREAM_WINDOW) -> None:
        self.stream = stream
        self.converter = converter
        self.fps = float(fps)
        self.mode = mode
        self.overlap = overlap if mode == "chunk" else 0
        self.plan = (W.WindowPlan.chunked(overlap, CHUNK) if mode == "chunk" else
                     W.WindowPlan.streaming(int(hop), int(lookahead),  # type: ignore[arg-type]
                                            max(int(stream_window), int(hop) + int(lookahead))))  # type: ignore[arg-type]
        self.hop = self.plan.hop  # rows emitted per job
        self.lookahead = self.plan.lookahead
        self.past_context = past_context
        self.max_queue_frames = max_queue_frames
        self.params = params
        self.fade: Fade | None = None
        self.resampler = Resampler(self.fps)
        self.input_kind: str | None = None  # "positions" or "features", fixed by the first window
        self.n_src = 0  # source frames received
        self.n_frames = 0  # canonical frames (or feature rows) received
        self._buf = np.zeros((0, NUM_JOINTS, 3))  # canonical frames [buf_start, n_frames) or rows (..., 263)
        self._buf_start = 0
        self._bones = np.zeros((0, NUM_JOINTS, 3))  # uniform_bones of frames [buf_start, buf_start + len): once each
        self.jobs_made = 0
        self.jobs_done = 0
        self.flushed = False
        self.out_next = 0  # next output frame index
        self.begun_next = 0  # next output frame of the blocks begun (complete_begin), ahead of out_next in a batch
        self.crossfade = W.TailCrossFade()  # rows the last job computed beyond what it emitted
        self.finisher = W.Finisher(finish)  # root, fitted rest, floor, foot locks, root tracking, block to block
        self.frame0: W.PerformerFrame | None = None  # the output world seen from the performer's
        # still frames around a positions stream (FinishConfig.still_pad, as the offline path pads a clip): ``lead``
        # copies of the first frame go into the buffer before it, and at ``flush`` as many of the last after it; their
        # output frames are finished (the model's window edges and the finishing's start fall on them) but not sent.
        # Frame indices inside the pipeline count the lead; blocks carry the stream's own (internal - lead).
        self.pad = self.finisher.cfg.still_pad
        self.lead = 0
        self.last_real: int | None = None  # internal index of the stream's last frame, once flushed with a pad

    # ------------------------------------------------------------------------------- input

    @property
    def latency_frames(self) -> int:
        return self.plan.latency_frames

    @property
    def rows(self) -> int:
        """Feature rows available (a positions stream's last frame has no row until the next one)."""
        return self.n_frames if self.input_kind == "features" else max(self.n_frames - 1, 0)

    @property
    def queue_depth(self) -> int:
        return max(self.n_frames - max(self.out_next, self.lead), 0)  # (the still lead is no frame of the client's)

    def check(self, window: Window) -> None:
        """Everything that can be wrong with a window, before anything changes."""
        if window.first_frame != self.n_src:
            raise ProtocolError(E.OUT_OF_ORDER, f"window first_frame {window.first_frame}, the next frame of "
                                                f"stream {self.stream!r} is {self.n_src}")
        kind = "features" if window.features is not None else "positions"
        if self.input_kind is not None and kind != self.input_kind:
            raise ProtocolError(E.INPUT_MISMATCH, f"this stream's windows carry {self.input_kind}, not {kind}")
        if kind == "features" and abs(self.fps - CANONICAL_FPS) > 1e-9:
            raise ProtocolError(E.INPUT_MISMATCH, "feature windows are at 20 fps; the stream was opened at "
                                                  f"{self.fps:g} fps")
        self.converter.check(window)
        if self.flushed:
            raise ProtocolError(E.UNKNOWN_STREAM, f"stream {self.stream!r} is closing")
        new = window.num_frames if kind == "features" else self.resampler.pending(window.num_frames)
        if self.queue_depth + new > self.max_queue_frames:
            raise ProtocolError(E.OVERLOADED, f"stream {self.stream!r} would buffer {self.queue_depth + new} "
                                              f"unanswered frames > {self.max_queue_frames}; slow down")

    def feed(self, window: Window, now: float) -> list[Job]:
        """Take a checked window; the jobs it completes."""
        kind = "features" if window.features is not None else "positions"
        self.input_kind = kind
        if kind == "features":
            new = np.asarray(window.features, np.float64)  # (F, 263)
            if self._buf.shape[1:] != new.shape[1:]:
                self._buf = np.zeros((0, F.FEATURE_DIM))
        else:
            new = self.resampler.push(self.converter.to_canonical(window))  # (K, 22, 3)
            if self.frame0 is None and len(new):
                self.frame0 = W.performer_frame(np.asarray(new[0], np.float64), self.params.body.skeleton,
                                                self.finisher.cfg.root_scale)
                if self.pad:  # the performer stood still before the first frame (not sent: ``lead``)
                    new = W.still_padded(new, self.pad, tail=False)
                    self.lead = self.pad
                    # windows that would emit padding only are not run: the first window run has the padding as
                    # its context (a stream-mode stream at hop 2 would otherwise run 5 windows at its start, all
                    # streams opened together in one burst, and every stream's first frames wait for it)
                    k0 = self.lead // self.hop
                    self.jobs_made = self.jobs_done = k0
                    self.out_next = self.begun_next = k0 * self.hop
                    if self.fade is not None and self.fade.start < self.lead:  # a change made before the first
                        self.fade = Fade(self.fade.old, self.lead, self.fade.length)  # frame fades from it
        self.n_src += window.num_frames
        if len(new):
            self._buf = np.concatenate([self._buf, new]) if len(self._buf) else np.array(new)
            self.n_frames += len(new)
        return self._plan(now)

    def _make(self, span: W.Span, now: float) -> Job:
        fade = self.fade
        start, stop, emit_to = span.start, span.stop, span.emit_to
        job = Job(self, self.jobs_made, start, stop, span.emit_from, emit_to, self.params, fade, span.final, now)
        if fade is not None:
            w = fade.weights(start, stop)
            if w.size and w.min() < 1.0:  # an empty job (the last frame alone) runs nothing
                job.weights = w
            if fade.start + fade.length <= emit_to:
                self.fade = None
        self.jobs_made += 1
        return job

    def _plan(self, now: float, last: int | None = None) -> list[Job]:
        """The full windows the rows allow; with ``last`` (a frame index), up to the one that emits that frame,
        which is then ``final``."""
        jobs = []
        while True:
            span = self.plan.span(self.jobs_made)
            if self.rows < span.stop:
                return jobs
            if last is not None and span.emit_to > last:
                jobs.append(self._make(W.Span(span.start, span.stop, span.emit_from, span.emit_to, True), now))
                return jobs
            jobs.append(self._make(span, now))

    def flush(self, now: float) -> list[Job]:
        """The last job (rows cut to what arrived, window aligned to the end, ``final``); none if no
        row is left to send."""
        if self.flushed:  # flushed already: its last job is out
            return []
        self.flushed = True
        if self.lead and self.last_real is None and len(self._buf):
            return self._flush_padded(now)
        span = self.plan.final_span(self.jobs_made, self.rows)
        if span.empty:  # every row went out; only the last frame (the one no row describes) is left
            return [self._make(span, now)] if self.finisher.last is not None and self.rows > 0 else []
        return [self._make(span, now)]

    def _flush_padded(self, now: float) -> list[Job]:
        """``flush`` of a padded stream: the last frame held for ``pad`` more frames, then the windows up to the
        one that emits the stream's last frame, which is ``final`` (those after it would emit padding only)."""
        self.last_real = self.n_frames - 1
        self._buf = W.still_padded(self._buf, self.pad, head=False)
        self.n_frames += self.pad
        jobs = self._plan(now, last=self.last_real)
        if not jobs or not jobs[-1].final:  # no full window reaches the last frame: one aligned to the end does
            jobs.append(self._make(self.plan.final_span(self.jobs_made, self.rows), now))
        return jobs

    # ------------------------------------------------------------------------------ changes

    def change(self, *, style: StyleRef | None = None, body: tuple[str, Body] | None = None,
               alpha: float | None = None, crossfade: int = 32) -> int:
        """New parameters from the next job not yet planned; the first output frame they reach."""
        new = self.params
        if style is not None:
            new = replace(new, style=style)
        if body is not None:
            new = replace(new, body_id=body[0], body=body[1])
        if alpha is not None:
            new = replace(new, alpha=float(alpha))
        effective = self.plan.span(self.jobs_made).emit_from
        if crossfade > 0:  # (a fade that would begin on the still lead begins at the stream's first frame)
            self.fade = Fade(self.params, max(effective, self.lead), int(crossfade))
        self.params = new
        return max(effective - self.lead, 0)  # the stream's own frame index

    # ------------------------------------------------------------------------------- output

    def prepare(self, job: Job) -> None:
        """Extract the job's content features (W, 263) from the buffer."""
        if job.start == job.stop:
            return
        if self.input_kind == "features":
            job.feats = self._buf[job.start - self._buf_start : job.stop - self._buf_start].astype(np.float32)
            return
        c = min(job.start, self.past_context)
        a, b = job.start - c - self._buf_start, job.stop + 1 - self._buf_start
        pos = self._buf[a:b]  # (c + W + 1, 22, 3)
        assert a >= 0 and len(pos) == b - a, "buffer trimmed too early"
        with np.errstate(all="ignore"):
            if len(self._bones) < b:  # each frame's uniform bones once, however many windows read it
                self._bones = np.concatenate([self._bones, F.uniform_bones(self._buf[len(self._bones) : b])])
            feats = F.extract_features(pos, first_row=c, bones=self._bones[a:b])  # (W, 263) = rows c.. of pos's
        if not np.isfinite(feats).all() or np.abs(feats).max() > 1e4:
            raise ProtocolError(E.INPUT_MISMATCH, f"stream {self.stream!r}: the source motion gives no valid "
                                                  "features (check units, scale and the rig)")
        job.feats = feats.astype(np.float32)

    def complete(self, job: Job, outs: list[np.ndarray]) -> Block | None:
        """A job's forward-pass outputs (one per ``runs()``) -> the frames it emits."""
        pending = self.complete_begin(job, outs)
        return None if pending is None else self.complete_end(job, W.finish_blocks([pending])[0])

    def complete_begin(self, job: Job, outs: list[np.ndarray]) -> W.PendingBlock | None:
        """``complete`` up to the finishing steps many streams run in one call (``windows.finish_blocks``):
        the job's block, or None if it emits no frame. Call ``complete_end`` with the result, in job order."""
        assert job.index == self.jobs_done, "jobs of a stream complete in order"
        self.jobs_done += 1
        skeleton = job.params.body.skeleton
        if not outs:  # the last frame alone
            pending = self.finisher.prepare_last(skeleton, self._reference(1))
            self.begun_next += 1
            return pending
        out = outs[0].astype(np.float64) if job.weights is None else W.mix(outs[0], outs[1], job.weights)  # (W, 263)
        rows = self.crossfade.rows(job.span, out)  # (N, 263)
        reference = self._reference(len(rows) + int(job.final))  # (N [+1], 3) or None
        source = job.feats[job.emit_from - job.start :][: len(rows)] if len(rows) else None  # (N, 263) input's
        self._trim()
        if len(rows) == 0:
            return None
        w = np.ones(len(rows)) if job.weights is None else job.weights[job.emit_from - job.start :][: len(rows)]
        old_len = (job.fade.old.body if job.weights is not None else job.params.body).skeleton.bone_lengths
        lengths = W.mix(np.broadcast_to(old_len, (len(rows), NUM_JOINTS)), skeleton.bone_lengths, w)  # (N, 22)
        self.begun_next += len(rows) + int(job.final)
        return self.finisher.prepare(rows, lengths, skeleton, job.final, reference, source)

    def complete_end(self, job: Job, done: W.Finished) -> Block | None:
        """The finished frames of ``complete_begin``'s block -> the job's ``Block``; None if all of them were padding
        (``still_pad``: nothing to send)."""
        block = self._block(done, job)
        return block if len(block.frame_index) or block.final else None

    def _reference(self, n: int) -> np.ndarray | None:
        """The performer's root for the next n output frames of the blocks begun, in the output's world
        (positions streams)."""
        if self.input_kind != "positions" or self.frame0 is None:
            return None
        a = self.begun_next - self._buf_start
        root = self._buf[max(a, 0) : a + n, 0]  # (<= n, 3)
        if len(root) < n:  # the stream's very last frame: hold the last buffered root
            root = np.concatenate([root, np.repeat(self._buf[-1:, 0], n - len(root), axis=0)])
        return W.reference_root(root, self.frame0)

    def _trim(self) -> None:
        """Drop buffered frames no job can need any more (the oldest pending job starts at most
        ``CHUNK`` rows before its first emitted row, and reads ``past_context`` frames before that)."""
        keep = max(self.jobs_done * self.hop - CHUNK - self.past_context - 1, 0)
        if keep > self._buf_start:
            self._buf = self._buf[keep - self._buf_start :]
            self._bones = self._bones[keep - self._buf_start :]
            self._buf_start = keep

    def _block(self, done: W.Finished, job: Job) -> Block:
        """Finished frames -> the job's ``Block``: output frame indices and the source frames they answer."""
        n = len(done.positions)
        first = self.out_next  # internal index of the block's first frame (the lead counted)
        self.out_next += n
        end = first + n if self.last_real is None else min(first + n, self.last_real + 1)
        sel = slice(max(self.lead - first, 0), max(end - first, 0))  # the stream's own frames, padding cut
        idx = np.arange(first, first + n, dtype=np.int64)[sel] - self.lead
        src = idx if self.input_kind == "features" else self.resampler.source_frame(idx)
        if self.input_kind == "features":
            src = np.minimum(src, max(self.n_src - 1, 0))
        f32 = np.float32
        return Block(idx, np.asarray(src, np.int64), done.positions[sel].astype(f32), done.rotations[sel].astype(f32),
                     done.root[sel].astype(f32), done.heading[sel].astype(f32), job.final, job.ready_t)
