"""Configurations of every MorphoStyle network: the ``paper`` and ``small`` sizes (paper Sec. 3, S1).

One frozen dataclass per component (nanoGPT's ``GPTConfig`` style: every field has a commented
default), gathered in ``ModelConfig``. ``PAPER`` holds the sizes stated in Section 3 and the
supplementary S1 of the paper (width 512, T' = T/4, FSQ (8, 5, 5, 5) = 1,000 codes, phi(beta) 32-dim,
256-dim style code, K = 8 routed joints, rank-16 offset, gate 768-256-128-1, the loss weights and
the AdamW schedule); ``SMALL`` is the same architecture made narrower so that each stage trains to a
useful quality in well under an hour on two CPU cores, with a wider FSQ code (8 dimensions), and is the
shipped default. Configs
serialise to plain dicts (``to_dict``) and back (``from_dict``, which refuses unknown keys with a
``ConfigError`` naming the offending path); ``get_config(name)`` looks one up by name. Values
that the paper does not state are marked "(ours)" in the comments.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from dataclasses import dataclass, field, fields, replace
from typing import Any

from morphostyle.canonical import ALPHA_DEFAULT, BETA_DIM, CHUNK, FEATURE_DIM, NUM_JOINTS
from morphostyle.errors import ConfigError
from morphostyle.motion.data.labels import CONTENTS, STYLES

INJECTIONS = ("mpsm", "concat", "adain")  # how the style code enters the content codes (injection.py)


@dataclass(frozen=True)
class FSQConfig:
    levels: tuple[int, ...] = (8, 5, 5, 5)  # per-dimension quantisation levels; prod = 1000 codes (the paper's)
    eps: float = 1e-3  # bound slack of Mentzer et al.'s tanh bounding


@dataclass(frozen=True)
class ShapeEmbedConfig:
    beta_dim: int = BETA_DIM  # length of the Anny phenotype vector beta
    hidden: int = 64  # hidden width of the 2-layer MLP phi (ours; the paper gives only its output)
    dim: int = 32  # phi(beta), concatenated to every code: decoder input = width + dim (544)


@dataclass(frozen=True)
class BackboneConfig:
    feature_dim: int = FEATURE_DIM  # input/output channels per frame
    width: int = 512  # channels of encoder, code c and decoder
    down_t: int = 2  # number of stride-2 downsamplings: T' = T / 2**down_t
    stride_t: int = 2  # stride of each downsampling convolution (kernel 2 * stride)
    depth: int = 3  # dilated ResNet1D blocks per resolution
    dilation_growth: int = 3  # dilations 1, 3, 9 (reversed in the encoder, as T2M-GPT)
    activation: str = "relu"  # "relu" | "silu" | "gelu"
    padding: str = "same"  # "same" (symmetric) | "causal" (all padding in the past)
    lookahead: int = 0  # frames of future context allowed per conv when padding == "causal" (ours)
    fsq: FSQConfig = field(default_factory=FSQConfig)
    shape: ShapeEmbedConfig = field(default_factory=ShapeEmbedConfig)


@dataclass(frozen=True)
class StyleEncoderConfig:
    channels: tuple[int, ...] = (64, 128, 256)  # three strided Conv1d layers
    kernel: int = 5  # kernel size of each
    stride: int = 2  # stride of each
    groups: int = 8  # GroupNorm groups
    mlp_hidden: int = 256  # hidden width of the 2-layer head
    style_dim: int = 256  # style code s_g (and fused s)
    dropout_p: float = 0.15  # style dropout: probability a sample's style code becomes the null token


@dataclass(frozen=True)
class RoutingConfig:
    k: int = 8  # joints kept: the K least text-aligned of 22
    kin_dim: int = 12  # per-joint kinematics: 3 position + 6 rotation + 3 velocity channels, time-averaged
    hidden: int = 128  # hidden width of f_j (ours)
    joint_dim: int = 128  # s_j, the pooled per-joint embedding
    use_text: bool = True  # False: score joints against the full style motion's embedding (ablation)
    enabled: bool = True  # False: no routing and no fusion, s = s_g (the paper's "w/o routing" ablation)


@dataclass(frozen=True)
class FusionConfig:
    hidden: int = 256  # hidden width of the fusion MLP over [s_g; s_j]
    residual_scale: float = 1.0  # lambda in s = s_g + lambda * MLP([s_g; s_j]) (1 in training)
    init_std: float = 0.01  # N(0, init_std) initialisation of the MLP's last layer


@dataclass(frozen=True)
class MPSMConfig:
    rank: int = 16  # rank of the offset r(s) = W_up W_down s + b
    gate_channels: tuple[int, ...] = (256, 128)  # hidden channels of f_g: (width + style_dim) -> ... -> 1
    gate_kernel: int = 3  # kernel of every f_g convolution
    alpha_train: float = 1.0  # stylization strength used in training
    injection: str = "mpsm"  # "mpsm" | "concat" (w/o MPSM) | "adain": ablations of the paper (injection.py)
    use_gate: bool = True  # False: g = 1 everywhere (the "w/o temporal gate" ablation)
    alpha_default: float = ALPHA_DEFAULT  # stylization strength at inference when none is given (the Stylizer reads it)
    decoder_film: bool = False  # (ours) the style code also FiLM-modulates every decoder residual block (film.py)
    film_hidden: int = 128  # hidden width of the FiLM head (ours)
    decoder_tune: bool = False  # (ours) the style stage also fine-tunes its own copy of the decoder (tuned.py)


@dataclass(frozen=True)
class AugmentConfig:
    """Style-stage augmentations that keep the style label (ours; the paper uses none). Off by default."""

    mirror_p: float = 0.0  # probability a row's content (with its targets and content label) is mirrored L/R,
    #                        and, drawn independently, that its reference is
    ref_speed: float = 0.0  # the reference plays at a speed drawn uniformly in [1 - ref_speed, 1 + ref_speed]


@dataclass(frozen=True)
class LossConfig:
    w_rec_code: float = 0.5  # L_rec = |x_hat - x*|_1 + w_rec_code |c' - E(x*)|_1
    w_supcon: float = 0.15  # supervised contrastive loss on s_g
    supcon_tau: float = 0.1  # its temperature
    w_content: float = 0.05  # content-classifier cross-entropy on x_hat
    w_style: float = 0.05  # style-classifier (A) guidance cross-entropy on x_hat, after the ramp
    style_ramp_epochs: float = 3.0  # w_style ramps linearly from 0 over this many epochs
    w_bone: float = 0.05  # L_bone, MSE of the 21 bone lengths in cm^2 (ours: the paper gives no weight)
    w_dir: float = 0.5  # L_dir, 1 - cos(neutral->output, neutral->target) in bone-length space
    w_mag: float = 0.25  # L_mag, |ratio of those magnitudes - 1| ** gamma
    mag_gamma: float = 1.5  # exponent of L_mag
    min_shape_delta: float = 0.002  # metres: L_dir/L_mag skip bodies closer than this to neutral (ours)
    w_plain: float = 1.0  # (ours, decoder_tune only) L1 of the tuned decoder's alpha-0 output against x_plain
    w_foot: float = 0.0  # (ours) L_foot: the output's feet do not slide while its own contacts claim the floor
    w_root: float = 0.0  # (ours) L_root: the output's root velocity and yaw rate held to the target's (m/s, rad/s)


@dataclass(frozen=True)
class OptimConfig:
    lr: float = 1.5e-5  # peak learning rate
    betas: tuple[float, float] = (0.9, 0.99)  # AdamW betas
    weight_decay: float = 1e-4  # AdamW weight decay
    lr_mult_routing_fusion: float = 5.0  # multiplier for the routing MLP f_j and the fusion MLP
    lr_mult_decoder: float = 0.2  # (ours, mpsm.decoder_tune) multiplier for the style stage's tuned decoder
    warmup_steps: int = 50  # linear warm-up from 0
    lr_min: float = 1e-6  # cosine floor
    batch_size: int = 24
    grad_clip: float = 5.0  # max global gradient norm
    epochs: int = 100  # training length (ours; the cosine runs over epochs * steps per epoch)
    amp: bool = True  # mixed precision (bfloat16 autocast) when on CUDA; never on CPU


@dataclass(frozen=True)
class AlignmentConfig:
    """Guo22-like text-motion alignment model (a trained evaluator; its sizes are Guo et al.'s)."""

    movement_channels: int = 512  # movement conv encoder width (2 stride-2 convs, k4)
    gru_hidden: int = 1024  # bidirectional GRU hidden size
    embed_dim: int = 512  # shared text-motion space
    text_dim: int = 384  # sentence-encoder output (all-MiniLM-L6-v2)
    text_hidden: int = 512  # hidden width of the text projection
    dropout: float = 0.2
    temperature: float = 0.07  # InfoNCE temperature
    seed: int = 11


@dataclass(frozen=True)
class TransformerClassifierConfig:
    """Style classifier A, SMooDi's: Linear(263 -> d), learned tokens, Transformer encoder."""

    d_model: int = 256
    layers: int = 6
    heads: int = 4
    ff: int = 1024  # feed-forward width (ours: 4 * d_model)
    num_tokens: int = 1  # learned class tokens prepended; logits from their mean
    dropout: float = 0.1
    seed: int = 21


@dataclass(frozen=True)
class ConvClassifierConfig:
    """Independent classifiers (style B, content): 1D-conv blocks with attention pooling."""

    channels: tuple[int, ...] = (128, 256, 256)  # one block each: Conv1d k5 + GroupNorm + SiLU, stride 2
    kernel: int = 5
    dropout: float = 0.2
    seed: int = 31


@dataclass(frozen=True)
class ModelConfig:
    name: str = "paper"
    seed: int = 0  # style-branch initialisation seed
    num_styles: int = len(STYLES)  # merged style labels (motion.labels.STYLES)
    num_contents: int = len(CONTENTS)  # merged content labels (motion.labels.CONTENTS)
    window: int = CHUNK  # frames per training/evaluation window (T), divisible by 2**down_t
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    style_encoder: StyleEncoderConfig = field(default_factory=StyleEncoderConfig)
    routing: RoutingConfig = field(default_factory=RoutingConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    mpsm: MPSMConfig = field(default_factory=MPSMConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    style_optim: OptimConfig = field(default_factory=OptimConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)  # style-stage augmentations (ours)
    # Backbone and auxiliary stages (ours: T2M-GPT-like settings, the paper trains neither).
    backbone_optim: OptimConfig = field(
        default_factory=lambda: OptimConfig(lr=2e-4, warmup_steps=1000, lr_min=1e-5, batch_size=64,
                                            lr_mult_routing_fusion=1.0, weight_decay=0.0, epochs=200)
    )
    aux_optim: OptimConfig = field(
        default_factory=lambda: OptimConfig(lr=1e-4, warmup_steps=200, lr_min=1e-6, batch_size=64,
                                            lr_mult_routing_fusion=1.0, weight_decay=1e-4, epochs=100)
    )
    alignment: AlignmentConfig = field(default_factory=AlignmentConfig)
    style_clf_a: TransformerClassifierConfig = field(default_factory=TransformerClassifierConfig)
    style_clf_b: ConvClassifierConfig = field(default_factory=ConvClassifierConfig)
    content_clf: ConvClassifierConfig = field(default_factory=lambda: ConvClassifierConfig(seed=41))

    def __post_init__(self) -> None:
        validate(self)

    @property
    def style_dim(self) -> int:
        return self.style_encoder.style_dim

    @property
    def downsample(self) -> int:
        return self.backbone.stride_t**self.backbone.down_t

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        return from_dict(cls, data)


def validate(cfg: ModelConfig) -> None:
    """Raise ``ConfigError`` for values that cannot build a working model."""
    b = cfg.backbone
    if b.padding not in ("same", "causal"):
        raise ConfigError(f"backbone.padding must be 'same' or 'causal', got {b.padding!r}")
    if b.activation not in ("relu", "silu", "gelu"):
        raise ConfigError(f"backbone.activation must be relu, silu or gelu, got {b.activation!r}")
    if any(level < 2 for level in b.fsq.levels):
        raise ConfigError(f"backbone.fsq.levels must all be >= 2, got {b.fsq.levels}")
    if cfg.window % cfg.downsample:
        raise ConfigError(f"window {cfg.window} is not divisible by the downsampling {cfg.downsample}")
    if not 0 < cfg.routing.k <= NUM_JOINTS:
        raise ConfigError(f"routing.k must be in 1..{NUM_JOINTS}, got {cfg.routing.k}")
    if cfg.mpsm.injection not in INJECTIONS:
        raise ConfigError(f"mpsm.injection must be one of {', '.join(INJECTIONS)}, got {cfg.mpsm.injection!r}")
    if cfg.routing.kin_dim != 12:
        raise ConfigError("routing.kin_dim is fixed at 12 (3 position + 6 rotation + 3 velocity channels)")
    for c in cfg.style_encoder.channels:
        if c % cfg.style_encoder.groups:
            raise ConfigError(f"style_encoder.channels {c} not divisible by groups {cfg.style_encoder.groups}")
    if cfg.style_clf_a.d_model % cfg.style_clf_a.heads:
        raise ConfigError("style_clf_a.d_model must be divisible by style_clf_a.heads")
    if not 0.0 <= cfg.style_encoder.dropout_p <= 1.0:
        raise ConfigError(f"style_encoder.dropout_p must be in [0, 1], got {cfg.style_encoder.dropout_p}")
    if not 0.0 <= cfg.augment.mirror_p <= 1.0:
        raise ConfigError(f"augment.mirror_p must be in [0, 1], got {cfg.augment.mirror_p}")
    if not 0.0 <= cfg.augment.ref_speed <= 0.5:
        raise ConfigError(f"augment.ref_speed must be in [0, 0.5], got {cfg.augment.ref_speed}")


# ------------------------------------------------------------------------ dict (de)serialisation

def to_dict(cfg: Any) -> dict[str, Any]:
    """Nested plain dict (tuples become lists), JSON-serialisable."""
    out: dict[str, Any] = {}
    for f in fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            out[f.name] = to_dict(v)
        elif isinstance(v, tuple):
            out[f.name] = list(v)
        else:
            out[f.name] = v
    return out


def _coerce(tp: Any, value: Any, path: str) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType) and type(None) in typing.get_args(tp):  # ``X | None``
        if value is None:
            return None
        rest = [a for a in typing.get_args(tp) if a is not type(None)]
        return _coerce(rest[0], value, path) if len(rest) == 1 else value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"config key {path!r} must be a list, got {type(value).__name__}")
        args = typing.get_args(tp)
        elem = args[0] if args else Any
        return tuple(_coerce(elem, v, path) for v in value)
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if tp in (int, float, str, bool) and not isinstance(value, tp):
        raise ConfigError(f"config key {path!r} must be {tp.__name__}, got {value!r}")
    if tp is int and isinstance(value, bool):
        raise ConfigError(f"config key {path!r} must be int, got {value!r}")
    return value


def from_dict(cls: type, data: dict[str, Any], path: str = "") -> Any:
    """Build ``cls`` from a (possibly partial) nested dict; unknown keys raise ``ConfigError``."""
    if not isinstance(data, dict):
        raise ConfigError(f"config section {path or '<root>'!r} must be a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        where = f" in {path!r}" if path else ""
        raise ConfigError(
            f"unknown config key(s){where}: {', '.join(unknown)}",
            hint=f"known keys{where}: {', '.join(sorted(known))}",
        )
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        tp = hints[name]
        sub = f"{path}.{name}" if path else name
        if dataclasses.is_dataclass(tp):
            kwargs[name] = from_dict(tp, value, sub)
        else:
            kwargs[name] = _coerce(tp, value, sub)
    return cls(**kwargs)


def override(cfg: Any, assignments: list[str], flag: str = "--set") -> Any:
    """``cfg`` (any config dataclass) with ``section.key=value`` overrides applied (values parsed as JSON, else
    taken as strings). Unknown sections or keys and ill-typed values raise ``ConfigError`` (``from_dict``)."""
    if not assignments:
        return cfg
    data = to_dict(cfg)
    for item in assignments:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"{flag} {item!r} is not KEY=VALUE", "e.g. --set loss.w_style=0.5")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        node = data
        *path, last = key.split(".")
        for part in path:
            if not isinstance(node.get(part), dict):
                raise ConfigError(f"{flag} {key}: no config section {part!r}", f"see {type(cfg).__name__}")
            node = node[part]
        if last not in node:
            raise ConfigError(f"{flag} {key}: unknown key {last!r}", f"known: {', '.join(sorted(node))}")
        node[last] = value
    return from_dict(type(cfg), data)


def diff(a: Any, b: Any, path: str = "") -> list[str]:
    """Human-readable differences between two configs: ``'backbone.width: 512 != 128'``."""
    da = a if isinstance(a, dict) else to_dict(a)
    db = b if isinstance(b, dict) else to_dict(b)
    out: list[str] = []
    for key in sorted(set(da) | set(db)):
        sub = f"{path}.{key}" if path else key
        if key not in da:
            out.append(f"{sub}: missing != {db[key]!r}")
        elif key not in db:
            out.append(f"{sub}: {da[key]!r} != missing")
        elif isinstance(da[key], dict) and isinstance(db[key], dict):
            out.extend(diff(da[key], db[key], sub))
        elif da[key] != db[key]:
            out.append(f"{sub}: {da[key]!r} != {db[key]!r}")
    return out


# ---------------------------------------------------------------------------- named configurations

PAPER = ModelConfig()

SMALL = ModelConfig(
    name="small",
    # 8 FSQ dimensions instead of the paper's 4 (ours, measured: the plain reconstruction keeps the performer's
    # style and is 12 mm closer, docs/model.md; FSQ learns no codebook, so the width costs nothing at run time)
    backbone=BackboneConfig(width=128, fsq=FSQConfig(levels=(8, 8, 8, 8, 5, 5, 5, 5))),
    style_encoder=StyleEncoderConfig(channels=(32, 64, 128), mlp_hidden=128, style_dim=128),
    routing=RoutingConfig(hidden=64, joint_dim=64),
    fusion=FusionConfig(hidden=128),
    mpsm=MPSMConfig(gate_channels=(128, 64)),
    style_optim=replace(OptimConfig(), lr=1e-4, epochs=30),  # fewer steps on CPU: higher peak lr (ours)
    alignment=AlignmentConfig(movement_channels=128, gru_hidden=128, embed_dim=256, text_hidden=256),
    style_clf_a=TransformerClassifierConfig(d_model=128, ff=256),
    style_clf_b=ConvClassifierConfig(channels=(64, 128, 128)),
    content_clf=ConvClassifierConfig(channels=(64, 128, 128), seed=41),
)

CONFIGS: dict[str, ModelConfig] = {"paper": PAPER, "small": SMALL}
DEFAULT = "small"


def get_config(name: str = DEFAULT) -> ModelConfig:
    """A named configuration (``paper`` or ``small``)."""
    try:
        return CONFIGS[name]
    except KeyError:
        raise ConfigError(f"unknown model configuration {name!r}", hint=f"use one of {', '.join(CONFIGS)}") from None
