"""Synthetic sequences: files, round trips through the readers, noise, determinism, bad input, the command."""

import json
import warnings

import cv2
import numpy as np
import pytest

from addon.body.body_mesh import default_body_mesh
from addon.body.calibration_io import read_calibration
from addon.body.cameras import Camera, CameraRig, default_ring
from addon.body.errors import InputError
from addon.body.procedural import sequence
from addon.body.skeleton import default_skeleton
from addon.tracking.render import FastRenderer
from addon.tracking.synth import SCHEMA, Noise, camera_frames, read_ground_truth, synthesise

SKELETON = default_skeleton()
MESH = default_body_mesh(SKELETON)
RIG = default_ring(2, radius=3.5, height=1.4, target=(0, 0, 0.9), width=160, height_px=120)


@pytest.fixture(scope="module")
def renderer():
    fast = FastRenderer()
    yield fast
    fast.release()


@pytest.fixture(scope="module")
def motion():
    return sequence(SKELETON, [("walk", 5), ("wave", 5)], rng=np.random.default_rng(0))


def run(out, renderer, motion, **options):
    poses, labels = motion
    return synthesise(out, poses, SKELETON, MESH, RIG, renderer, labels=labels, **options)


def test_output_round_trips_through_the_project_readers(tmp_path, renderer, motion):
    summary = run(tmp_path, renderer, motion, calibration_format="anipose")
    poses, labels = motion
    truth = read_ground_truth(tmp_path)
    np.testing.assert_allclose(truth.poses, poses)
    assert truth.labels.tolist() == labels.tolist() and truth.fps == 30.0
    np.testing.assert_allclose(truth.joint_positions, SKELETON.joint_positions(poses))
    assert truth.camera_names == RIG.names and truth.dof_names == SKELETON.dof_names
    rig = read_calibration(tmp_path / summary["calibration"]["file"])
    for ours, theirs in zip(RIG, rig):
        np.testing.assert_allclose(theirs.K, ours.K, atol=1e-6)
        np.testing.assert_allclose(theirs.R, ours.R, atol=1e-9)
        np.testing.assert_allclose(theirs.t, ours.t, atol=1e-6)
    on_disk = json.loads((tmp_path / "ground_truth.json").read_text())
    assert on_disk["schema"] == SCHEMA and on_disk["frames"] == 10
    assert [(s["label"], s["start"], s["end"]) for s in on_disk["segments"]] == [("walk", 0, 5), ("wave", 5, 10)]
    for kind in ("silhouette", "depth", "rgb", "composite"):
        assert len(camera_frames(tmp_path, "cam_0", kind)) == 10


def test_images_agree_with_each_other_and_with_the_renderer(tmp_path, renderer, motion):
    run(tmp_path, renderer, motion)
    poses, _ = motion
    expected = renderer.render(poses[3:4], None, MESH, SKELETON, RIG, depth=True)
    silhouette = cv2.imread(str(tmp_path / "cam_0/silhouette/000004.png"), cv2.IMREAD_UNCHANGED) > 0
    depth = cv2.imread(str(tmp_path / "cam_0/depth/000004.png"), cv2.IMREAD_UNCHANGED)
    rgb = cv2.imread(str(tmp_path / "cam_0/rgb/000004.png"))
    composite = cv2.imread(str(tmp_path / "cam_0/composite/000004.png"))
    plate = cv2.imread(str(tmp_path / "cam_0/background.png"))
    assert np.array_equal(silhouette, expected.silhouettes[0, 0])
    assert depth.dtype == np.uint16 and np.array_equal(depth > 0, silhouette)
    assert np.abs(depth[silhouette] / 1000.0 - expected.depth[0, 0][silhouette]).max() <= 0.00051  # mm rounding
    assert np.array_equal(rgb.any(axis=2), silhouette)
    skin = np.all(rgb == (128, 158, 217), axis=2)
    assert 0 < skin.sum() < 0.3 * silhouette.sum()  # the head and hands, seen from the front
    assert np.array_equal(composite[silhouette], rgb[silhouette])
    assert np.array_equal(composite[~silhouette], plate[~silhouette])


@pytest.mark.slow
def test_same_seed_same_files_other_seed_other_noise(tmp_path, renderer, motion):
    noise = Noise(erode=1, blobs=3, missing_limbs=0.5, jitter_degrees=0.5, jitter_metres=0.01, drop_frames=0.2)
    for name, seed in (("a", 4), ("b", 4), ("c", 5)):
        run(tmp_path / name, renderer, motion, noise=noise, seed=seed)
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*") if p.is_file())
    for relative in files:
        assert (tmp_path / "a" / relative).read_bytes() == (tmp_path / "b" / relative).read_bytes(), relative
    assert (tmp_path / "a/calibration.yml").read_bytes() != (tmp_path / "c/calibration.yml").read_bytes()


