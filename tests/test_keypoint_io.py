"""Keypoint files: written, read back matched to a rig (camera order, image scale, joint order), bad files named."""

import numpy as np
import pytest

from addon.body.cameras import CameraRig, default_ring
from addon.body.errors import InputError
from addon.tracking.keypoint_io import load_keypoints, save_keypoints
from addon.tracking.keypoints import JOINT_INDEX, JOINTS


def _file(tmp_path, rig, frames=3, **changes):
    rng = np.random.default_rng(0)
    pixels = rng.uniform(0, 300, (frames, len(rig), len(JOINTS), 2))
    confidences = rng.uniform(0.2, 1.0, (frames, len(rig), len(JOINTS)))
    fields = dict(pixels=pixels, confidences=confidences, cameras=rig.names,
                  image_sizes=[(c.width, c.height) for c in rig], joints=JOINTS, detector="test")
    fields.update(changes)
    return save_keypoints(tmp_path / "k.npz", **fields), pixels, confidences


def test_a_file_reads_back_in_the_rigs_camera_order_and_scale(tmp_path):
    rig = CameraRig(list(default_ring(3)))
    path, pixels, confidences = _file(tmp_path, rig)
    reordered = CameraRig([rig[2], rig[0]])
    frames = load_keypoints(path, reordered)
    assert len(frames) == 3 and frames.detector == "test"
    p, c = frames[1]
    assert np.allclose(p[0], pixels[1, 2], atol=1e-3) and np.allclose(c[1], confidences[1, 0], atol=1e-6)
    half = CameraRig([camera.scaled(camera.width // 2, camera.height // 2) for camera in rig])
    p_half, _ = load_keypoints(path, half)[0]
    assert np.allclose(p_half, (pixels[0] + 0.5) / 2 - 0.5, atol=1e-3)  # pixel centres scale about the corner


def test_a_subset_of_joints_in_another_order_leaves_the_rest_unseen(tmp_path):
    rig = CameraRig(list(default_ring(2)))
    names = ("rknee", "head")
    path, pixels, _ = _file(tmp_path, rig, pixels=np.ones((2, 2, 2, 2)), confidences=np.full((2, 2, 2), 0.9),
                            joints=names)
    p, c = load_keypoints(path, rig)[0]
    assert c[:, JOINT_INDEX["rknee"]].min() == pytest.approx(0.9) and c[:, JOINT_INDEX["lknee"]].max() == 0


def test_nan_pixels_count_as_unseen(tmp_path):
    rig = CameraRig(list(default_ring(2)))
    pixels = np.full((1, 2, len(JOINTS), 2), 10.0)
    pixels[0, 1, 3] = np.nan
    path, _, _ = _file(tmp_path, rig, pixels=pixels, confidences=np.ones((1, 2, len(JOINTS))))
    p, c = load_keypoints(path, rig)[0]
    assert c[1, 3] == 0 and np.isfinite(p).all()


@pytest.mark.parametrize("changes, problem", [
    (dict(cameras=["a", "b"]), "no keypoints for camera"),
    (dict(joints=("head",) + JOINTS[1:-1] + ("tail",)), "unknown joints"),
    (dict(confidences=np.full((3, 2, len(JOINTS)), 1.5)), "confidences must lie in"),
])
def test_bad_files_name_the_problem(tmp_path, changes, problem):
    rig = CameraRig(list(default_ring(2)))
    path, _, _ = _file(tmp_path, rig, **changes)
    with pytest.raises(InputError, match=problem) as error:
        load_keypoints(path, rig)
    assert "k.npz" in str(error.value)


def test_a_file_that_is_not_a_keypoint_file_is_named(tmp_path):
    np.savez(tmp_path / "other.npz", poses=np.zeros((2, 3)))
    with pytest.raises(InputError, match="not a keypoint file"):
        load_keypoints(tmp_path / "other.npz", CameraRig(list(default_ring(2))))
    with pytest.raises(InputError, match="pixels must be"):
        save_keypoints(tmp_path / "bad.npz", np.zeros((2, 3)), np.zeros(2), ["a"], [(1, 1)])
