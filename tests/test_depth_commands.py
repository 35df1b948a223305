"""The track-depth and synth-depth commands, in process: outputs, the .blend bake, bad input."""

import json

import numpy as np
import pytest

from addon.body.calibration_io import write_calibration
from addon.body.cameras import CameraRig
from addon.tracking.synth import upper_body_camera
from headless_runner.cli import main

pytest.importorskip("moderngl")


@pytest.mark.slow
@pytest.mark.bpy
def test_synth_depth_and_track_depth_commands(tmp_path, capsys):
    take = tmp_path / "take"
    assert main(["synth-depth", "--out", str(take), "--actions", "arm_circles:3,wave:4"]) == 0
    assert len(list((take / "depth").glob("*.png"))) == 7
    out = tmp_path / "track"
    assert main(["track-depth", "--synth", str(take), "--out", str(out), "--particles", "40,30,30", "--no-lengths",
                 "--no-blend"]) == 0
    for name in ("joints.csv", "joints.json", "spread.csv", "summary.json", "track.npz", "depth.json"):
        assert (out / name).exists(), name
    depth = json.loads((out / "depth.json").read_text())
    assert depth["init_frame"] == 0 and depth["upper_body_error_mm"]["mean"] < 60
    assert len((out / "joints.csv").read_text().splitlines()) == 8
    assert "frames/s" in capsys.readouterr().out


@pytest.mark.slow
@pytest.mark.bpy
def test_track_depth_bakes_a_blend(tmp_path):
    pytest.importorskip("bpy")
    take = tmp_path / "take"
    assert main(["synth-depth", "--out", str(take), "--actions", "arm_circles:3"]) == 0
    out = tmp_path / "track"
    assert main(["track-depth", "--synth", str(take), "--out", str(out), "--particles", "30,20,20",
                 "--no-lengths"]) == 0
    assert (out / "track.blend").stat().st_size > 0


@pytest.mark.bpy
def test_track_depth_refuses_bad_input(tmp_path, capsys):
    camera = upper_body_camera()
    write_calibration(tmp_path / "two.yml", CameraRig([camera, upper_body_camera(name="b")]), "opencv-yaml")
    write_calibration(tmp_path / "one.yml", CameraRig([camera]), "opencv-yaml")
    frames = tmp_path / "frames"
    frames.mkdir()
    np.save(frames / "000001.npy", np.full((120, 160), 250.0))  # 250: neither metres nor millimetres
    out = str(tmp_path / "out")
    assert main(["track-depth", "--calibration", str(tmp_path / "two.yml"), "--depth", str(frames), "--out", out]) == 2
    assert "two.yml" in capsys.readouterr().err
    assert main(["track-depth", "--calibration", str(tmp_path / "one.yml"), "--depth", str(frames), "--out", out]) == 2
    error = capsys.readouterr().err
    assert "000001.npy" in error and "units" in error
    assert main(["track-depth", "--calibration", str(tmp_path / "one.yml"), "--depth", str(tmp_path / "none"),
                 "--out", out]) == 2
    assert "not a folder of depth images" in capsys.readouterr().err
