"""The ``morphostyle body`` command and skeleton-to-shape fitting (CC_Base rig of the CMU data)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from morphostyle.cli import main
from morphostyle.motion.body.describe import MEASUREMENT_TEMPLATES, describe, describe_all
from morphostyle.motion.body.presets import preset
from morphostyle.motion.body.shape_fit import fit_bone_lengths, fit_bvh, fit_measurements
from morphostyle.motion.body.shape_model import ShapeModel, measurements_for

CMU = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "cmu-iclone" / "bvh.zip"


def test_describe_templates():
    assert len(MEASUREMENT_TEMPLATES) >= 10
    texts = describe_all("tall")
    assert all("{" not in t for t in texts) and "190 cm" in texts[0]
    assert "child" in describe("child", kind="qualitative")
    assert "tall" in describe("tall", kind="qualitative")
    assert "heavy" in describe("heavy", kind="qualitative")


def test_fit_recovers_a_known_body_and_measurements():
    sk = ShapeModel.load().bone_lengths(preset("short"))[0]
    fit = fit_bone_lengths(sk)
    assert fit.rms < 1e-3
    beta = fit_measurements({"height": 1.80, "mass": 80.0}, {"gender": 0.0})
    m = measurements_for(beta)
    assert abs(m["height"] - 1.80) < 0.005 and abs(m["mass"] - 80.0) < 1.0


@pytest.mark.skipif(not CMU.exists(), reason=f"CMU iClone data not found at {CMU}")
def test_fit_cc_base_rig(capsys):
    fit = fit_bvh(f"{CMU}::001/001_01.bvh")
    assert fit.rms < 0.06  # rig maps place spine and collars differently; limbs fit closely
    limbs = [4, 5, 7, 8, 18, 19, 20, 21]
    assert np.abs(fit.residual[limbs]).mean() < 0.035
    assert 1.6 < measurements_for(fit.beta)["height"] < 2.0
    assert main(["body", "fit-skeleton", f"{CMU}::001/001_01.bvh"]) == 0
    assert "rms residual" in capsys.readouterr().out


def test_cli_presets_describe_and_errors(capsys):
    assert main(["body", "presets"]) == 0
    out = capsys.readouterr().out
    assert "child" in out and "elderly" in out
    assert main(["body", "describe", "0.5,0.8,0.5,0.5,0.4,0.5"]) == 0
    assert main(["body", "describe", "giant"]) == 1
    assert "unknown body preset" in capsys.readouterr().err
