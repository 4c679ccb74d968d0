"""ONNX export of the shipped model: onnxruntime matches torch on a real clip at T = 64 and 196, alpha = 0
is the plain reconstruction, the CLI writes the graph and its sidecars, bad arguments are typed errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from safetensors.numpy import load_file

from morphostyle.cli import build_parser, main
from morphostyle.errors import ConfigError, DataError
from morphostyle.model.checkpoint import WEIGHTS_DIR
from morphostyle.model.infer.onnx_export import FORMAT, export_onnx, sidecar_paths
from morphostyle.model.infer.stylizer import Stylizer
from morphostyle.motion import features as F
from morphostyle.motion.body.presets import preset
from morphostyle.motion.convert import load_canonical
from morphostyle.paths import data_root

TOL = 1e-4  # max abs error of onnxruntime against torch, normalised features
CLIP = ("bandai-namco", "dataset-1", "data.zip")
MEMBER = "data/dataset-1_kick_normal_001.bvh"  # 11.9 s: 238 feature rows at 20 fps, enough for T = 196


@pytest.fixture(scope="module")
def st() -> Stylizer:
    torch.set_num_threads(2)
    return Stylizer.load(WEIGHTS_DIR)


@pytest.fixture(scope="module")
def exports(st, tmp_path_factory) -> dict[int, Path]:
    """T = 64 through the API, T = 196 through the CLI (each export takes a few seconds)."""
    folder = tmp_path_factory.mktemp("onnx")
    small = export_onnx(folder / "t64.onnx", frames=64, stylizer=st)
    assert small.model.is_file() and small.frames == 64
    assert main(["export-onnx", "-o", str(folder / "model.onnx")]) == 0
    return {64: small.model, 196: folder / "model.onnx"}


@pytest.fixture(scope="module")
def real_features(st) -> np.ndarray:
    archive = data_root().joinpath(*CLIP)
    if not archive.is_file():
        pytest.skip(f"real motion data not found at {archive} (set MORPHOSTYLE_DATA)")
    positions = load_canonical(f"{archive}::{MEMBER}").positions  # (T + 1, 22, 3)
    feats = F.extract_features(positions).astype(np.float32)  # (T, 263)
    assert len(feats) >= 196
    return feats


def _inputs(st: Stylizer, feats: np.ndarray, frames: int) -> dict[str, np.ndarray]:
    """Two rows: the real clip's first ``frames`` rows, two presets, two bodies, two strengths."""
    x = st.normalize(feats[:frames]).numpy()  # (T, 263)
    return {"x": np.stack([x, x]),  # (2, T, 263)
            "style": torch.stack([st.presets["elderly"], st.presets["proud"]]).numpy(),  # (2, S)
            "beta": np.stack([preset("child"), preset("tall")]).astype(np.float32),  # (2, 6)
            "alpha": np.array([0.5, 1.5], np.float32)}  # (2,)


def _session(path: Path) -> ort.InferenceSession:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 2
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


@pytest.mark.parametrize("frames", [64, 196])
def test_onnxruntime_matches_torch_on_a_real_clip(st, exports, real_features, frames):
    feed = _inputs(st, real_features, frames)
    sess = _session(exports[frames])
    assert [i.name for i in sess.get_inputs()] == ["x", "style", "beta", "alpha"]
    assert [o.name for o in sess.get_outputs()] == ["x_hat"]
    out = sess.run(None, feed)[0]  # (2, T, 263)
    with torch.no_grad():
        ref = st.model.stylize(*(torch.from_numpy(feed[k]) for k in ("x", "style", "beta", "alpha")))[0].numpy()
    assert out.shape == ref.shape == (2, frames, 263)
    err = float(np.abs(out - ref).max())
    print(f"onnxruntime vs torch, {MEMBER}, T = {frames}, alpha 0.5 / 1.5: max abs error {err:.3g}")
    assert err < TOL, f"onnxruntime vs torch at T = {frames}: max abs {err:.3g}"
    # batch 1 through the dynamic batch axis gives the same row
    one = sess.run(None, {k: v[1:] for k, v in feed.items()})[0]
    assert float(np.abs(one[0] - ref[1]).max()) < TOL


