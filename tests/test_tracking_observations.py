"""Silhouettes from footage: running Gaussian average with shadow suppression, MOG2/KNN, files."""

import cv2
import numpy as np
import pytest

from addon.body.cameras import default_ring
from addon.body.errors import InputError
from addon.tracking.observations import (clean, foreground_ratio, load_views, read_silhouettes,
                                         silhouettes_from_footage, stack_views)


def footage(frames=6, seed=0):
    """A textured background, a bright moving square (the subject) and a shadow beside it."""
    rng = np.random.default_rng(seed)
    plate = rng.integers(60, 200, size=(60, 80, 3)).astype(np.uint8)
    video, truth = [], []
    for t in range(frames):
        frame = np.clip(plate.astype(int) + rng.normal(0, 2, plate.shape), 0, 255)
        mask = np.zeros((60, 80), bool)
        mask[15:45, 10 + 5 * t:30 + 5 * t] = True
        frame[mask] = [230, 40, 40]
        shadow = np.zeros_like(mask)
        shadow[45:55, 10 + 5 * t:30 + 5 * t] = True
        frame[shadow] = plate[shadow] * 0.6  # darker, same chromaticity
        video.append(frame.astype(np.uint8))
        truth.append(mask)
    return plate, video, np.stack(truth)


def iou(a, b):
    return (a & b).sum() / (a | b).sum()


def test_running_gaussian_with_shadow_suppression():
    plate, video, truth = footage()
    masks = silhouettes_from_footage(video, plate, method="gaussian")
    assert all(iou(m, t) > 0.95 for m, t in zip(masks, truth))
    ratio = foreground_ratio(masks[:, None])
    np.testing.assert_allclose(ratio[:, 0], truth.mean(axis=(1, 2)), atol=0.01)


@pytest.mark.parametrize("method", ["mog2", "knn"])
def test_opencv_subtractors(method):
    plate, video, truth = footage()
    masks = silhouettes_from_footage(video, plate, method=method)
    assert iou(masks[-1], truth[-1]) > 0.8


def test_cleanup_removes_specks_and_fills_holes():
    mask = np.zeros((50, 50), bool)
    mask[10:40, 10:40] = True
    mask[20, 20] = False
    mask[2, 45] = True
    cleaned = clean(mask)
    assert cleaned[20, 20] and not cleaned[2, 45]


def test_silhouette_folders_per_camera(tmp_path):
    rig = default_ring(2, width=80, height_px=60)
    folders = {}
    for c, name in enumerate(rig.names):
        folder = tmp_path / name
        folder.mkdir()
        for t in range(3):
            image = np.zeros((120, 160), np.uint8)  # twice the calibrated size: resized
            image[20 + c:60, 40:80 + t] = 255
            cv2.imwrite(str(folder / f"{t:04d}.png"), image)
        folders[name] = folder
    views = load_views(folders, rig)
    assert views.shape == (3, 2, 60, 80) and views.dtype == bool
    assert read_silhouettes(folders["cam_0"]).shape == (3, 120, 160)
    with pytest.raises(InputError, match="cameras without silhouettes/footage: cam_1"):
        load_views({"cam_0": folders["cam_0"]}, rig)
    with pytest.raises(InputError, match="paths for cameras without calibration: cam_9"):
        load_views({**folders, "cam_9": folders["cam_0"]}, rig)
    (folders["cam_1"] / "0002.png").unlink()
    with pytest.raises(InputError, match="frame counts differ across cameras: cam_0: 3, cam_1: 2"):
        load_views(folders, rig)


def test_bad_footage():
    with pytest.raises(InputError, match="needs a background plate"):
        silhouettes_from_footage([np.zeros((4, 4, 3))], None, method="gaussian")
    stacked = stack_views([np.ones((2, 4, 4), bool), np.ones((2, 5, 3), bool)], ["a", "b"])
    assert stacked.shape == (2, 2, 5, 4)  # one canvas; each view in its top-left corner
    assert stacked[:, 0].sum() == 2 * 16 and stacked[:, 1].sum() == 2 * 15 and not stacked[:, 1, :, 3].any()


def test_the_likelihood_refuses_masks_of_another_size_than_their_cameras():
    from addon.body.skeleton import default_skeleton
    from addon.tracking.likelihood import SilhouetteLikelihood

    skeleton = default_skeleton()
    rig = default_ring(2, width=80, height_px=60)
    with pytest.raises(InputError, match="silhouettes of 160×120 for cameras of cam_0: 80×60, cam_1: 80×60"):
        SilhouetteLikelihood(np.zeros((2, 120, 160), bool), skeleton, skeleton.default_lengths, None, rig)


def test_the_floor_penalises_joints_under_it_and_nothing_else():
    from addon.body.skeleton import default_skeleton
    from addon.tracking.likelihood import SilhouetteLikelihood
    from addon.tracking.render import CapsuleRenderer

    skeleton = default_skeleton()
    rig = default_ring(2, width=80, height_px=60)
    frame = np.zeros((2, 60, 80), bool)
    frame[:, 20:40, 30:50] = True
    renderer = CapsuleRenderer(skeleton, rig)
    standing = skeleton.rest_pose()
    standing[2] = 0.95  # feet above z = 0
    sunk = standing.copy()
    sunk[2] -= 0.2
    free, floored = (SilhouetteLikelihood(frame, skeleton, skeleton.default_lengths, renderer, rig, floor=floor)
                     for floor in (None, 0.0))
    assert floored.cost(standing[None])[0] == pytest.approx(free.cost(standing[None])[0])
    under = np.clip(-skeleton.joint_positions(sunk[None])[0, :, 2], 0, None).sum()
    assert under > 0
    assert floored.cost(sunk[None])[0] == pytest.approx(free.cost(sunk[None])[0] + 20.0 * under)
