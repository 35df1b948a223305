"""The keypoint part detector: robust multi-view triangulation, left/right swaps, DD-HPF candidates;
the simulated keypoint source."""

import numpy as np
import pytest

from addon.body.cameras import Camera, CameraRig, default_ring
from addon.body.errors import InputError
from addon.body.skeleton import default_skeleton
from addon.tracking.detection import frame_guidance
from addon.tracking.ik import EFFECTOR_POINTS
from addon.tracking.keypoints import (
    JOINT_INDEX,
    JOINTS,
    MIRROR,
    KeypointNoise,
    KeypointPartDetector,
    fix_swaps,
    joints_from_landmarks,
    simulate_keypoints,
    skeleton_keypoints,
    triangulate,
)

SKELETON = default_skeleton()


def _rig():
    """Four ring cameras, one with lens distortion."""
    cameras = list(default_ring(4))
    c = cameras[1]
    cameras[1] = Camera(c.name, c.width, c.height, c.K, [-0.2, 0.05, 0.001, -0.001, 0.0], c.R, c.t)
    return CameraRig(cameras)


def _pose():
    """An asymmetric pose (left arm forward and up, right knee bent) and its joints (J×3)."""
    pose = SKELETON.rest_pose()
    pose[[2]] = 1.0  # standing on the floor
    for name, value in (("lshoulder_rz", 0.6), ("lshoulder_ry", -0.5), ("lelbow_rz", -0.8), ("rhip_rx", -0.7),
                        ("rknee_rx", 1.0)):
        pose[SKELETON.dof_names.index(name)] = value
    joints = SKELETON.joint_positions(pose[None])[0]
    index = SKELETON.joint_index

    def at(name):
        if name in ("head", "lhand", "rhand"):
            a, b, f = EFFECTOR_POINTS[name]
            return joints[index[a]] * (1 - f) + joints[index[b]] * f
        return joints[index[name]]

    return pose, np.stack([at(n) for n in JOINTS])


def _views(points, rig, noise=0.5, seed=0):
    rng = np.random.default_rng(seed)
    pixels = rig.project(points) + rng.normal(0, noise, (len(rig), len(points), 2))
    return pixels, np.full(pixels.shape[:2], 0.9)


def test_noisy_views_with_an_outlier_and_a_swap_triangulate_within_millimetres():
    rig = _rig()
    truth = _pose()[1]
    pixels, confidences = _views(truth, rig)
    outliers = [JOINT_INDEX["head"], JOINT_INDEX["lhand"], JOINT_INDEX["rknee"]]
    pixels[2, outliers] += [60.0, -45.0]  # view 2's detection failed for three joints
    pixels[1] = pixels[1, MIRROR]  # view 1 has left and right swapped
    fixed, fixed_conf, swaps = fix_swaps(pixels, confidences, rig)
    assert sorted(swaps) == [(rig[1].name, "arms"), (rig[1].name, "legs")]
    points, inliers, errors = triangulate(fixed, fixed_conf, rig)
    distance = np.linalg.norm(points - truth, axis=1)
    assert np.max(distance) < 0.008 and np.mean(distance) < 0.003  # 0.5 px noise is about 2 mm at 3 m
    assert not inliers[2, outliers].any()
    assert inliers[:, [j for j in range(len(JOINTS)) if j not in outliers]].all()
    assert np.all(errors[inliers] < 3.0)


def test_unswapped_views_are_left_alone():
    rig = _rig()
    pixels, confidences = _views(_pose()[1], rig)
    fixed, _, swaps = fix_swaps(pixels, confidences, rig)
    assert swaps == [] and np.array_equal(fixed, pixels)


def test_low_confidence_views_are_left_out_and_single_views_give_nothing():
    rig = _rig()
    truth = _pose()[1]
    pixels, confidences = _views(truth, rig)
    pixels[0, 0] += 200.0
    confidences[0, 0] = 0.1  # ignored: far off but not trusted
    confidences[1:, 1] = 0.0  # joint 1 seen by view 0 only
    points, inliers, _ = triangulate(pixels, confidences, rig)
    assert not inliers[0, 0] and np.linalg.norm(points[0] - truth[0]) < 0.008
    assert np.isnan(points[1]).all() and not inliers[:, 1].any()


