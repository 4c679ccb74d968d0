"""ONNX export of the MorphoStyle generator for game runtimes (``morphostyle export-onnx``).

What is exported: the frozen backbone (encoder, FSQ, shape-conditioned decoder) and the style branch's
injection (MPSM, and the decoder FiLM when the checkpoint has one) as one ONNX graph computing
``MorphoStyle.stylize(x, style, beta, alpha)[0]`` for one fixed window of ``frames`` feature rows
(default 196, a positive multiple of the backbone's downsampling 4). The style *encoder* is not in
the graph: a runtime picks a style code from the presets sidecar (or computes one in Python with
``Stylizer.style_code`` from a reference clip).

Graph inputs and output (float32; the batch ``B`` is dynamic, ``T = frames`` is fixed)::

    x      (B, T, 263)  normalised content features: x = (features - feat_mean) / feat_std
    style  (B, S)       a style code (S = 128 for the shipped model), e.g. a preset
    beta   (B, 6)       target body: Anny phenotype (gender, age, muscle, weight, height, proportions)
    alpha  (B,)         stylisation strength, in [0, 2] (0.5 the default; 0 the plain reconstruction)
    x_hat  (B, T, 263)  normalised stylised features on the body: features = x_hat * feat_std + feat_mean

The 263 channels are HumanML3D's features of canonical motion (``motion/features.py``: 22 joints,
Y up, +Z forward, metres, 20 fps; T feature rows come from T + 1 frames of joint positions). alpha is
a tensor in the graph, so the general MPSM / FiLM path is traced (``c + alpha * g * r(s)``): alpha = 0
gives the plain reconstruction up to float rounding, not through the Python fast path. Windows longer
than T are cut and cross-faded by the caller (as ``Stylizer.stylize_features`` does); a shorter one
is edge-padded to T and cropped back.

Beside ``NAME.onnx`` the exporter writes two JSON sidecars:

* ``NAME.json``: format tag, checkpoint id, opset, shapes, conventions, and the backbone's
  normalisation buffers ``feat_mean`` and ``feat_std`` (263 values each), so a runtime can
  normalise content and denormalise the output without Python;
* ``NAME.presets.json``: ``{style name: [S floats]}``, the style presets of ``presets.safetensors``.

The ONNX file is self-contained (no external data file) and carries the checkpoint id, the window
length and the sidecar names in its metadata properties. The dynamo exporter of ``torch.onnx``
(with ``onnxscript``) is used; it emits opset 18 or later.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from morphostyle.canonical import ALPHA_DEFAULT, ALPHA_MAX, BETA_DIM, CHUNK, FEATURE_DIM, FPS
from morphostyle.errors import ConfigError, DataError

FORMAT = "morphostyle-onnx/1"
DEFAULT_OPSET = 18  # the lowest opset the dynamo exporter implements
MIN_OPSET = 18
INPUT_NAMES = ("x", "style", "beta", "alpha")
OUTPUT_NAMES = ("x_hat",)


@dataclass(frozen=True)
class OnnxExport:
    """What ``export_onnx`` wrote."""

    model: Path  # NAME.onnx
    metadata: Path  # NAME.json: shapes, conventions, feat_mean / feat_std
    presets: Path  # NAME.presets.json: style name -> code (S,)
    frames: int
    opset: int
    checkpoint_id: str


def sidecar_paths(output: Path | str) -> tuple[Path, Path]:
    """``NAME.onnx`` -> (``NAME.json``, ``NAME.presets.json``)."""
    out = Path(output)
    return out.with_suffix(".json"), out.with_suffix(".presets.json")


def max_opset() -> int:
    """The newest opset the installed ``onnx`` knows."""
    onnx = _require_onnx()
    return int(onnx.defs.onnx_opset_version())


def _require_onnx():
    try:
        import onnx
        import onnxscript  # noqa: F401  (the dynamo exporter's translator)
    except ImportError as err:
        raise ConfigError(f"ONNX export needs the packages onnx and onnxscript ({err})",
                          "install the dev extra: pip install -e '.[dev]'") from err
    return onnx


def check_arguments(output: Path | str, frames: int, opset: int, downsample: int = 4) -> Path:
    """ConfigError / DataError for a bad output path, window length or opset; returns the output path."""
    out = Path(output)
    if out.suffix.lower() != ".onnx":
        raise ConfigError(f"output {out} must end in .onnx", "pass e.g. -o model.onnx")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise DataError(f"cannot write {out}: folder {parent} does not exist", "create the folder first")
    if not os.access(parent, os.W_OK) or (out.exists() and (out.is_dir() or not os.access(out, os.W_OK))):
        raise DataError(f"cannot write {out}: permission denied or not a file")
    if isinstance(frames, bool) or not isinstance(frames, int) or frames <= 0 or frames % downsample:
        raise ConfigError(f"--frames must be a positive multiple of {downsample}, got {frames}",
                          f"use the model's window {CHUNK} or another multiple of {downsample}")
    top = max_opset()
    if isinstance(opset, bool) or not isinstance(opset, int) or not MIN_OPSET <= opset <= top:
        raise ConfigError(f"--opset must be in [{MIN_OPSET}, {top}], got {opset}",
                          f"the dynamo exporter emits opset {MIN_OPSET} or later; the default is {DEFAULT_OPSET}")
    return out


def _check_weights(weights: Path) -> None:
    from morphostyle.model.infer.stylizer import Stylizer

    if not weights.is_dir():
        raise DataError(f"weights folder {weights} not found",
                        "pass --weights a folder with style.safetensors and presets.safetensors "
                        "(default: the shipped model/weights)")
    missing = [n for n in ("style.safetensors", "presets.safetensors") if not (weights / n).is_file()]
    missing += [n for n in ("backbone.safetensors", "alignment.safetensors")
                if not Stylizer.resolve_checkpoint(weights, n).is_file()]
    if missing:
        raise DataError(f"no trained checkpoints in {weights}: missing {', '.join(missing)}",
                        "train them with 'morphostyle train backbone|aux|style' or pass --weights the shipped "
                        "model/weights")


def graph_module(model):
    """The exported function as a module: (x, style, beta, alpha) -> x_hat = ``model.stylize(...)[0]``."""
    from torch import Tensor, nn

    class StylizeGraph(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.model = model

        def forward(self, x: Tensor, style: Tensor, beta: Tensor, alpha: Tensor) -> Tensor:
            # x (B, T, 263), style (B, S), beta (B, 6), alpha (B,) -> x_hat (B, T, 263)
            return self.model.stylize(x, style, beta, alpha)[0]

    return StylizeGraph().eval()


def metadata(stylizer, frames: int, opset: int, output: Path) -> dict:
    """The ``NAME.json`` sidecar: shapes, conventions and the normalisation buffers."""
    model = stylizer.model
    s_dim = int(model.cfg.style_dim)
    _, presets = sidecar_paths(output)
    return {
        "format": FORMAT,
        "onnx": output.name,
        "presets": presets.name,
        "checkpoint": stylizer.checkpoint_id,
        "config": model.cfg.name,
        "opset": opset,
        "frames": frames,
        "feature_dim": FEATURE_DIM,
        "style_dim": s_dim,
        "beta_dim": BETA_DIM,
        "fps": FPS,
        "alpha_default": ALPHA_DEFAULT,
        "alpha_max": ALPHA_MAX,
        "inputs": {"x": ["batch", frames, FEATURE_DIM], "style": ["batch", s_dim], "beta": ["batch", BETA_DIM],
                   "alpha": ["batch"]},
        "outputs": {"x_hat": ["batch", frames, FEATURE_DIM]},
        "normalisation": "x = (features - feat_mean) / feat_std; features = x_hat * feat_std + feat_mean",
        "conventions": "HumanML3D 263 features of the 22-joint canonical skeleton; Y up, +Z forward, metres, "
                       "20 fps; beta = Anny (gender, age, muscle, weight, height, proportions)",
        "style_presets": list(stylizer.presets),
        "feat_mean": [float(v) for v in model.backbone.feat_mean.detach().cpu().numpy()],
        "feat_std": [float(v) for v in model.backbone.feat_std.detach().cpu().numpy()],
    }


def _write_json(path: Path, obj: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(json.dumps(obj, indent=1) + "\n", encoding="utf-8")
        os.replace(tmp, path)
    except OSError as err:
        raise DataError(f"cannot write {path}: {err.strerror or err}") from err


def export_onnx(output: Path | str, weights: Path | str | None = None, frames: int = CHUNK,
                opset: int = DEFAULT_OPSET, stylizer=None) -> OnnxExport:
    """Write ``output`` (.onnx) and its two sidecars for the checkpoints in ``weights`` (see the module docstring).

    ``stylizer`` (a loaded ``Stylizer``) replaces ``weights`` when given. The graph is checked with
    ``onnx.checker`` after writing.
    """
    out = check_arguments(output, frames, opset)
    onnx = _require_onnx()
    import contextlib
    import io
    import logging
    import warnings

    import torch

    from morphostyle.model.checkpoint import WEIGHTS_DIR
    from morphostyle.model.infer.stylizer import Stylizer

    if stylizer is None:
        folder = Path(weights) if weights is not None else WEIGHTS_DIR
        _check_weights(folder)
        stylizer = Stylizer.load(folder)
    model = stylizer.model.eval()
    device = next(model.parameters()).device  # the graph is traced where the model is; the ONNX file is device-free
    down = model.cfg.downsample
    if frames % down:
        raise ConfigError(f"--frames must be a multiple of {down} for this backbone, got {frames}")
    s_dim = int(model.cfg.style_dim)
    graph = graph_module(model)
    b = 2  # example batch; the batch axis is exported as dynamic
    gen = torch.Generator().manual_seed(0)
    example = tuple(t.to(device) for t in (
        torch.randn(b, frames, FEATURE_DIM, generator=gen),  # (B, T, 263)
        torch.randn(b, s_dim, generator=gen),  # (B, S)
        torch.zeros(b, BETA_DIM),  # (B, 6)
        torch.full((b,), ALPHA_DEFAULT)))  # (B,)
    batch = torch.export.Dim("batch", min=1, max=4096)
    dynamic = {name: {0: batch} for name in INPUT_NAMES}
    tmp = out.with_name(out.name + ".tmp")
    log = logging.getLogger("torch.onnx")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        with contextlib.redirect_stdout(io.StringIO()), torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # torch.export's own deprecations
            warnings.filterwarnings("ignore", message="# The axis name")  # the four inputs share one batch axis
            program = torch.onnx.export(graph, example, None, input_names=list(INPUT_NAMES),
                                        output_names=list(OUTPUT_NAMES), opset_version=opset, dynamo=True,
                                        external_data=False, dynamic_shapes=dynamic, verbose=False)
    finally:
        log.setLevel(level)
    props = {"morphostyle.format": FORMAT, "morphostyle.checkpoint": stylizer.checkpoint_id,
             "morphostyle.frames": str(frames), "morphostyle.metadata": sidecar_paths(out)[0].name,
             "morphostyle.presets": sidecar_paths(out)[1].name}
    program.model.metadata_props.update(props)
    program.model.doc_string = (f"MorphoStyle stylize: x (B, {frames}, 263) normalised features, style (B, {s_dim}),"
                                f" beta (B, 6), alpha (B,) -> x_hat (B, {frames}, 263);"
                                f" see {props['morphostyle.metadata']}")
    try:
        program.save(str(tmp), external_data=False)
        os.replace(tmp, out)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise DataError(f"cannot write {out}: {err.strerror or err}") from err
    onnx.checker.check_model(str(out))
    written = onnx.load(str(out))
    opset = next(o.version for o in written.opset_import if o.domain in ("", "ai.onnx"))  # as written
    meta_path, presets_path = sidecar_paths(out)
    _write_json(meta_path, metadata(stylizer, frames, opset, out))
    presets = {name: [float(v) for v in code.detach().cpu().numpy()] for name, code in stylizer.presets.items()}
    _write_json(presets_path, presets)
    return OnnxExport(out, meta_path, presets_path, frames, opset, stylizer.checkpoint_id)


# ------------------------------------------------------------------------------------ command


def export_command(args) -> int:
    import torch

    torch.set_num_threads(max(1, args.threads))
    res = export_onnx(args.output, args.weights, args.frames, args.opset)
    print(f"wrote {res.model} (opset {res.opset}, {res.frames} frames, checkpoint {res.checkpoint_id}), "
          f"{res.metadata} and {res.presets}")
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "export-onnx", help="export the stylisation model as one ONNX graph for game runtimes",
        description="Export the backbone and style branch as one ONNX graph for a fixed window: inputs x "
                    "(B, T, 263) normalised content features, style (B, S) a style code, beta (B, 6) the body, "
                    "alpha (B,) the strength in [0, 2]; output x_hat (B, T, 263) normalised features. Also "
                    "writes NAME.json (shapes, conventions and the feat_mean / feat_std to normalise with: "
                    "x = (features - feat_mean) / feat_std, features = x_hat * feat_std + feat_mean) and "
                    "NAME.presets.json (style name -> code).")
    p.add_argument("-o", "--output", required=True, help="output .onnx file (sidecars are written beside it)")
    p.add_argument("--weights", default=None, help="checkpoint folder (default: the shipped model/weights)")
    p.add_argument("--frames", type=int, default=CHUNK,
                   help=f"window length T in feature rows, a positive multiple of 4 (default {CHUNK})")
    p.add_argument("--opset", type=int, default=DEFAULT_OPSET,
                   help=f"ONNX opset, {MIN_OPSET} or later (default {DEFAULT_OPSET})")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    p.set_defaults(func=export_command)
