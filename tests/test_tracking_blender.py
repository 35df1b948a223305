"""Tracking in Blender: scene inputs, the track baked on the user's armature with per-joint spread,
heat-scale bone colours that follow the frame, review flags that survive a reload, side files, the
Track panel classes and the headless ``track`` command on a synth folder."""

import csv
import json

import cv2
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon.blender import armature, cameras  # noqa: E402
from addon.blender.tracking import (  # noqa: E402
    SPREAD_PROP,
    bake_track,
    clear_uncertainty_colours,
    colour_uncertainty,
    export_track,
    is_tracked,
    review_list,
    scene_run,
    spread_properties,
)
from addon.body.cameras import default_ring  # noqa: E402
from addon.body.errors import InputError  # noqa: E402
from addon.body.procedural import walk  # noqa: E402
from addon.body.skeleton import default_skeleton  # noqa: E402
from addon.tracking.render import CapsuleRenderer  # noqa: E402
from addon.tracking.review import LOW_SURVIVAL, heat_colours  # noqa: E402
from addon.tracking.track import TrackResult  # noqa: E402
from addon.ui import tracking as ui_tracking  # noqa: E402
from headless_runner.cli import main  # noqa: E402

pytestmark = pytest.mark.bpy

SKELETON = default_skeleton()


@pytest.mark.slow
def walking_scene(folder, frames, widths=None):
    """A fresh scene with 3 cameras at 160×120 and the armature at a walk's first pose; the walk's
    capsule silhouettes (at ``widths``) in ``folder``/<camera>/: ``(scene, rig, truth, armature)``."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    rig = default_ring(3, width=160, height_px=120)
    truth = walk(SKELETON, frames=frames, fps=30)
    renderer = CapsuleRenderer(SKELETON, rig)
    masks = (renderer if widths is None else renderer.with_widths(widths))(truth, SKELETON.default_lengths)
    for c, name in enumerate(rig.names):
        (folder / name).mkdir(parents=True)
        for t in range(frames):
            cv2.imwrite(str(folder / name / f"{t + 1:06d}.png"), masks[t, c].astype(np.uint8) * 255)
    cameras.create_rig(scene, rig)
    obj = armature.create_armature(SKELETON)
    armature.set_pose(obj, truth[0])
    return scene, rig, truth, obj


def test_track_scene_onto_the_armature(tmp_path):
    scene, rig, truth, obj = walking_scene(tmp_path / "sil", 3)
    with scene_run(scene, obj, None, tmp_path / "sil", preset_name="HPF", evaluations=300) as run:
        np.testing.assert_allclose(run.initial_pose, truth[0], atol=1e-6)
        assert run.silhouettes.shape == (3, 3, 120, 160) and run.rig.names == rig.names
        result = run.track()
    error = 1000 * np.linalg.norm(result.joint_positions - SKELETON.joint_positions(truth), axis=-1).mean()
    assert error < 90.0  # seeds 0–4 of the same run without Blender gave 45–59 mm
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


@pytest.mark.slow
def test_track_job_fits_the_body_shape_and_writes_it(tmp_path):
    pytest.importorskip("moderngl")
    from addon.blender.tracking import TrackJob
    from addon.body.tracker_body import load_tracker_body

    scene, _, _, obj = walking_scene(tmp_path / "sil", 2, widths=np.full(7, 1.2))  # a broader body than the tracker's
    job = TrackJob(scene, obj, tmp_path / "out", silhouettes_dir=tmp_path / "sil", renderer="fast",
                   preset_name="HPF", evaluations=60, estimate_shape=True)
    result = job.run()
    job.finish(result)
    _, lengths, mesh = load_tracker_body(tmp_path / "out" / "body.npz")
    assert result.surface is not None and mesh.n_vertices == len(result.surface)
    assert np.mean(result.surface) > 0  # a body broader than the tracker's: the surface moved out on the whole
    np.testing.assert_allclose(lengths, result.bone_lengths)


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
    assert set(summary["recovery"]) == {"lost_frames", "lost_reasons", "attempted_frames",
                                          "recovered_frames"}  # on with ≥ 3 cameras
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
             "--preset", "HPF", "--no-blend", "--no-recovery"]
    assert main(plain) == 0
    assert "recovery" not in json.loads((tmp_path / "t3" / "summary.json").read_text())
    (synth / "cam_7").mkdir()
    assert main(plain) == 2
    assert "paths for cameras without calibration: cam_7" in capsys.readouterr().err


def made_up_track(frames=8):
    """A TrackResult with a known spread ramp, one unobserved, two bimodal and one low-survival frame."""
    poses = walk(SKELETON, frames=frames, fps=30)
    spread = np.linspace(0.0, 160.0, frames * SKELETON.n_joints).reshape(frames, SKELETON.n_joints)
    survival = np.full((frames, 7), 0.3)
    survival[5, 3] = LOW_SURVIVAL / 2
    observed = np.ones(frames, dtype=bool)
    observed[2] = False
    survival[2] = 1.0
    mirrored = np.zeros(frames)
    mirrored[[3, 5]] = 0.4
    return TrackResult(poses, SKELETON.joint_positions(poses), spread, survival, np.ones((frames, 7)),
                       np.full(frames, 100), np.zeros(frames), observed, mirrored, SKELETON.default_lengths, frames)


def bone_colours(obj, set_name="normal"):
    return {name: np.array(getattr(obj.pose.bones[name].color.custom, set_name)) for name in SKELETON.bone_names}


def expected_colours(spread_row, low, high):
    """Heat colour of each bone's tail joint (colours are stored as bytes: compare to 1/255)."""
    return {SKELETON.joint_names[j]: heat_colours(spread_row[SKELETON.children[j][0]], low, high)
            for j in SKELETON.bone_joints}