@pytest.mark.parametrize("frames", [64, 196])
def test_alpha_zero_is_the_plain_reconstruction(st, exports, real_features, frames):
    feed = _inputs(st, real_features, frames)
    feed["alpha"] = np.zeros(2, np.float32)
    out = _session(exports[frames]).run(None, feed)[0]
    with torch.no_grad():
        plain = st.model.reconstruct(torch.from_numpy(feed["x"]), torch.from_numpy(feed["beta"])).numpy()
        styled = st.model.stylize(torch.from_numpy(feed["x"]), torch.from_numpy(feed["style"]),
                                  torch.from_numpy(feed["beta"]), 1.0)[0].numpy()
    err = float(np.abs(out - plain).max())
    print(f"onnxruntime alpha 0 vs torch reconstruct, T = {frames}: max abs error {err:.3g}")
    assert err < TOL
    assert float(np.abs(styled - plain).max()) > 1e-2  # the style does change the output


def test_cli_writes_the_graph_and_its_sidecars(st, exports):
    path = exports[196]
    meta_path, presets_path = sidecar_paths(path)
    assert meta_path.name == "model.json" and presets_path.name == "model.presets.json"
    model = onnx.load(str(path))
    onnx.checker.check_model(model)
    props = {p.key: p.value for p in model.metadata_props}
    assert props["morphostyle.format"] == FORMAT and props["morphostyle.frames"] == "196"
    assert props["morphostyle.checkpoint"] == st.checkpoint_id
    assert not list(path.parent.glob("*.data"))  # self-contained, no external data file
    meta = json.loads(meta_path.read_text())
    assert meta["frames"] == 196 and meta["opset"] == 18 and meta["feature_dim"] == 263 and meta["beta_dim"] == 6
    assert meta["inputs"]["x"] == ["batch", 196, 263] and meta["outputs"]["x_hat"] == ["batch", 196, 263]
    np.testing.assert_array_equal(np.float32(meta["feat_mean"]), st.model.backbone.feat_mean.numpy())
    np.testing.assert_array_equal(np.float32(meta["feat_std"]), st.model.backbone.feat_std.numpy())
    shipped = load_file(str(WEIGHTS_DIR / "presets.safetensors"))
    shipped.pop("__mean__")
    shipped.pop("__std__")
    presets = json.loads(presets_path.read_text())
    assert set(presets) == set(shipped) == set(meta["style_presets"])
    for name, code in shipped.items():
        np.testing.assert_array_equal(np.float32(presets[name]), code)


def test_bad_arguments_are_typed_errors(tmp_path, capsys):
    with pytest.raises(ConfigError, match="multiple of 4"):
        export_onnx(tmp_path / "m.onnx", frames=63)
    with pytest.raises(ConfigError, match="multiple of 4"):
        export_onnx(tmp_path / "m.onnx", frames=0)
    with pytest.raises(ConfigError, match="--opset"):
        export_onnx(tmp_path / "m.onnx", opset=17)
    with pytest.raises(ConfigError, match=r"\.onnx"):
        export_onnx(tmp_path / "m.txt")
    with pytest.raises(DataError, match="does not exist"):
        export_onnx(tmp_path / "nowhere" / "m.onnx")
    with pytest.raises(DataError, match="not found"):
        export_onnx(tmp_path / "m.onnx", weights=tmp_path / "no-weights")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="style.safetensors"):
        export_onnx(tmp_path / "m.onnx", weights=tmp_path / "empty")
    assert main(["export-onnx", "-o", str(tmp_path / "m.onnx"), "--frames", "30"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("morphostyle: error: --frames must be a positive multiple of 4") and "Traceback" not in err
    assert not list(tmp_path.glob("m.*"))


def test_help_explains_inputs_and_normalisation():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    text = sub.choices["export-onnx"].format_help()
    for word in ("--frames", "--opset", "--weights", "feat_mean", "feat_std", "x_hat", "presets.json"):
        assert word in text
