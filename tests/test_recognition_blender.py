"""Recognition in Blender: train from markers or NLA strips on an armature's baked motion, write
the result as markers + strips, and the operators (run headless through ``bpy.ops``)."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon.blender import recognition as blender_recognition
from addon.blender.armature import bake_poses, create_armature
from addon.blender.timeline import write_markers, write_nla_strips
from addon.body import procedural
from addon.body.errors import InputError
from addon.body.intervals import intervals_from_labels
from addon.body.skeleton import default_skeleton
from addon.recognition.datasets import tracked_motion_noise
from addon.recognition.methods import METHODS
from addon.ui import recognition as ui_recognition

pytestmark = pytest.mark.bpy

SEGMENTS = [("wave", 45), ("jump", 45), ("clap", 45), ("wave", 45), ("jump", 45), ("clap", 45)]


@pytest.fixture()
def scene_with_motion():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    skeleton = default_skeleton()
    poses, labels = procedural.sequence(skeleton, SEGMENTS, fps=30.0, rng=np.random.default_rng(0))
    obj = create_armature(skeleton, name="Performer", collection=scene.collection)
    bake_poses(obj, poses, frame_start=1)
    scene.frame_start, scene.frame_end = 1, len(poses)
    scene.render.fps = 30
    bpy.context.view_layer.objects.active = obj
    return scene, obj, labels


def _labels(intervals, n):
    out = np.full(n, "", dtype=object)
    for iv in intervals:
        out[iv.start:iv.end] = iv.label
    return out


@pytest.mark.slow
def test_train_from_markers_and_recognise_into_markers_and_strips(scene_with_motion, tmp_path):
    scene, obj, labels = scene_with_motion
    write_markers(scene, intervals_from_labels(labels), frame_start=1, prefix="action:")
    model = tmp_path / "actions.npz"
    noise = tracked_motion_noise(default_skeleton())  # as the demo trains: two copies with the tracker's errors
    classifier, settings = blender_recognition.train_from_timeline(scene, obj, model, trees=4, patch_length=9,
                                                                   augment=2, noise=noise, m=2, max_delay=4)
    assert classifier.embedder_.m_ == 2 and classifier.embedder_.delays_.max() <= 4
    assert sorted(classifier.classes_) == ["clap", "jump", "wave"] and settings["fps"] == 30
    for marker in list(scene.timeline_markers):
        scene.timeline_markers.remove(marker)
    intervals = blender_recognition.recognise_armature(scene, obj, model)
    assert np.mean(_labels(intervals, len(labels)) == labels) >= 0.75  # 45-frame actions, cross-faded starts
    names = [m.name for m in scene.timeline_markers]
    assert names and all(n.startswith("action:") for n in names)
    track = obj.animation_data.nla_tracks[blender_recognition.TRACK_NAME]
    assert [s.name.split(".")[0] for s in track.strips] == [iv.label for iv in intervals]


@pytest.mark.slow
def test_train_from_nla_strips(scene_with_motion, tmp_path):
    scene, obj, labels = scene_with_motion
    write_nla_strips(obj, intervals_from_labels(labels), blender_recognition.TRACK_NAME, frame_start=1)
    intervals = blender_recognition.training_intervals(scene, obj, source="strips")
    assert [iv.label for iv in intervals] == [name for name, _ in SEGMENTS]
    classifier, _ = blender_recognition.train_from_timeline(scene, obj, tmp_path / "m.npz", source="strips",
                                                            trees=2, patch_length=9)
    assert len(classifier.classes_) == 3
    with pytest.raises(InputError, match="markers"):
        blender_recognition.training_intervals(scene, obj, source="markers")


@pytest.mark.slow
def test_operators_report_errors_and_run(scene_with_motion, tmp_path):
    scene, _, labels = scene_with_motion
    for cls in ui_recognition.classes[:2]:
        bpy.utils.register_class(cls)
    try:
        with pytest.raises(RuntimeError, match="markers"):
            bpy.ops.articula.train_actions(filepath=str(tmp_path / "m.npz"))
        write_markers(scene, intervals_from_labels(labels), frame_start=1, prefix="action:")
        assert bpy.ops.articula.train_actions(filepath=str(tmp_path / "m.npz"), trees=2,
                                              patch_length=9) == {"FINISHED"}
        assert bpy.ops.articula.recognise_actions(filepath=str(tmp_path / "m.npz")) == {"FINISHED"}
        with pytest.raises(RuntimeError, match="not found"):
            bpy.ops.articula.recognise_actions(filepath=str(tmp_path / "missing.npz"))
    finally:
        for cls in reversed(ui_recognition.classes[:2]):
            bpy.utils.unregister_class(cls)


def test_the_method_list_is_the_registry():
    assert ui_recognition._METHOD_ITEMS == tuple((m.name, m.label, m.description) for m in METHODS.values())