@pytest.mark.parametrize("pixels, confidences, problem", [
    (np.zeros((3, 15, 2)), np.zeros((3, 15)), "shape"),
    (np.zeros((4, 15, 3)), np.zeros((4, 15)), "shape"),
    (np.zeros((4, 15, 2)), np.zeros((4, 14)), "confidences"),
])
def test_bad_keypoints_raise_input_errors(pixels, confidences, problem):
    with pytest.raises(InputError, match=problem) as error:
        triangulate(pixels, confidences, _rig(), source="frame 3 keypoints")
    assert "frame 3 keypoints" in str(error.value)


def test_nan_keypoints_count_as_unseen():
    rig = _rig()
    truth = _pose()[1]
    pixels, confidences = _views(truth, rig)
    pixels[3, 4] = np.nan
    points, inliers, _ = triangulate(pixels, confidences, rig)
    assert not inliers[3, 4] and np.linalg.norm(points[4] - truth[4]) < 0.008


def test_mediapipe_landmarks_map_to_joint_pixels():
    landmarks = np.zeros((33, 4))
    landmarks[:, :2] = 0.5
    landmarks[:, 3] = 0.9
    landmarks[7, 0], landmarks[8, 0] = 0.4, 0.6  # ears around the head centre
    landmarks[19, 3] = 0.2  # an unsure index knuckle makes the left hand unsure
    pixels, confidences = joints_from_landmarks(landmarks, 640, 480)
    assert np.allclose(pixels[JOINT_INDEX["head"]], [319.5, 239.5])
    assert confidences[JOINT_INDEX["lhand"]] == pytest.approx(0.2)
    assert confidences[JOINT_INDEX["rhand"]] == pytest.approx(0.9)
    with pytest.raises(InputError, match="33 landmarks"):
        joints_from_landmarks(np.zeros((17, 3)), 640, 480)


def test_detector_candidates_are_assigned_to_the_effectors():
    rig = _rig()
    pose, truth = _pose()
    pixels, confidences = _views(truth, rig)
    pixels[0] = pixels[0, MIRROR]
    detector = KeypointPartDetector(rig, [(pixels, confidences)])
    joints = SKELETON.joint_positions(pose[None])[0]
    found = detector.detect(0, None, joints, SKELETON, None)
    assert len(found.candidates) == 5 and np.all(found.sizes == 4)
    assert found.rejected["limbs with left/right swapped"] == 2
    silhouettes = np.ones((len(rig), rig[0].height, rig[0].width), dtype=bool)
    guidance, _ = frame_guidance(detector, 0, silhouettes, joints, SKELETON, SKELETON.default_lengths)
    for part, joint in (("head", "head"), ("lhand", "lhand"), ("rhand", "rhand"), ("lfoot", "lankle"),
                        ("rfoot", "rankle")):
        assert np.linalg.norm(guidance.targets[part] - truth[JOINT_INDEX[joint]]) < 0.008


def test_mediapipe_finds_no_one_in_an_empty_image():
    pytest.importorskip("mediapipe")
    from addon.tracking.keypoints import MediaPipeKeypoints

    pixels, confidences = MediaPipeKeypoints([[np.full((240, 320, 3), 128, np.uint8)]])[0]
    assert pixels.shape == (1, len(JOINTS), 2) and not confidences.any()


def test_the_keypoint_detector_without_mediapipe_names_the_install_line(monkeypatch, tmp_path):
    import sys

    from addon.tracking.presets import preset
    from addon.tracking.run import part_detector

    for module in ("mediapipe", "mediapipe.python", "mediapipe.python.solutions", "mediapipe.python.solutions.pose"):
        monkeypatch.setitem(sys.modules, module, None)  # as if the extra were not installed
    with pytest.raises(InputError, match=r'articula\[keypoints\]'):
        part_detector(preset("DD-HPF", SKELETON), _rig(), None, tmp_path, kind="keypoints")
    with pytest.raises(InputError, match="unknown part detector"):
        part_detector(preset("DD-HPF", SKELETON), _rig(), None, tmp_path, kind="sonar")


