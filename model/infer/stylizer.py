"""Inference API: content motion + style + body + alpha -> stylised motion on the target body.

``Stylizer`` wraps a ``MorphoStyle`` generator (paper Sec. 3) with everything inference needs:
style presets (one code per style label), LRU caches (``model/infer/cache.py``) of style codes
keyed by (reference, caption, checkpoint) and of bodies, and the conversions between joint
positions and HumanML3D features. Feature Mean/Std have one source: the backbone's buffers
(``feat_mean``, ``feat_std``), which ``normalize`` / ``denormalize`` use. It is what ``morphostyle
stylize`` and the runtime worker call.

Semantics (paper Sec. 3.4): content is stylised in windows of ``chunk`` = 196 feature rows; a
longer clip is cut into windows that overlap by ``overlap`` rows, the windows of every request are
run in *one* forward pass, and overlapping rows are cross-faded linearly in feature space. The
windowing, cross-fade and finishing are those of ``model/infer/windows.py``, shared with the
runtime's streams: a clip is stylised exactly as a chunk-mode stream of it would be, with one
continuous root trajectory (no jump at window boundaries). The decoder is shape-conditioned, so
its output is already on the target body; bone lengths are then made exact by replaying each
bone's direction with the target's length, local rotations come from IK on the target skeleton
with its branch directions fitted to the motion (``kinematics.fit_branch_rest``), so FK of the
rotations gives the joints back, and the clip is put on the floor (lowest joint at y = 0).

alpha is the overall stylisation strength of MPSM (``c' = c + alpha g r(s)``): alpha = 0 is
exactly the plain reconstruction on the target body, 1 the training strength, > 1 exaggerates.
Conventions: Y up, +Z forward, metres, 20 fps, quaternions (w, x, y, z).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from morphostyle.canonical import ALPHA_MAX, CHUNK
from morphostyle.errors import ConfigError, DataError
from morphostyle.model.checkpoint import WEIGHTS_DIR
from morphostyle.model.config import ModelConfig, get_config
from morphostyle.model.infer import windows as W
from morphostyle.model.infer.cache import LRU
from morphostyle.model.nets.generator import MorphoStyle
from morphostyle.model.nets.style import StyleCode
from morphostyle.model.train.common import resolve_device
from morphostyle.motion import features as F
from morphostyle.motion.data.labels import STYLES
from morphostyle.motion.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS, Skeleton

VARIANT_DIRS = (WEIGHTS_DIR / "fsq8-long", WEIGHTS_DIR / "v1")  # variants on earlier backbones, each with its own


def batch_bucket(n: int) -> int:
    """The batch a forward of ``n`` windows runs at: ``n`` up to 4, else ``n`` rounded up to a multiple of 4
    (at most 3 padded rows; 11 shapes up to a batch of 32)."""
    return n if n <= 4 else -(-n // 4) * 4


@dataclass(frozen=True)
class StylizerConfig:
    """Inference settings."""

    chunk: int = CHUNK  # feature rows per window (the paper's T); a multiple of the backbone's 4
    overlap: int = 32  # rows shared by consecutive windows, cross-faded; a multiple of 4, < chunk
    default_alpha: float | None = None  # strength when none is given; None: the checkpoint's mpsm.alpha_default
    max_alpha: float = ALPHA_MAX  # larger strengths are refused (the protocol's bound)
    style_cache: int = 256  # style codes kept (LRU)
    body_cache: int = 64  # bodies kept (LRU)
    device: str = "auto"  # "auto" (CUDA when available), "cpu" or "cuda"
    batch_buckets: bool = True  # pad a forward's batch to 1, 2, 3, 4 or a multiple of 4 windows (batch_bucket):
    # few distinct shapes, so oneDNN keeps one compiled primitive set per bucket (runtime/native.py)
    precision: str = "fp32"  # "bf16": forward passes under bfloat16 autocast (faster on CPUs with AVX512-BF16 or
    # AMX and on GPUs; outputs move by a few mm: docs/runtime.md); "fp32" is exact
    # finishing beyond exact bones: foot locking, floor, root tracking (windows.FinishConfig); offline the
    # output root follows the input's root path ("source"), so a restyled clip stays where the input went
    finish: W.FinishConfig = field(default_factory=lambda: W.FinishConfig(root="source"))


@dataclass(frozen=True)
class Body:
    """A target body: its beta (6,), rest skeleton on the canonical topology, and a label."""

    label: str
    beta: np.ndarray  # (6,)
    skeleton: Skeleton
    messages: tuple[str, ...] = ()


@dataclass
class Stylized:
    """Stylised motion on the target body (T frames)."""

    joints: np.ndarray  # (T, 22, 3) global positions
    rotations: np.ndarray  # (T, 22, 4) local rotations on ``rest`` (BVH convention)
    rest: Skeleton  # the target skeleton with branch directions fitted to this motion
    features: np.ndarray  # (T - 1, 263) raw (de-normalised) features
    body: Body
    alpha: float


class Stylizer:
    """Stylise motion with a MorphoStyle generator (see the module docstring)."""

    def __init__(self, model: MorphoStyle, style_presets: dict[str, np.ndarray], checkpoint_id: str,
                 config: StylizerConfig = StylizerConfig()) -> None:
        if config.chunk % model.cfg.downsample or config.overlap % model.cfg.downsample:
            raise ConfigError(f"chunk {config.chunk} and overlap {config.overlap} must be multiples of "
                              f"{model.cfg.downsample}")
        if not 0 <= config.overlap < config.chunk:
            raise ConfigError(f"overlap {config.overlap} must be in [0, chunk {config.chunk})")
        if config.precision not in ("fp32", "bf16"):
            raise ConfigError(f"unknown precision {config.precision!r}", "use fp32 or bf16")
        self.config = config
        self.device = resolve_device(config.device)
        self.model = model.to(self.device).eval()
        self.presets = {k: torch.as_tensor(np.asarray(v, np.float32), device=self.device)
                        for k, v in style_presets.items()}  # label -> (S,)
        self.checkpoint_id = checkpoint_id + ("+bf16" if config.precision == "bf16" else "")  # what computes
        self.plan = W.WindowPlan.chunked(config.overlap, config.chunk)
        self.styles: LRU[torch.Tensor] = LRU(config.style_cache)  # style codes by (reference, caption, checkpoint)
        self.bodies: LRU[Body] = LRU(config.body_cache)  # bodies by spec

    @property
    def mean(self) -> torch.Tensor:
        """Feature mean (263,): the backbone's buffer, the one source of the normalisation."""
        return self.model.backbone.feat_mean

    @property
    def std(self) -> torch.Tensor:
        """Feature std (263,): the backbone's buffer."""
        return self.model.backbone.feat_std

    # ------------------------------------------------------------------------ construction

    @classmethod
    def untrained(cls, config_name: str = "small", seed: int = 0, config: StylizerConfig = StylizerConfig(),
                  model_config: ModelConfig | None = None) -> Stylizer:
        """A randomly initialised generator of the same interface (for tests before training).

        Mean/Std are identity (the backbone's initial buffers) and the style presets are seeded
        random codes, one per style label.
        """
        cfg = model_config or get_config(config_name)
        torch.manual_seed(seed)
        model = MorphoStyle(cfg)
        gen = np.random.default_rng(seed)
        presets = {s: gen.normal(size=cfg.style_dim).astype(np.float32) for s in STYLES}
        return cls(model, presets, f"untrained-{cfg.name}-seed{seed}", config)

    @staticmethod
    def resolve_checkpoint(weights: Path | str, name: str, base: Path | str = WEIGHTS_DIR) -> Path:
        """``weights/name``; for a folder inside ``base``, else the nearest folder above it that has the
        file (the variants in ``model/weights/v1/`` share that folder's backbone); else ``base/name``
        (frozen models, judges)."""
        own = Path(weights) / name
        if own.is_file():
            return own
        root = Path(base).resolve()
        here = Path(weights).resolve()
        if root in here.parents:
            for folder in here.parents:
                if folder == root:
                    break
                if (folder / name).is_file():
                    return folder / name
        return Path(base) / name

    @classmethod
    def load(cls, weights: Path | str = WEIGHTS_DIR, config: StylizerConfig = StylizerConfig(),
             base: Path | str = WEIGHTS_DIR) -> Stylizer:
        """The checkpoints in ``weights``: style branch and presets, with the backbone and alignment model.

        A style-branch folder (only ``style.safetensors`` and ``presets.safetensors``, as the ablations
        in ``model/weights/v1/ablations/`` are) takes the frozen backbone and alignment model from the
        nearest folder above it that has them, else from ``base`` (``resolve_checkpoint``); the style
        checkpoint's configuration must match that backbone's. A shipped variant can be named alone
        (``"paper-design"``): it is looked up in ``model/weights/`` and then in ``VARIANT_DIRS``.

        Feature Mean/Std come from the backbone's buffers only. A presets file also stores the
        Mean/Std it was computed with (``__mean__``, ``__std__``, written by the style stage); they
        must equal the backbone's, else the preset codes were encoded under another normalisation
        and would be wrong here: that is a ``DataError``.
        """
        from safetensors.numpy import load_file

        from morphostyle.model.checkpoint import load_module, read_checkpoint

        weights, base = Path(weights), Path(base)
        if not weights.is_dir() and len(weights.parts) == 1:  # a shipped variant by name, e.g. "paper-design"
            for folder in (WEIGHTS_DIR, *VARIANT_DIRS):
                if (folder / weights).is_dir():
                    weights = folder / weights
                    break
        own = ["style.safetensors", "presets.safetensors"]
        missing = [n for n in own if not (weights / n).is_file()]
        frozen = {n: cls.resolve_checkpoint(weights, n, base)
                  for n in ("backbone.safetensors", "alignment.safetensors")}
        missing += [f"{n} (here or in {base})" for n, f in frozen.items() if not f.is_file()]
        if missing:
            raise DataError(f"no trained checkpoints in {weights}: missing {', '.join(missing)}",
                            "train them with 'morphostyle train backbone|aux|style' or pass --untrained")
        backbone, bck = load_module(frozen["backbone.safetensors"], "backbone")
        alignment, _ = load_module(frozen["alignment.safetensors"], "alignment", bck.config)
        style_ck = read_checkpoint(weights / "style.safetensors")
        if style_ck.config.backbone != bck.config.backbone:
            raise DataError(f"{weights / 'style.safetensors'} was trained on another backbone configuration than "
                            f"{frozen['backbone.safetensors']}",
                            "put the backbone it was trained with beside it, or pass that folder as base")
        model = MorphoStyle(style_ck.config, backbone=backbone, alignment=alignment)
        model.style.load_state_dict(style_ck.state, strict=True)
        arrays = load_file(str(weights / "presets.safetensors"))
        stats = {"__mean__": backbone.feat_mean, "__std__": backbone.feat_std}
        for name, buf in stats.items():
            saved = arrays.pop(name, None)
            if saved is not None and not np.array_equal(np.asarray(saved, np.float32), buf.detach().cpu().numpy()):
                raise DataError(f"{weights / 'presets.safetensors'}: its {name.strip('_')} differs from the "
                                f"backbone's ({frozen['backbone.safetensors']}); the presets were computed under "
                                "another normalisation",
                                "write the presets again with this backbone (the style stage does) or use the "
                                "backbone they were made with")
        files = [frozen["backbone.safetensors"], frozen["alignment.safetensors"]] + [weights / n for n in own]
        ident = hashlib.sha256(b"".join(f.read_bytes()[:4096] for f in files)).hexdigest()[:12]
        return cls(model, arrays, f"{style_ck.config.name}-{ident}", config)

    # ------------------------------------------------------------------------------ bodies

    @property
    def style_presets(self) -> tuple[str, ...]:
        return tuple(self.presets)

    @property
    def body_presets(self) -> tuple[str, ...]:
        from morphostyle.motion.body.presets import PRESETS

        return tuple(PRESETS)

    def body(self, spec: str | np.ndarray | list[float] | Skeleton | Body) -> Body:
        """A preset name, free text ("a 190 cm tall heavy man"), beta (6,) or a target skeleton on the
        canonical topology (its offsets (22, 3), metres; the neutral beta conditions the decoder)
        -> Body (cached)."""
        if isinstance(spec, Body):
            return spec
        if isinstance(spec, Skeleton):
            off = np.asarray(spec.offsets, np.float64)  # (22, 3)
            key: object = ("skeleton", off.tobytes())
            hit = self.bodies.get(key)
            if hit is None:
                hit = Body("skeleton", self.body("neutral").beta, Skeleton(JOINT_NAMES, PARENTS, off))
                self.bodies.put(key, hit)
            return hit
        key = spec if isinstance(spec, str) else np.asarray(spec, np.float64).round(6).tobytes()
        hit = self.bodies.get(key)
        if hit is not None:
            return hit
        from morphostyle.motion.body.presets import PRESETS, as_beta, preset
        from morphostyle.motion.body.shape_model import skeleton_for

        messages: tuple[str, ...] = ()
        if isinstance(spec, str):
            if spec in PRESETS:
                beta, label = preset(spec), spec
            else:
                from morphostyle.model.text2shape import text_to_shape

                shape = text_to_shape(spec)
                beta, label, messages = shape.beta, spec, tuple(shape.messages)
        else:
            beta, label = as_beta(spec), "beta"
        body = Body(label, np.asarray(beta, np.float64), skeleton_for(beta), messages)
        self.bodies.put(key, body)
        return body

    # ------------------------------------------------------------------------------ styles

    def style_code(self, style: str | np.ndarray, caption: str | None = None) -> torch.Tensor:
        """A preset label, or a reference motion as joint positions (T, 22, 3) at 20 fps (or raw
        features (T, 263)) with an optional caption -> fused style code (S,), cached."""
        if isinstance(style, str):
            if style not in self.presets:
                raise ConfigError(f"unknown style preset {style!r}",
                                  f"use a reference BVH or one of: {', '.join(self.presets)}")
            return self.presets[style]
        ref = np.asarray(style, np.float32)
        key = (hashlib.sha256(ref.tobytes() + str(ref.shape).encode()).hexdigest(), caption, self.checkpoint_id)
        hit = self.styles.get(key)
        if hit is not None:
            return hit
        s = self.encode_style(ref, caption)
        self.styles.put(key, s)
        return s

    @torch.no_grad()
    def encode_style(self, reference: np.ndarray, caption: str | None = None) -> torch.Tensor:
        """A reference motion, joint positions (T, 22, 3) at 20 fps or raw features (T, 263), with an
        optional caption -> its fused style code (S,), computed now (no cache; ``style_code`` caches)."""
        ref = np.asarray(reference, np.float32)
        feats = self.features_of(ref) if ref.ndim == 3 else ref  # (T_s, 263)
        x_s = self.normalize(feats)[None]  # (1, T_s, 263)
        cap = None
        if caption:
            from morphostyle.model.nets.text_encoder import encode_texts

            cap = encode_texts([caption]).to(self.device)  # (1, 384)
        code: StyleCode = self.model.encode_style(x_s, cap, drop=torch.zeros(1, dtype=torch.bool, device=self.device))
        return code.s[0].detach()

    # ----------------------------------------------------------------------- feature helpers

    @staticmethod
    def features_of(positions: np.ndarray) -> np.ndarray:
        """Canonical joint positions (T, 22, 3) at 20 fps -> raw features (T - 1, 263)."""
        return F.extract_features(Stylizer.checked_positions(positions)).astype(np.float32)

    @staticmethod
    def checked_positions(positions: np.ndarray) -> np.ndarray:
        """Joint positions (T >= 2, 22, 3), finite, as float64; else a ``DataError`` that says what is wrong."""
        positions = np.asarray(positions, dtype=np.float64)
        if positions.ndim != 3 or positions.shape[1:] != (NUM_JOINTS, 3) or len(positions) < 2:
            raise DataError(f"motion must be joint positions (T >= 2, 22, 3), got shape {positions.shape}")
        if not np.isfinite(positions).all():
            raise DataError("motion contains NaN or infinite values")
        return positions

    def normalize(self, feats: np.ndarray | torch.Tensor) -> torch.Tensor:
        x = torch.as_tensor(np.asarray(feats, np.float32), device=self.device)
        return (x - self.mean) / self.std

    def denormalize(self, x: torch.Tensor) -> np.ndarray:
        return (x * self.std + self.mean).detach().cpu().numpy()

    # --------------------------------------------------------------------------- stylising

    def windows(self, n: int) -> list[tuple[int, int]]:
        """(start, stop) rows of the overlapping windows covering n rows (the last one may be short):
        the distinct windows of ``self.plan.clip_spans(n)``."""
        out: list[tuple[int, int]] = []
        for sp in self.plan.clip_spans(n):
            if not sp.empty and (sp.start, sp.stop) not in out:
                out.append((sp.start, sp.stop))
        return out

    @torch.no_grad()
    def stylize_windows(self, windows: list[np.ndarray], styles: list[torch.Tensor], betas: list[np.ndarray],
                        alphas: list[float], widths: list[int] | None = None) -> list[np.ndarray]:
        """Raw feature windows (W_i, 263) -> stylised raw windows, in one forward pass per width.

        Window i is edge-padded to its width (``widths[i]``, default ``chunk``; a longer window to its own
        length; both rounded up to a multiple of 4) and cropped back, so a window's result never depends
        on what else is in the batch (batched equals unbatched; replays are exact). Windows of the same
        width share one forward pass (a short stream-mode window runs at its own width, not at ``chunk``).
        """
        if not windows:
            return []
        if not (len(windows) == len(styles) == len(betas) == len(alphas)) or (
                widths is not None and len(widths) != len(windows)):
            raise ConfigError("stylize_windows needs one style, beta, alpha (and width, if any) per window")
        down = self.model.cfg.downsample
        wanted = [self.config.chunk] * len(windows) if widths is None else [int(w) for w in widths]
        pad = [-(-max(w, len(x)) // down) * down for w, x in zip(wanted, windows, strict=True)]
        out: list[np.ndarray | None] = [None] * len(windows)
        for width in sorted(set(pad)):
            idx = [i for i, p in enumerate(pad) if p == width]
            res = self._forward([windows[i] for i in idx], [styles[i] for i in idx], [betas[i] for i in idx],
                                [alphas[i] for i in idx], width)
            for i, r in zip(idx, res, strict=True):
                out[i] = r
        return out  # type: ignore[return-value]

    def _forward(self, windows: list[np.ndarray], styles: list[torch.Tensor], betas: list[np.ndarray],
                 alphas: list[float], width: int) -> list[np.ndarray]:
        """One forward pass of windows edge-padded to ``width`` rows (the batch padded to its bucket)."""
        n = len(windows)
        if self.config.batch_buckets and batch_bucket(n) > n:  # pad rows repeat the first window; dropped below
            extra = batch_bucket(n) - n
            windows, styles = list(windows) + [windows[0]] * extra, list(styles) + [styles[0]] * extra
            betas, alphas = list(betas) + [betas[0]] * extra, list(alphas) + [alphas[0]] * extra
        batch = np.stack([np.pad(np.asarray(w, np.float32), ((0, width - len(w)), (0, 0)), mode="edge")
                          for w in windows])  # (B, W, 263)
        x = self.normalize(batch)
        s = torch.stack([st.to(self.device) for st in styles])  # (B, S)
        beta = torch.as_tensor(np.stack(betas).astype(np.float32), device=self.device)  # (B, 6)
        alpha = torch.as_tensor(np.asarray(alphas, np.float32), device=self.device)[:, None, None]  # (B, 1, 1)
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.config.precision == "bf16"):
            out = self.model.stylize(x, s, beta, alpha)[0]  # (B, W, 263)
        raw = self.denormalize(out.float())
        return [raw[i, : len(w)] for i, w in enumerate(windows[:n])]

    def check_alpha(self, alpha: float | None) -> float:
        a = self.default_alpha if alpha is None else float(alpha)
        if not np.isfinite(a) or not 0.0 <= a <= self.config.max_alpha:
            raise ConfigError(f"alpha must be in [0, {self.config.max_alpha}], got {alpha}")
        return a

    def _run_spans(self, feats: np.ndarray, spans: list[W.Span], style: torch.Tensor, body: Body,
                   alpha: float) -> list[np.ndarray]:
        """Each span's stylised raw window (W_i, 263) of raw features (N, 263), in one forward pass
        (a window planned twice, as the end-aligned last one can be, runs once)."""
        wins = self.windows(len(feats))
        outs = self.stylize_windows([feats[a:b] for a, b in wins], [style] * len(wins), [body.beta] * len(wins),
                                    [alpha] * len(wins))
        by_span = dict(zip(wins, outs, strict=True))
        return [by_span.get((sp.start, sp.stop), np.zeros((0, F.FEATURE_DIM), np.float32)) for sp in spans]

    def stylize_features(self, feats: np.ndarray, style: torch.Tensor, body: Body, alpha: float) -> np.ndarray:
        """Raw content features (N, 263), any N -> stylised raw features (N, 263), windows cross-faded
        (``windows.stitch``)."""
        spans = self.plan.clip_spans(len(feats))
        return W.stitch(spans, self._run_spans(feats, spans, style, body, alpha)).astype(np.float32)

    def finish(self, feats: np.ndarray, body: Body, alpha: float, source: np.ndarray | None = None) -> Stylized:
        """Raw features (N, 263) on the target body, as one block -> joints with exact bone lengths, on the
        floor, + rotations (N + 1 frames; the rest's branch directions fitted to the whole clip). ``source``
        (N, 263): the content's raw rows (the stillness filter and, if configured, the contacts read them).

        The joints returned are FK of the rotations on the fitted rest, so the two always agree (the
        branch joints are made rigid, as in every training clip)."""
        rows = np.asarray(feats, np.float64)  # (N, 263)
        lengths = np.broadcast_to(body.skeleton.bone_lengths, (len(rows), NUM_JOINTS))  # (N, 22)
        done = W.place_on_floor(W.Finisher(self.config.finish).block(rows, lengths, body.skeleton, final=True,
                                                                     source=source))
        return Stylized(done.positions, done.rotations, done.rest, feats, body, alpha)

    def stylize(self, content: np.ndarray, style: str | np.ndarray, body: str | np.ndarray | Body = "neutral",
                alpha: float | None = None, caption: str | None = None) -> Stylized:
        """Content joint positions (T, 22, 3) at 20 fps + style + body + alpha -> ``Stylized``: windows,
        cross-fade and finishing block by block exactly as a chunk-mode stream (``windows.finish_clip``)."""
        a = self.check_alpha(alpha)
        b = self.body(body)
        code = self.style_code(style, caption)
        content = self.checked_positions(content)
        pad = self.config.finish.still_pad
        padded = W.still_padded(content, pad)  # (pad + T + pad, 22, 3): still frames around the clip, cut below
        feats = F.extract_features(padded).astype(np.float32)  # (T + 2 pad - 1, 263) (content checked above)
        spans = self.plan.clip_spans(len(feats))
        frame = W.performer_frame(content[0], b.skeleton, self.config.finish.root_scale)
        reference = W.reference_root(padded[:, 0], frame)  # (T + 2 pad, 3) the input's root path
        rows, done = W.finish_clip(spans, self._run_spans(feats, spans, code, b, a), b.skeleton, self.config.finish,
                                   reference, feats, pad=pad)
        return Stylized(done.positions, done.rotations, done.rest, rows.astype(np.float32), b, a)

    @property
    def default_alpha(self) -> float:
        """The strength used when none is given: the config's, else the style checkpoint's ``mpsm.alpha_default``."""
        a = self.config.default_alpha
        return float(self.model.cfg.mpsm.alpha_default if a is None else a)

    def cache_stats(self) -> dict[str, int]:
        return {"style_hits": self.styles.hits, "style_misses": self.styles.misses,
                "body_hits": self.bodies.hits, "body_misses": self.bodies.misses}
