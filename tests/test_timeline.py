"""Intervals: per-frame label runs, and their round trip through markers and NLA strips."""

import numpy as np
import pytest

from addon.body.errors import InputError
from addon.body.intervals import Interval, intervals_from_labels, labels_from_intervals
from addon.body.model_io import load_model, save_model


def test_label_runs_become_intervals_and_back():
    labels = np.array([0, 0, 1, 1, 1, -1, 2, 2])
    conf = np.array([1, 0.5, 1, 1, 0.7, 0, 0.2, 0.4])
    ivs = intervals_from_labels(labels, conf, names=["jog", "squat", "twist"])
    assert [(iv.label, iv.start, iv.end) for iv in ivs] == [("jog", 0, 2), ("squat", 2, 5), ("twist", 6, 8)]
    assert ivs[0].confidence == pytest.approx(0.75)
    back, names = labels_from_intervals(ivs, 8)
    assert [names[v] if v >= 0 else None for v in back] == \
        ["jog", "jog", "squat", "squat", "squat", None, "twist", "twist"]
    with pytest.raises(InputError):
        Interval("x", 4, 4)


def test_model_file_round_trip_and_refusals(tmp_path):
    path = tmp_path / "m.npz"
    save_model(path, "demo", {"delay": 3, "classes": ["a", "b"]}, {"weights": np.arange(6.0).reshape(2, 3)})
    settings, arrays = load_model(path, "demo")
    assert settings == {"delay": 3, "classes": ["a", "b"]}
    np.testing.assert_array_equal(arrays["weights"], np.arange(6.0).reshape(2, 3))
    with pytest.raises(InputError, match="not 'other'"):
        load_model(path, "other")
    np.savez(tmp_path / "plain.npz", x=np.zeros(2))
    with pytest.raises(InputError, match="not an Articula model"):
        load_model(tmp_path / "plain.npz", "demo")
    with pytest.raises(InputError, match="Python objects"):
        save_model(tmp_path / "bad.npz", "demo", {}, {"x": np.array([{}], dtype=object)})


@pytest.mark.bpy
def test_markers_and_strips_round_trip():
    bpy = pytest.importorskip("bpy")
    from addon.blender import armature, timeline
    from addon.body.skeleton import default_skeleton

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 40
    ivs = [Interval("walk", 0, 10), Interval("jump", 10, 25), Interval("walk", 25, 40)]
    timeline.write_markers(scene, ivs, frame_start=1, prefix="act:")
    assert [(iv.label, iv.start, iv.end) for iv in timeline.read_markers(scene, prefix="act:")] == \
        [("walk", 0, 10), ("jump", 10, 25), ("walk", 25, 40)]
    skeleton = default_skeleton()
    obj = armature.create_armature(skeleton)
    poses = np.zeros((40, skeleton.n_dofs))
    poses[:, 2] = 0.95
    armature.bake_poses(obj, poses)
    strips = timeline.write_nla_strips(obj, ivs, "Articula actions")
    assert [s.name for s in strips][0] == "walk"
    back = timeline.read_nla_strips(obj, "Articula actions")
    assert [(iv.label, iv.start, iv.end) for iv in back] == [("walk", 0, 10), ("jump", 10, 25), ("walk", 25, 40)]
