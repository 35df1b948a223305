"""Segmentation in Blender: an armature's action → behaviours as markers, NLA strips and colour
strips; the Segment operator; the headless ``segment`` and ``learn-segmentation-metric`` commands."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import addon.ui  # noqa: E402
from addon.blender import armature  # noqa: E402
from addon.blender.segmentation import (MARKER_PREFIX, NLA_TRACK, SEQUENCER_CHANNEL,  # noqa: E402
                                        action_body_motion, segment_armature)
from addon.body.motion_io.bvh import write_bvh  # noqa: E402
from addon.body.procedural import sequence  # noqa: E402
from addon.body.skeleton import default_skeleton  # noqa: E402
from addon.ui import segmentation as ui_segmentation  # noqa: E402
from conftest import SHARED_DATA

pytestmark = pytest.mark.bpy

ROOT = Path(__file__).resolve().parents[1]
SKELETON = default_skeleton()
SEGMENTS = [("crouch", 120), ("wave", 120), ("crouch", 120)]


def procedural_poses():
    return sequence(SKELETON, SEGMENTS, fps=30.0, rng=np.random.default_rng(0))[0]


@pytest.fixture
def animated():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.frame_start, scene.frame_end = 30, 1, 360
    obj = armature.create_armature(SKELETON)
    armature.bake_poses(obj, procedural_poses())
    return scene, obj


def runner(capsys, *args):
    """The runner in-process (bpy is already loaded here): ``(status, stdout, stderr)``."""
    from headless_runner.cli import main

    status = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return status, out, err


def test_action_is_read_back_as_the_body_model(animated):
    _, obj = animated
    motion, first = action_body_motion(obj, 30.0)
    assert first == 1 and motion.skeleton.joint_names == SKELETON.joint_names and motion.fps == 30.0
    np.testing.assert_allclose(motion.joint_positions, SKELETON.joint_positions(procedural_poses()), atol=1e-5)


@pytest.mark.slow
def test_behaviours_land_on_the_timeline_colour_coded(animated):
    scene, obj = animated
    labels, intervals, result = segment_armature(obj, scene=scene)
    assert len(labels) == 360 and result.n_behaviours >= 2
    markers = sorted((m.frame, m.name) for m in scene.timeline_markers if m.name.startswith(MARKER_PREFIX))
    assert markers == [(1 + iv.start, MARKER_PREFIX + iv.label) for iv in intervals]
    strips = obj.animation_data.nla_tracks[NLA_TRACK].strips
    assert [(int(s.frame_start), int(s.frame_end)) for s in strips] == [(1 + iv.start, 1 + iv.end) for iv in intervals]
    colour = [s for s in scene.sequence_editor.strips if s.channel == SEQUENCER_CHANNEL]
    assert [(s.frame_final_start, s.frame_final_end) for s in colour] == \
        [(1 + iv.start, 1 + iv.end) for iv in intervals]
    assert all(s.mute for s in colour)  # muted: the sequencer never replaces the 3D render
    by_label = {}
    for iv, strip in zip(intervals, colour):
        by_label.setdefault(iv.label, set()).add(tuple(round(c, 3) for c in strip.color))
    assert all(len(c) == 1 for c in by_label.values()) and len({next(iter(c)) for c in by_label.values()}) == \
        len(by_label)
    segment_armature(obj, scene=scene)  # a second run replaces, never piles up
    assert len([s for s in scene.sequence_editor.strips if s.channel == SEQUENCER_CHANNEL]) == len(colour)


def test_segment_operator_with_progress_and_errors(animated, tmp_path):
    scene, obj = animated
    addon.ui.register()
    ours = [cls for cls in ui_segmentation.classes if not getattr(cls, "is_registered", False)]
    for cls in ours:  # unless the add-on's register() already holds the Segment panel
        bpy.utils.register_class(cls)
    try:
        bpy.context.view_layer.objects.active = obj
        assert bpy.ops.articula.segment_behaviours(seeds=1) == {"FINISHED"}
        assert any(m.name.startswith(MARKER_PREFIX) for m in scene.timeline_markers)
        (tmp_path / "bad.npz").write_bytes(b"not a model")
        with pytest.raises(RuntimeError, match="bad.npz"):
            bpy.ops.articula.segment_behaviours(metric_path=str(tmp_path / "bad.npz"))
    finally:
        for cls in reversed(ours):
            bpy.utils.unregister_class(cls)
        addon.ui.unregister()


@pytest.mark.slow
def test_headless_segment_writes_blend_csv_json(tmp_path, capsys):
    bvh = write_bvh(tmp_path / "moves.bvh", SKELETON, procedural_poses(), fps=30.0)
    status, out, err = runner(capsys, "segment", bvh, "--seeds", 1, "--out", tmp_path / "seg.blend",
                              "--csv", tmp_path / "b.csv", "--json", tmp_path / "b.json")
    assert status == 0, err
    assert "behaviours in" in out and (tmp_path / "seg.blend").stat().st_size > 0
    document = json.loads((tmp_path / "b.json").read_text())
    assert len(document["frame_labels"]) == 360 and document["metric"] == "euclidean"
    rows = list(csv.DictReader((tmp_path / "b.csv").open()))
    assert [r["label"] for r in rows] == [iv["label"] for iv in document["intervals"]]
    assert int(rows[-1]["end"]) == 360

    status, _, err = runner(capsys, "segment", tmp_path / "seg.blend", "--seeds", 1, "--json", tmp_path / "c.json")
    assert status == 0, err
    assert json.loads((tmp_path / "c.json").read_text())["armature"] == document["armature"]

    short = write_bvh(tmp_path / "short.bvh", SKELETON, procedural_poses()[:8], fps=30.0)
    status, _, err = runner(capsys, "segment", short, "--json", tmp_path / "s.json")
    assert status == 2 and "8 frames at 30 fps" in err and "shorter than one HDP window" in err
    for option, value, message in (("--primitives", 1, "--primitives must be at least 2"),
                                   ("--window", 1, "1 is 0.033 s, 1 frame of this 30-fps motion; give at least 2 (0.067 s, 2 frames)"),
                                   ("--min-behaviour", -1, "--min-behaviour must be at least 0 s")):
        with pytest.raises(SystemExit):
            runner(capsys, "segment", bvh, option, value, "--json", tmp_path / "s.json")
        assert message in capsys.readouterr().err


@pytest.mark.slow
def test_cli_and_api_give_identical_labels_and_refuse_a_foreign_metric(tmp_path, capsys):
    from addon.segmentation.datasets import LabelledMotion
    from addon.segmentation.motion import ARRAY_MODEL, BodyMotion, FeatureSpace
    from addon.segmentation.pipeline import LearnedMetric, SegmentationSettings, learn_metric, segment_motion

    poses, names = sequence(SKELETON, [("crouch", 150), ("wave", 150), ("walk", 150)], fps=60.0,
                            rng=np.random.default_rng(3))
    bvh = write_bvh(tmp_path / "moves.bvh", SKELETON, poses, fps=60.0)
    train = LabelledMotion("train", BodyMotion(SKELETON, poses, SKELETON.default_lengths, 60.0),
                           np.unique(names, return_inverse=True)[1])
    metric_path = learn_metric([train.features()], slacks=(10.0,), n_triplets=300, sweeps=5).save(
        tmp_path / "metric.npz")
    status, _, err = runner(capsys, "segment", bvh, "--metric", metric_path, "--seed", 5, "--seeds", 2,
                            "--window", 20, "--min-behaviour", 1.5, "--json", tmp_path / "cli.json")
    assert status == 0, err
    document = json.loads((tmp_path / "cli.json").read_text())
    assert document["settings"]["seeds"] == [5, 6] and document["settings"]["min_behaviour_s"] == 1.5
    labels, _, _ = segment_motion(bvh, LearnedMetric.load(metric_path),
                                  SegmentationSettings(seeds=(5, 6), window=20, min_behaviour_s=1.5))
    np.testing.assert_array_equal(document["frame_labels"], labels)

    foreign = LearnedMetric.load(metric_path)
    foreign.space = FeatureSpace(body_model=ARRAY_MODEL)  # e.g. learned on a source's own joint positions
    status, _, err = runner(capsys, "segment", bvh, "--metric", foreign.save(tmp_path / "foreign.npz"),
                            "--json", tmp_path / "f.json")
    assert status == 2 and "the metric was learned on pose features" in err and "learn the metric again" in err


@pytest.mark.slow
@pytest.mark.shared_data("mocap6")
def test_headless_metric_learning_from_labelled_amc(tmp_path, capsys):
    data = SHARED_DATA
    out = tmp_path / "metric.npz"
    status, _, err = runner(capsys, "learn-segmentation-metric", data / "mocap6" / "amc" / "13_30.amc",
                  data / "mocap6" / "amc" / "13_31.amc", "--asf", data / "cmu_asf" / "13.asf",
                  "--labels", data / "mocap6" / "truelabels", "--mirror", "--triplets", 300, "--out", out)
    assert status == 0, err
    from addon.segmentation.pipeline import LearnedMetric

    metric = LearnedMetric.load(out)
    assert metric.matrix.shape == (126, 126) and metric.mirror and len(metric.validation) == 3