def test_noise_options_do_what_they_say(tmp_path, renderer, motion):
    summary = run(tmp_path, renderer, motion, noise=Noise(drop_frames=0.3, jitter_degrees=1.0, dilate=2), seed=2)
    truth = read_ground_truth(tmp_path)
    for c, camera in enumerate(RIG.names):
        kept = {int(p.stem) - 1 for p in camera_frames(tmp_path, camera)}
        assert kept == set(np.flatnonzero(~truth.dropped[c]).tolist())
        assert summary["dropped"][camera] == np.flatnonzero(truth.dropped[c]).tolist()
    assert truth.dropped.any()
    jittered = read_calibration(tmp_path / "calibration.yml")
    exact = read_calibration(tmp_path / "calibration_true.yml")
    angle = np.degrees(np.arccos(np.clip((np.trace(jittered[0].R @ exact[0].R.T) - 1) / 2, -1, 1)))
    assert 0.05 < angle < 6.0
    frame = camera_frames(tmp_path, "cam_1")[0]
    observed = cv2.imread(str(frame), cv2.IMREAD_UNCHANGED) > 0
    clean = cv2.imread(str(tmp_path / "cam_1/depth" / frame.name), cv2.IMREAD_UNCHANGED) > 0
    assert np.all(observed[clean]) and observed.sum() > clean.sum()  # dilated

    limbs = run(tmp_path / "limbs", renderer, motion, noise=Noise(missing_limbs=1.0, blobs=0), seed=1)
    assert limbs["frames"] == 10
    cut = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) > 0 for p in camera_frames(tmp_path / "limbs", "cam_0")]
    whole = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) > 0 for p in camera_frames(tmp_path / "limbs", "cam_0", "depth")]
    assert all(not np.any(c & ~w) for c, w in zip(cut, whole)) and sum(w.sum() - c.sum() for c, w in zip(cut, whole)) > 0


def test_bad_input_fails_early_or_warns(tmp_path, renderer, motion):
    class Untouchable:
        def render_vertices(self, *args, **kwargs):
            raise AssertionError("rendered before the output folder was checked")

    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(InputError, match="is not a folder"):
        run(blocker / "out", Untouchable(), motion)
    poses, labels = motion
    wild = poses.copy()
    wild[2, SKELETON.dof_index("lknee_rx")] = -1.0
    away = Camera.look_at("away", (0, -3, 1.4), (0, -6, 1.4), width=80, height=60)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        summary = synthesise(tmp_path / "ok", wild, SKELETON, MESH, CameraRig([RIG[0], away]), renderer,
                             labels=labels)
    messages = [str(w.message) for w in caught]
    assert any("1 of 10 poses were outside the joint limits" in m for m in messages)
    assert any("camera 'away' never sees the subject" in m for m in messages)
    assert summary["clamped_frames"] == [2] and summary["unseen_cameras"] == ["away"]
    assert read_ground_truth(tmp_path / "ok").poses[2, SKELETON.dof_index("lknee_rx")] == 0.0
    with pytest.raises(InputError, match="labels"):
        synthesise(tmp_path / "x", poses, SKELETON, MESH, RIG, renderer, labels=labels[:3])
    with pytest.raises(InputError, match="probability"):
        Noise(drop_frames=2)
    with pytest.raises(InputError, match="not found"):
        read_ground_truth(tmp_path / "nothing")


@pytest.mark.bpy
def test_synth_command_writes_the_sequence_and_a_blend_with_footage(tmp_path, capsys):
    bpy = pytest.importorskip("bpy")
    from headless_runner.cli import main

    out = tmp_path / "synth"
    code = main(["synth", "--out", str(out), "--actions", "clap:4,kick:4", "--cameras", "2", "--width", "96",
                 "--height", "72", "--blobs", "1", "--calibration-format", "pose2sim", "--blend",
                 str(out / "scene.blend")])
    assert code == 0
    assert "wrote" in capsys.readouterr().out
    truth = read_ground_truth(out)
    assert truth.labels.tolist() == ["clap"] * 4 + ["kick"] * 4
    assert len(read_calibration(out / "calibration.toml")) == 2
    bpy.ops.wm.open_mainfile(filepath=str(out / "scene.blend"))
    cameras = [o for o in bpy.context.scene.objects if o.type == "CAMERA"]
    assert sorted(c.name for c in cameras) == ["cam_0", "cam_1"]
    for camera in cameras:
        background = camera.data.background_images[0]
        assert background.clip.frame_duration == 8 and camera.data.show_background_images
        assert (background.display_depth, background.frame_method, background.alpha) == ("BACK", "FIT", 1.0)
    body = next(o for o in bpy.context.scene.objects if o.type == "ARMATURE")
    assert body.show_in_front and all(c.show_wire for c in body.children if c.type == "MESH")
    assert [m.name for m in sorted(bpy.context.scene.timeline_markers, key=lambda m: m.frame)] == ["clap", "kick"]
    assert main(["synth", "--out", str(tmp_path / "bad"), "--actions", "dance:3"]) == 2
    assert "unknown action 'dance'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["synth", "--out", str(tmp_path / "bad"), "--actions", "clap"])
