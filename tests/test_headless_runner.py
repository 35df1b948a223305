"""Headless runner end to end: each command in a subprocess, outputs opened back in a fresh Blender."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from addon.body.calibration_io import read_calibration
from addon.body.motion_io import write_bvh
from addon.body.procedural import walk
from addon.body.skeleton import default_skeleton

from conftest import FIXTURES, ROOT

pytestmark = pytest.mark.bpy

# Opens a .blend and prints what the tests check: cameras, the armature's action, poses at frames.
INSPECT = """
import json, sys
import bpy
from addon.blender.armature import read_pose
bpy.ops.wm.open_mainfile(filepath=sys.argv[1])
scene = bpy.context.scene
arm = next((o for o in scene.objects if o.type == "ARMATURE"), None)
out = {"cameras": sorted(o.name for o in scene.objects if o.type == "CAMERA"),
       "meshes": sorted(o.name for o in scene.objects if o.type == "MESH"),
       "armatures": sum(o.type == "ARMATURE" for o in scene.objects),
       "frame_range": [scene.frame_start, scene.frame_end], "fps": scene.render.fps / scene.render.fps_base}
if arm is not None and arm.animation_data and arm.animation_data.action:
    action = arm.animation_data.action
    curves = [c for layer in action.layers for strip in layer.strips for bag in strip.channelbags
              for c in bag.fcurves]
    out["action"] = action.name
    out["keys"] = sorted({len(c.keyframe_points) for c in curves})
    out["key_frames"] = sorted({k.co[0] for c in curves for k in c.keyframe_points})
    out["quaternion_curves"] = sum(c.data_path.endswith("rotation_quaternion") for c in curves)
    out["poses"] = {}
    for frame in json.loads(sys.argv[2]):
        scene.frame_set(frame)
        out["poses"][frame] = read_pose(arm).tolist()
print("INSPECT" + json.dumps(out))
"""


def inspect(blend, frames=()):
    done = subprocess.run([sys.executable, "-c", INSPECT, str(blend), json.dumps(list(frames))], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    line = next(line for line in done.stdout.splitlines() if line.startswith("INSPECT"))
    return json.loads(line[len("INSPECT"):])


@pytest.mark.slow
def test_help_lists_the_commands(runner):
    done = runner("--help")
    assert done.returncode == 0, done.stderr
    for command in ("demo", "import-motion", "cameras"):
        assert command in done.stdout


# Opens the demo's .blend and prints its annotations: scenes, actions, markers, NLA tracks, bone colours.
DEMO_INSPECT = """
import json, sys
import bpy
bpy.ops.wm.open_mainfile(filepath=sys.argv[1])
scene = bpy.data.scenes["Scene"]
arm = scene.objects["Articula Body"]
scene.frame_set(int(sys.argv[2]))
training = bpy.data.scenes.get("Training take")
out = {"scenes": sorted(s.name for s in bpy.data.scenes), "actions": sorted(a.name for a in bpy.data.actions),
       "action": arm.animation_data.action.name, "markers": sorted(m.name for m in scene.timeline_markers),
       "nla": sorted(t.name for t in arm.animation_data.nla_tracks),
       "palettes": sorted({b.color.palette for b in arm.pose.bones}),
       "colour": list(arm.pose.bones["lelbow"].color.custom.normal),
       "review": {k: list(arm[k]) for k in arm.keys() if k.startswith("articula_track_")},
       "training_markers": sorted({m.name for m in training.timeline_markers}),
       "training_armatures": [o.name for o in training.objects if o.type == "ARMATURE"]}
