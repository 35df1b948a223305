"""Tracking in Blender: scene inputs, the track baked on the user's armature with per-joint spread,
side files, the Track panel classes and the headless ``track`` command on a synth folder."""

import csv
import json

import cv2
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon.blender import armature, cameras  # noqa: E402
from addon.blender.tracking import SPREAD_PROP, bake_track, export_track, scene_inputs, spread_properties  # noqa: E402
from addon.body.cameras import default_ring  # noqa: E402
from addon.body.procedural import walk  # noqa: E402
from addon.body.skeleton import default_skeleton  # noqa: E402
from addon.tracking.likelihood import CapsuleRenderer  # noqa: E402
from addon.tracking.presets import preset  # noqa: E402
from addon.tracking.track import track  # noqa: E402
from addon.ui import tracking as ui_tracking  # noqa: E402
from headless_runner.cli import main  # noqa: E402

SKELETON = default_skeleton()


def test_track_scene_onto_the_armature(tmp_path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    rig = default_ring(3, width=160, height_px=120)
    truth = walk(SKELETON, frames=3, fps=30)
    masks = CapsuleRenderer(SKELETON, rig)(truth, SKELETON.default_lengths)
    for c, name in enumerate(rig.names):
        (tmp_path / "sil" / name).mkdir(parents=True)
        for t in range(3):
            cv2.imwrite(str(tmp_path / "sil" / name / f"{t + 1:06d}.png"), masks[t, c].astype(np.uint8) * 255)
    cameras.create_rig(scene, rig)
    obj = armature.create_armature(SKELETON)
    armature.set_pose(obj, truth[0])
    inputs, release = scene_inputs(scene, obj, tmp_path / "sil")
    np.testing.assert_allclose(inputs["initial_pose"], truth[0], atol=1e-6)
    assert inputs["silhouettes"].shape == (3, 3, 120, 160)
    result = track(inputs["silhouettes"], inputs["skeleton"], inputs["rig"], inputs["renderer"],
                   inputs["initial_pose"], preset("HPF", SKELETON, 300), bone_lengths=inputs["bone_lengths"])
    release()
    error = 1000 * np.linalg.norm(result.joint_positions - SKELETON.joint_positions(truth), axis=-1).mean()
    assert error < 60.0
    action = bake_track(obj, result, frame_start=1)
    bone, prop = spread_properties(SKELETON)[SKELETON.joint_index["lhand"]]
    assert (bone, prop) == ("lwrist", f"{SPREAD_PROP}_lhand")
    assert obj.pose.bones["lelbow"][SPREAD_PROP] == pytest.approx(result.spread_mm[:, SKELETON.joint_index["lelbow"]].mean())
    scene.frame_set(3)
    assert obj.pose.bones["lelbow"][SPREAD_PROP] == pytest.approx(result.spread_mm[2, SKELETON.joint_index["lelbow"]],
                                                                  rel=1e-4)
    np.testing.assert_allclose(armature.read_pose(obj)[:3], result.poses[2, :3], atol=1e-4)
    assert action.name.endswith("track")
    paths = export_track(obj, result, tmp_path / "out")
    rows = list(csv.reader(open(paths["joints_csv"])))
    assert len(rows) == 4 and rows[0][1] == "pelvis_x"
    assert float(rows[3][1]) == pytest.approx(1000 * result.joint_positions[2, 0, 0], abs=0.01)
    frames = json.loads(paths["joints_json"].read_text())["frames"]
    assert frames[0]["spread_mm"]["lhand"] == pytest.approx(result.spread_mm[0, SKELETON.joint_index["lhand"]], abs=0.01)


def test_track_panel_classes_register():
    import addon.ui

    assert ui_tracking.ARTICULA_PT_track.bl_parent_id == "ARTICULA_PT_motion_analysis"
    parent = addon.ui.ARTICULA_PT_motion_analysis
    own_parent = not hasattr(bpy.types, parent.bl_idname)
    classes = ((parent,) if own_parent else ()) + tuple(c for c in ui_tracking.classes
                                                         if not hasattr(bpy.types, c.__name__))
    for cls in classes:
        bpy.utils.register_class(cls)
    try:
        assert hasattr(bpy.ops.articula, "track")
    finally:
        for cls in reversed(classes):
            bpy.utils.unregister_class(cls)


def test_headless_track_on_a_synth_folder(tmp_path, capsys):
    synth = tmp_path / "synth"
    assert main(["synth", "--out", str(synth), "--actions", "walk:3", "--cameras", "3", "--width", "160",
                 "--height", "120"]) == 0
    out = tmp_path / "track"
    args = ["track", "--synth", str(synth), "--out", str(out), "--preset", "APO-HPF", "--evaluations", "200"]
    assert main(args) == 0
    log = capsys.readouterr().out
    assert "frame 3/3" in log and "mean joint error" in log
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 3 and summary["complete"]
    assert (out / "track.blend").exists() and (out / "spread.csv").exists()
    # the checkpoint resumes: a second run tracks nothing new and gives the same joints
    before = (out / "joints.csv").read_text()
    assert main(args + ["--no-blend"]) == 0
    assert (out / "joints.csv").read_text() == before
    assert main(["track", "--synth", str(synth), "--out", str(tmp_path / "t2"), "--frames", "2",
                 "--init-pose", str(synth / "ground_truth.npz"), "--init-frame", "9"]) == 2
    assert "outside its 3 poses" in capsys.readouterr().err
    # plain files: a calibration and one silhouette folder per camera; an extra folder is an uncalibrated camera
    info = json.loads((synth / "ground_truth.json").read_text())
    plain = ["track", "--calibration", str(synth / info["calibration"]["file"]), "--silhouettes", str(synth),
             "--init-pose", str(synth / "ground_truth.npz"), "--out", str(tmp_path / "t3"), "--evaluations", "100",
             "--preset", "HPF", "--no-blend"]
    assert main(plain) == 0
    (synth / "cam_7").mkdir()
    assert main(plain) == 2
    assert "paths for cameras without calibration: cam_7" in capsys.readouterr().err