def test_bone_colours_follow_the_frame_and_the_flags_survive_a_reload(tmp_path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    result = made_up_track()
    obj = armature.create_armature(SKELETON)
    bake_track(obj, result, frame_start=11, uncertainty_range=(20.0, 120.0))
    assert is_tracked(obj) and obj.data.show_bone_colors
    assert {b.color.palette for b in obj.pose.bones} == {"CUSTOM"}
    for frame in (11, 14, 18):
        scene.frame_set(frame)
        expected = expected_colours(result.spread_mm[frame - 11], 20.0, 120.0)
        for name, colour in bone_colours(obj).items():
            np.testing.assert_allclose(colour, expected[name], atol=1.5 / 255, err_msg=f"{name} at {frame}")
        select = bone_colours(obj, "select")["lelbow"]
        np.testing.assert_allclose(select, expected["lelbow"] + 0.35 * (1 - expected["lelbow"]), atol=1.5 / 255)
    scene.frame_set(11)
    first = bone_colours(obj)["lelbow"]
    scene.frame_set(18)
    last = bone_colours(obj)["lelbow"]
    assert first[2] > 0.9 > first[0] and last[0] > 0.9 > last[2]  # blue when sure, red when unsure
    assert review_list(obj) == [(13, ["unobserved"]), (14, ["bimodal"]), (16, ["bimodal", "low_survival"])]

    # another range re-keys the colours; clearing removes them and restores the theme colours
    colour_uncertainty(obj, 0.0, 400.0)
    scene.frame_set(18)
    np.testing.assert_allclose(bone_colours(obj)["lelbow"], expected_colours(result.spread_mm[7], 0.0, 400.0)["lelbow"],
                               atol=1.5 / 255)
    with pytest.raises(InputError, match="low < high"):
        colour_uncertainty(obj, 50.0, 50.0)
    clear_uncertainty_colours(obj)
    assert {b.color.palette for b in obj.pose.bones} == {"DEFAULT"}
    paths = [c.data_path for c in obj.animation_data.action.layers[0].strips[0].channelbags[0].fcurves]
    assert not any(".color." in p for p in paths) and any(SPREAD_PROP in p for p in paths)

    colour_uncertainty(obj, 20.0, 120.0)
    name = obj.name
    blend = tmp_path / "tracked.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    obj = bpy.context.scene.objects[name]
    assert review_list(obj) == [(13, ["unobserved"]), (14, ["bimodal"]), (16, ["bimodal", "low_survival"])]
    bpy.context.scene.frame_set(16)
    for name, colour in bone_colours(obj).items():
        np.testing.assert_allclose(colour, expected_colours(result.spread_mm[5], 20.0, 120.0)[name], atol=1.5 / 255)


def test_a_partial_result_is_not_coloured_beyond_its_frames():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    result = made_up_track()
    result.frames = 4
    obj = armature.create_armature(SKELETON)
    bake_track(obj, result, frame_start=1, uncertainty_range=None)
    assert {b.color.palette for b in obj.pose.bones} == {"DEFAULT"}
    assert review_list(obj) == [(3, ["unobserved"]), (4, ["bimodal"])]
    assert colour_uncertainty(obj) == 4
    with pytest.raises(InputError, match="track it first"):
        colour_uncertainty(armature.create_armature(SKELETON, name="untracked"))