print("INSPECT" + json.dumps(out))
"""


@pytest.fixture(scope="module")
def demo(tmp_path_factory, runner):
    out = tmp_path_factory.mktemp("demo")
    done = runner("demo", "--out", out, "--frames", 60, "--width", 160, "--height", 120, "--cameras", 2,
                  "--evaluations", 60, "--no-previews", timeout=300)
    assert done.returncode == 0, done.stderr
    return out, done


@pytest.mark.slow
def test_demo_runs_the_whole_pipeline_into_an_annotated_blend_and_a_report(demo):
    from addon.tracking.review import REASONS, heat_colours
    from addon.tracking.synth import read_ground_truth

    out, done = demo
    summary = json.loads((out / "demo_summary.json").read_text())
    assert summary["frames"] == 60 and summary["bones"] == 15 and summary["previews"] == []
    assert summary["actions"] == ["walk", "wave", "jump", "punch", "crouch"] and len(summary["cameras"]) == 2
    assert Path(summary["blend"]) == (out / "demo.blend").resolve()
    outputs = [summary["blend"], summary["report"], *summary["outputs"]["track"].values(),
               *(v for k, v in summary["outputs"].items() if k != "track")]
    assert all(Path(path).is_file() for path in outputs), outputs
    assert not list(out.glob("*.png")) and not list(out.glob(".*"))
    assert "15 bones" in done.stdout and "2 cameras" in done.stdout and "frames labelled right" in done.stdout

    # the figures are those of the files: tracking error against the ground truth, frames recognised right
    truth = read_ground_truth(out / "footage")
    with np.load(out / "track" / "track.npz") as track:
        error = 1000 * np.linalg.norm(track["joint_positions"] - truth.joint_positions, axis=-1).mean()
        spread = track["spread_mm"]
    assert summary["tracking"]["mean_joint_error_mm"] == pytest.approx(error, abs=0.05)
    assert summary["tracking"]["evaluations_per_frame"] == 60
    recognised = np.full(60, "", dtype=object)
    for iv in json.loads((out / "recognition.json").read_text())["intervals"]:
        recognised[iv["start"]:iv["end"]] = iv["label"]
    assert summary["recognition"]["frame_accuracy"] == pytest.approx(np.mean(recognised == truth.labels), abs=1e-3)
    assert summary["recognition"]["classes"] == ["crouch", "jump", "punch", "walk", "wave"]
    assert summary["segmentation"]["behaviours"] >= 1
    page = Path(summary["report"]).read_text(encoding="utf-8")
    headings = ("Overview", "Tracking", "Tracking error", "Uncertainty", "Timeline", "Recognition", "Confusion matrix",
                "Segmentation")
    positions = [page.index(f">{heading}</h") for heading in headings]
    assert positions == sorted(positions)  # the report opens with the contact sheet
    assert Path(summary["overlays"]["contact_sheet"]).is_file()
    assert sorted(summary["overlays"]["videos"]) == summary["cameras"]
    assert all(Path(path).is_file() for path in summary["overlays"]["videos"].values())

    done = subprocess.run([sys.executable, "-c", DEMO_INSPECT, str(out / "demo.blend"), "5"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    blend = json.loads(next(line for line in done.stdout.splitlines() if line.startswith("INSPECT"))[7:])
    assert blend["scenes"] == ["Scene", "Training take"] and blend["training_armatures"] == ["Training Body"]
    assert blend["training_markers"] == [f"action:{a}" for a in ["crouch", "jump", "punch", "walk", "wave"]]
    assert blend["action"] == "Articula Body track" and "ground truth" in blend["actions"]
    assert {"walk", "wave", "jump", "punch", "crouch"} <= set(blend["markers"])  # the ground truth
    assert any(m.startswith("action:") for m in blend["markers"])  # recognised
    assert any(m.startswith("Behaviour ") for m in blend["markers"])  # segmented
    assert blend["nla"] == ["Articula actions", "Articula behaviours"]
    assert blend["palettes"] == ["CUSTOM"]
    wrist = truth.joint_names.index("lwrist")  # the forearm bone shows its tail joint's spread at frame 5
    np.testing.assert_allclose(blend["colour"], heat_colours(spread[4, wrist], 10.0, 100.0), atol=1.5 / 255)
    assert set(blend["review"]) == {f"articula_track_{r}_frames" for r in REASONS}


@pytest.mark.slow
def test_import_motion_bakes_the_bvh(tmp_path, runner):
    skeleton = default_skeleton()
    lengths = skeleton.default_lengths * 1.05
    poses = walk(skeleton, frames=20, fps=25.0, bone_lengths=lengths)
    bvh = write_bvh(tmp_path / "walk.bvh", skeleton, poses, bone_lengths=lengths, fps=25.0, units="cm")
    done = runner("import-motion", bvh, "--out", tmp_path / "walk.blend", "--poses", tmp_path / "walk.npz")
    assert done.returncode == 0, done.stderr
    assert "20 frames at 25 fps; mean joint fit 0.0 mm" in done.stdout
    with np.load(tmp_path / "walk.npz") as saved:
        assert np.abs(saved["poses"] - poses).max() < 1e-5
        np.testing.assert_allclose(saved["bone_lengths"], lengths, atol=1e-6)
        np.testing.assert_allclose(saved["joint_positions"], skeleton.joint_positions(poses, lengths), atol=1e-5)
        assert list(saved["dof_names"]) == skeleton.dof_names and float(saved["fps"]) == 25.0
    scene = inspect(tmp_path / "walk.blend", frames=(1, 14))
    assert scene["action"] == "walk motion" and scene["keys"] == [20]
    assert scene["frame_range"] == [1, 20] and scene["fps"] == pytest.approx(25.0)
    assert "walk body" in scene["meshes"] and scene["armatures"] == 1
    for frame, pose in scene["poses"].items():
        np.testing.assert_allclose(pose, poses[int(frame) - 1], atol=1e-4)


@pytest.mark.slow
@pytest.mark.parametrize("args, needle", [
    (["import-motion", "missing/walk.bvh", "--out", "x.blend"], "missing/walk.bvh: file not found"),
    (["import-motion", "walk.amc", "--out", "x.blend"], "an .amc motion needs --asf"),
    (["import-motion", FIXTURES / "motion" / "chain.bvh", "--out", "x.blend"],
     "chain.bvh, joint names: the file was read, but its skeleton is not a human one"),
    (["cameras", "missing/rig.yml", "--out", "x.blend"], "missing/rig.yml: file not found"),
    (["cameras", FIXTURES / "calibration" / "rig.yml", "--export", "x.toml"], "--export needs --export-format"),
])
def test_bad_input_exits_2_without_traceback(tmp_path, args, needle, runner):
    done = runner(*[tmp_path / a if isinstance(a, str) and a.endswith((".blend", ".toml")) else a for a in args])
    assert done.returncode == 2, done.stderr
    assert needle in done.stderr
    assert "Traceback" not in done.stderr
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
@pytest.mark.parametrize("source, format, name", [("Calib.toml", "pose2sim", "calib.toml"),
                                                  ("rig.yml", "anipose", "calib.toml"),
                                                  ("rig.yml", "opencv-json", "calib.json")])
def test_cameras_export_reads_back(tmp_path, source, format, name, runner):
    source = FIXTURES / "calibration" / source
    export, blend = tmp_path / "out" / name, tmp_path / "scene.blend"
    done = runner("cameras", source, "--export", export, "--export-format", format, "--out", blend)
    assert done.returncode == 0, done.stderr
    rig, back = read_calibration(source), read_calibration(export)
    assert [c.name for c in back.cameras] == [c.name for c in rig.cameras]
    for camera, copy in zip(rig.cameras, back.cameras):
        assert (copy.width, copy.height) == (camera.width, camera.height)
        np.testing.assert_allclose(copy.K, camera.K, rtol=1e-6)
        np.testing.assert_allclose(copy.R, camera.R, atol=1e-6)
        np.testing.assert_allclose(copy.t, camera.t, atol=1e-6)
        np.testing.assert_allclose(copy.dist, camera.dist, atol=1e-7)
    assert {c.name for c in rig.cameras} <= set(inspect(blend)["cameras"])


@pytest.mark.slow
def test_lossy_pose2sim_export_is_refused(tmp_path, runner):
    export = tmp_path / "calib.toml"
    done = runner("cameras", FIXTURES / "calibration" / "rig.yml", "--export", export, "--export-format", "pose2sim")
    assert done.returncode == 2
    assert "calib.toml, cam01.distortions: Pose2Sim stores k1, k2, p1, p2 only; k3 = 0.0024" in done.stderr
    assert "Traceback" not in done.stderr and not list(tmp_path.iterdir())


@pytest.mark.slow
def test_blender_entry_script_propagates_the_status(tmp_path, runner):
    done = runner("--help", script=True)
    assert done.returncode == 0, done.stderr
    assert "import-motion" in done.stdout
    done = runner("cameras", FIXTURES / "calibration" / "rig.yml", "--out", tmp_path / "rig.blend", script=True)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "rig.blend").is_file()
    done = runner("demo", "--out", tmp_path / "short", "--frames", 3, script=True)
    assert done.returncode == 2 and "at least 60 frames" in done.stderr and "Traceback" not in done.stderr
    done = runner("bogus", script=True)
    assert done.returncode == 2 and "invalid choice: 'bogus'" in done.stderr
    done = runner("import-motion", tmp_path / "none.bvh", "--out", tmp_path / "x.blend", script=True)
    assert done.returncode == 2 and "none.bvh: file not found" in done.stderr and "Traceback" not in done.stderr
