"""Style codes and bodies of the worker, by id: what ``Style`` and ``Target`` resolve to, cached.

One cache per kind, all of them the Stylizer's or ``model/infer/cache.LRU``s: ``StyleBank`` turns
a ``Style`` (preset, reference motion as features or as positions at any rate, or a ``style_id`` it
handed out before) plus a caption into a ``StyleRef`` and its id. Its id table (an LRU of
``style_ids`` references) is what ``Style(kind="cached")`` names; the code itself is cached only
by the Stylizer (``Stylizer.style_code``, once per (reference, caption, checkpoint)). With
``cache=False`` (the benchmark's naive baseline) a reference's code is recomputed for every model
window instead (``Stylizer.encode_style``). ``BodyBank`` resolves a ``Target`` (preset, beta,
text, or a canonical target skeleton) through ``Stylizer.body``, whose body cache it bounds
(``body_ids``); it keeps no bodies of its own. Ids are short, stable and valid protocol ids
(``preset:proud``, ``ref:<hash>``, ``beta:<hash>``). Worker-level failures are ``ProtocolError``s
with ``unknown_preset``, ``unknown_style_id`` or ``input_mismatch``.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from morphostyle.errors import MorphoStyleError
from morphostyle.model.infer.cache import LRU
from morphostyle.model.infer.stylizer import Body, Stylizer
from morphostyle.motion.resample import Resampler
from morphostyle.motion.skeleton import JOINT_NAMES, PARENTS, Skeleton
from morphostyle.protocol.errors import ErrorCode, ProtocolError
from morphostyle.protocol.messages import Style, Target

E = ErrorCode
MIN_REFERENCE_FRAMES = 8  # shortest reference motion (20 fps frames) the style encoder is given


def _digest(*parts: Any) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(p.tobytes() + str(p.shape).encode() if isinstance(p, np.ndarray) else repr(p).encode())
    return h.hexdigest()[:16]


@dataclass
class StyleRef:
    """A resolved style: ``code()`` is its fused style code (S,)."""

    style_id: str
    stylizer: Stylizer
    preset: str | None = None
    features: np.ndarray | None = None  # (R, 263) raw features of a reference
    caption: str | None = None
    cached: bool = True

    def code(self) -> torch.Tensor:
        """The style code (S,): a preset's, or the reference's from the Stylizer's cache (``cached``)
        or computed now (the naive baseline)."""
        if self.preset is not None:
            return self.stylizer.style_code(self.preset)
        if self.cached:
            return self.stylizer.style_code(self.features, self.caption)
        return self.stylizer.encode_style(self.features, self.caption)


class StyleBank:
    """Resolves ``Style`` messages to ``StyleRef``s; keeps ``size`` style ids (LRU)."""

    def __init__(self, stylizer: Stylizer, size: int = 256, cache: bool = True, max_frames: int = 4096) -> None:
        self.stylizer = stylizer
        self.cache = cache
        self.max_frames = max_frames  # longest reference motion at 20 fps (welcome.limits.max_reference_frames)
        self.ids: LRU[StyleRef] = LRU(size)  # style id -> reference, what Style(kind="cached") names

    def resolve(self, style: Style, caption: str | None = None) -> StyleRef:
        st = self.stylizer
        if style.kind == "preset":
            if style.name not in st.presets:
                raise ProtocolError(E.UNKNOWN_PRESET, f"no style preset {style.name!r}; this worker has "
                                                      f"{', '.join(st.style_presets)}")
            ref = StyleRef(f"preset:{style.name}", st, preset=style.name)
        elif style.kind == "cached":
            ref = self.ids.get(style.style_id)
            if ref is None:
                raise ProtocolError(E.UNKNOWN_STYLE_ID, f"style id {style.style_id!r} is not (or no longer) "
                                                        "cached here; send the reference again")
            if caption is not None and caption != ref.caption and ref.features is not None:
                ref = self._reference(ref.features, caption)
            return ref
        else:
            if style.features is not None:
                feats = np.array(style.features, np.float32)  # (R, 263) at 20 fps, a writable copy
            else:
                pos = np.asarray(style.positions, np.float64)  # (R, 22, 3) at style.fps
                rs = Resampler(float(style.fps))
                n_out = rs.pending(len(pos))
                if n_out > self.max_frames:  # bounded before resampling allocates anything
                    raise ProtocolError(E.INPUT_MISMATCH, f"the reference motion is {n_out} frames at 20 fps > "
                                                          f"{self.max_frames}")
                pos = rs.push(pos)
                if len(pos) < MIN_REFERENCE_FRAMES + 1:
                    raise ProtocolError(E.INPUT_MISMATCH, f"a reference motion needs at least "
                                                          f"{MIN_REFERENCE_FRAMES + 1} frames at 20 fps")
                feats = st.features_of(pos)
            if len(feats) < MIN_REFERENCE_FRAMES:
                raise ProtocolError(E.INPUT_MISMATCH, f"a reference motion needs at least {MIN_REFERENCE_FRAMES} "
                                                      "feature rows")
            ref = self._reference(feats, caption)
        self.ids.put(ref.style_id, ref)
        return ref

    def _reference(self, feats: np.ndarray, caption: str | None) -> StyleRef:
        sid = f"ref:{_digest(feats, caption, self.stylizer.checkpoint_id)}"
        ref = self.ids.get(sid)
        if ref is None:
            ref = StyleRef(sid, self.stylizer, features=feats, caption=caption, cached=self.cache)
            if self.cache:
                try:
                    code = ref.code()  # computed once, now, so that a bad reference fails at open / set_style
                except (MorphoStyleError, RuntimeError, ValueError) as exc:
                    raise ProtocolError(E.INPUT_MISMATCH, f"the reference motion cannot be encoded: "
                                                          f"{str(exc)[:200]}") from None
                if not bool(torch.isfinite(code).all()):
                    raise ProtocolError(E.INPUT_MISMATCH, "the reference motion gives a non-finite style code "
                                                          "(check its units)")
            self.ids.put(sid, ref)
        return ref


class BodyBank:
    """Resolves ``Target`` messages to (body id, ``Body``) through the Stylizer's body cache, which it
    bounds to ``size`` bodies (LRU)."""

    def __init__(self, stylizer: Stylizer, size: int = 64) -> None:
        self.stylizer = stylizer
        stylizer.bodies.resize(size)

    def resolve(self, target: Target) -> tuple[str, Body]:
        st = self.stylizer
        if target.kind == "preset":
            if target.name not in st.body_presets:
                raise ProtocolError(E.UNKNOWN_PRESET, f"no body preset {target.name!r}; this worker has "
                                                      f"{', '.join(st.body_presets)}")
            bid, make = f"preset:{target.name}", lambda: st.body(target.name)
        elif target.kind == "beta":
            beta = np.asarray(target.beta, np.float64)
            if beta.shape != (6,):
                raise ProtocolError(E.INPUT_MISMATCH, f"beta has {len(beta)} values; this worker's body model "
                                                      "takes 6 (gender, age, muscle, weight, height, proportions)")
            bid, make = f"beta:{_digest(beta.round(6))}", lambda: st.body(beta)
        elif target.kind == "text":
            bid, make = f"text:{_digest(target.text)}", lambda: st.body(target.text)
        else:
            off = np.asarray(target.skeleton.offsets, np.float64)  # (22, 3) metres
            bid = f"skel:{_digest(off)}"

            def make() -> Body:
                return st.body(Skeleton(JOINT_NAMES, PARENTS, off))
        try:
            return bid, make()
        except MorphoStyleError as exc:
            raise ProtocolError(E.INPUT_MISMATCH, f"the target body cannot be built: "
                                                  f"{str(exc).splitlines()[0][:200]}") from None