def test_the_keypoint_detector_reads_the_rigs_footage(tmp_path):
    pytest.importorskip("mediapipe")
    import cv2

    from addon.tracking.presets import preset
    from addon.tracking.run import part_detector

    rig = _rig()
    for camera in rig:
        (tmp_path / camera.name).mkdir()
        for t in range(2):
            black = np.zeros((camera.height, camera.width, 3), np.uint8)
            cv2.imwrite(str(tmp_path / camera.name / f"{t:04d}.png"), black)
    detector = part_detector(preset("DD-HPF", SKELETON), rig, None, tmp_path, frames=2, kind="keypoints")
    found = detector.detect(1, None, None, SKELETON, None)
    assert len(found.candidates) == 0 and found.rejected["too few agreeing views"] == 5


def test_skeleton_keypoints_are_the_joints_and_effector_points():
    pose, truth = _pose()
    np.testing.assert_allclose(skeleton_keypoints(SKELETON, SKELETON.joint_positions(pose[None]))[0], truth)


def _simulated(noise, frames=3000, seed=3):
    rig = _rig()
    truth = _pose()[1]
    return rig, rig.project(truth), simulate_keypoints(np.repeat(truth[None], frames, axis=0), rig, noise, seed)


def test_simulated_views_swap_their_labels_at_up_to_nine_percent_of_frames():
    rig, projected, sim = _simulated(KeypointNoise(pixel_noise=0.0, joint_bias=0.0, outlier_rate=0.0, low_share=0.0))
    assert np.all(sim.swap_rates <= 0.09) and sim.swap_rates.max() > 0.02
    share = sim.swapped.mean(axis=0)  # each view's share of swapped frames is its rate
    assert np.all(np.abs(share - sim.swap_rates) <= 4 * np.sqrt(sim.swap_rates * (1 - sim.swap_rates) / 3000) + 1e-3)
    seen = ~sim.missed
    expected = np.where(sim.swapped[..., None, None], projected[None][:, :, MIRROR], projected[None])
    np.testing.assert_allclose(sim.pixels[seen], expected[seen], atol=1e-9)  # mirrored labels, nothing else
    again = simulate_keypoints(np.repeat(_pose()[1][None], 3000, axis=0), rig, KeypointNoise(
        pixel_noise=0.0, joint_bias=0.0, outlier_rate=0.0, low_share=0.0), seed=3)
    assert np.array_equal(again.pixels, sim.pixels) and np.array_equal(again.swapped, sim.swapped)  # seeded


def test_simulated_misses_have_no_confidence_and_come_at_their_rates():
    _, _, sim = _simulated(KeypointNoise(view_miss=0.05, joint_miss=0.02))
    assert np.all(sim.confidences[sim.missed] == 0) and np.all(sim.confidences[~sim.missed] >= 0.1)
    whole = sim.missed.all(axis=2).mean()
    assert 0.04 < whole < 0.06  # whole views
    single = sim.missed[~sim.missed.all(axis=2)].mean()
    assert 0.015 < single < 0.025  # single joints of the other views
    assert np.all((sim.confidences[~sim.missed] >= 0.6) | (sim.confidences[~sim.missed] <= 0.5))


def test_simulated_noise_and_outliers_are_sized_to_the_image():
    rig, projected, sim = _simulated(KeypointNoise(joint_bias=0.0, swap_rate=0.0, view_miss=0.0, joint_miss=0.0,
                                                   outlier_rate=0.05, low_share=0.0))
    diagonal = np.hypot(rig[0].width, rig[0].height)
    residual = np.linalg.norm(sim.pixels - projected[None], axis=-1)
    clean = ~sim.outliers & ~sim.missed  # (an outlier thrown out of the image is a miss)
    sigma = np.sqrt(np.mean(residual[clean] ** 2) / 2)
    assert 0.9 * 0.006 * diagonal < sigma < 1.1 * 0.006 * diagonal
    assert 0.04 < (sim.outliers | sim.missed).mean() < 0.06
    assert np.all(residual[sim.outliers] > 0.05 * diagonal - 5 * 0.006 * diagonal)
    assert np.all(residual[sim.outliers] < 0.25 * diagonal + 5 * 0.006 * diagonal)
