"""Keypoints fused with silhouettes (issue 23): the keypoint term, the tracker with it, the first pose
and recovery from keypoints, and ``track --keypoints``."""

import json

import numpy as np
import pytest

from addon.body.calibration_io import read_calibration
from addon.body.errors import InputError
from addon.body.skeleton import default_skeleton
from addon.tracking.first_pose import keypoint_first_pose, keypoint_frames_scale
from addon.tracking.keypoint_io import load_keypoints
from addon.tracking.keypoints import MIRROR, write_simulated_keypoints
from addon.tracking.likelihood import (
    KEYPOINT_SWAP_PENALTY,
    KeypointCost,
    KeypointLikelihood,
    SilhouetteLikelihood,
    keypoint_view_weights,
)
from addon.tracking.observations import silhouette_views
from addon.tracking.presets import preset
from addon.tracking.recovery import Recovery, reinitialise_from_keypoints
from addon.tracking.render import CapsuleRenderer
from addon.tracking.synth import read_ground_truth
from addon.tracking.track import track
from headless_runner.cli import main

SKELETON = default_skeleton()
MPJPE_JOINTS = [SKELETON.joint_index[j] for j in ("lshoulder", "rshoulder", "lelbow", "relbow", "lwrist", "rwrist",
                                                  "lhip", "rhip", "lknee", "rknee", "lankle", "rankle")]


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """12 frames of one arm punching, a subject 5 % taller than the default body, eroded silhouettes,
    4 cameras at 320×240, and its simulated keypoints (swaps, misses, outliers, noise)."""
    folder = tmp_path_factory.mktemp("keypoint_tracking") / "take"
    assert main(["synth", "--out", str(folder), "--actions", "punch:12", "--cameras", "4", "--width", "320",
                 "--height", "240", "--seed", "3", "--scale", "1.05", "--erode", "1"]) == 0
    simulated = write_simulated_keypoints(folder, folder / "keypoints.npz", seed=2)
    rig = read_calibration(next(folder.glob("calibration.*")))
    return folder, rig, read_ground_truth(folder), load_keypoints(folder / "keypoints.npz", rig), simulated


def _mpjpe(joints, truth):
    """MPJPE-12 per frame (mm)."""
    return 1000 * np.linalg.norm(joints[..., MPJPE_JOINTS, :] - truth[..., MPJPE_JOINTS, :], axis=-1).mean(axis=-1)


def _arms_swapped(pose):
    """The pose with the left and right arms' configurations exchanged."""
    mirrored = pose[SKELETON.mirror_permutation] * SKELETON.mirror_sign
    arms = [d for j in ("lshoulder", "lelbow", "rshoulder", "relbow") for d in SKELETON.joint_dofs(j)]
    out = pose.copy()
    out[arms] = mirrored[arms]
    return out


def test_simulated_keypoint_file_matches_the_take(take):
    _, _, truth, keypoints, simulated = take
    assert len(keypoints) == len(truth.poses) and "simulated" in keypoints.detector
    pixels, confidences = keypoints[4]
    np.testing.assert_allclose(pixels, simulated.pixels[4], atol=1e-3)  # float32 in the file
    np.testing.assert_allclose(confidences, simulated.confidences[4], atol=1e-6)


def test_the_keypoint_term_prefers_the_true_arms_even_with_a_view_swapped(take):
    _, rig, truth, keypoints, _ = take
    t = 8  # the punch is out
    pixels, confidences = keypoints[t]
    pose = truth.poses[t]
    costs = KeypointCost(pixels, confidences, SKELETON, rig)
    joints = SKELETON.joint_positions(np.stack([pose, _arms_swapped(pose)]), truth.bone_lengths)
    true_cost, swapped_cost = costs.cost(joints)
    assert true_cost < swapped_cost - 0.5
    pixels, confidences = pixels.copy(), confidences.copy()
    pixels[0], confidences[0] = pixels[0, MIRROR], confidences[0, MIRROR]  # the front view's labels swapped
    relabelled = KeypointCost(pixels, confidences, SKELETON, rig).cost(joints)
    assert relabelled[0] <= true_cost + KEYPOINT_SWAP_PENALTY  # at most λ for the swapped view
    assert relabelled[0] < relabelled[1] - 0.3  # the three other views still settle the arms


def test_a_layers_region_keeps_the_keypoints_of_its_joints(take):
    folder, rig, truth, keypoints, _ = take
    silhouettes = silhouette_views(folder, rig)[8]
    renderer = CapsuleRenderer(SKELETON, rig)
    fused = KeypointLikelihood(SilhouetteLikelihood(silhouettes, SKELETON, truth.bone_lengths, renderer, rig),
                               KeypointCost(*keypoints[8], SKELETON, rig), weight=3.0)
    pose = truth.poses[8]
    moved = pose.copy()
    moved[SKELETON.joint_dofs("relbow")] += 0.8  # the right forearm moves
    left_arm = fused.region([SKELETON.joint_index["lshoulder"]], pose)
    joints = SKELETON.joint_positions(np.stack([pose, moved]), truth.bone_lengths)
    inside = fused.keypoints.cost(joints, left_arm.joints)
    assert inside[0] == pytest.approx(inside[1])  # the left arm's layer does not see the right forearm
    whole = fused.keypoints.cost(joints)
    assert whole[1] > whole[0] + 0.1
    assert fused.cost(moved[None])[0] > fused.likelihood.cost(moved[None])[0]  # the term adds to the silhouettes


def _nearby_poses(pose, count=6, seed=0):
    """The pose and ``count`` − 1 poses around it (root moved up to 10 cm, joints up to 0.3 rad)."""
    rng = np.random.default_rng(seed)
    poses = np.repeat(pose[None], count, axis=0)
    poses[1:, :3] += rng.uniform(-0.1, 0.1, (count - 1, 3))
    poses[1:, 6:] += rng.uniform(-0.3, 0.3, (count - 1, len(pose) - 6))
    return poses


def test_view_weights_scale_each_views_silhouette_term(take):
    folder, rig, truth, _, _ = take
    silhouettes = silhouette_views(folder, rig)[8]
    renderer = CapsuleRenderer(SKELETON, rig)
    plain = SilhouetteLikelihood(silhouettes, SKELETON, truth.bone_lengths, renderer, rig)
    poses = _nearby_poses(truth.poses[8])
    full = plain.cost(poses)
    np.testing.assert_array_equal(plain.with_view_weights(np.ones(len(rig))).cost(poses), full)
    blank = silhouettes.copy()
    blank[1] = False
    without = SilhouetteLikelihood(blank, SKELETON, truth.bone_lengths, renderer, rig).cost(poses)
    assert np.all(full - without > 0.05)  # view 1's term, a share of its foreground explained wrongly
    half = plain.with_view_weights(np.array([1.0, 0.5, 1.0, 1.0])).cost(poses)
    np.testing.assert_allclose(full - half, 0.5 * (full - without), rtol=1e-9)
    np.testing.assert_allclose(plain.with_view_weights(np.array([1.0, 0.0, 1.0, 1.0])).cost(poses), without,
                               rtol=1e-9)
    with pytest.raises(InputError, match="view weights"):
        plain.with_view_weights(np.array([1.0, 2.0, 1.0, 1.0]))


def test_a_silhouette_that_contradicts_the_keypoints_is_down_weighted(take):
    folder, rig, truth, keypoints, _ = take
    t = 8
    silhouettes = silhouette_views(folder, rig)[t]
    pixels, confidences = keypoints[t]
    inside, near, weights = keypoint_view_weights(silhouettes, pixels, confidences, rig)
    assert np.all(inside >= 0.85) and np.all(near >= 0.95) and np.all(weights == 1.0)  # the take's own masks agree
    bad = silhouettes.copy()
    bad[1] = np.roll(silhouettes[1], 100, axis=1)  # view 1 sees a body 100 px (≈ 1 m) to the side
    bad[2] |= np.roll(silhouettes[2], 90, axis=1)  # view 2 sees a second body beside the tracked one
    inside, near, weights = keypoint_view_weights(bad, pixels, confidences, rig)
    assert inside[1] < 0.2 and weights[1] == 0.0
    assert inside[2] >= 0.85 and 0.4 < near[2] < 0.65 and 0.1 < weights[2] < 0.7
    assert np.all(weights[[0, 3]] == 1.0)
    renderer = CapsuleRenderer(SKELETON, rig)
    poses = _nearby_poses(truth.poses[t])
    cost = KeypointCost(pixels, confidences, SKELETON, rig)
    fused = KeypointLikelihood(SilhouetteLikelihood(bad, SKELETON, truth.bone_lengths, renderer, rig), cost, 3.0)
    np.testing.assert_allclose(fused.view_weights, weights)
    blank = bad.copy()
    blank[1] = False  # weight 0: as if the view had no silhouette
    left_out = SilhouetteLikelihood(blank, SKELETON, truth.bone_lengths, renderer, rig).with_view_weights(weights)
    np.testing.assert_allclose(fused.cost(poses), left_out.cost(poses) + 3.0 * cost.cost(
        SKELETON.joint_positions(poses, truth.bone_lengths)), rtol=1e-9)
    unweighted = KeypointLikelihood(SilhouetteLikelihood(bad, SKELETON, truth.bone_lengths, renderer, rig), cost, 3.0,
                                    weigh_views=False)
    assert unweighted.view_weights is None and np.all(unweighted.cost(poses) > fused.cost(poses))


def test_weight_zero_is_the_silhouette_tracker(take):
    folder, rig, truth, keypoints, _ = take
    silhouettes = silhouette_views(folder, rig)[:3]
    config = preset("HPF", SKELETON, evaluations=300)
    renderer = CapsuleRenderer(SKELETON, rig)
    plain = track(silhouettes, SKELETON, rig, renderer, truth.poses[0], config, bone_lengths=truth.bone_lengths)
    unused = track(silhouettes, SKELETON, rig, renderer, truth.poses[0], config, bone_lengths=truth.bone_lengths,
                   keypoints=keypoints, keypoint_weight=0.0)
    assert np.array_equal(plain.poses, unused.poses)
    with pytest.raises(InputError, match="keypoint frames"):
        track(silhouette_views(folder, rig), SKELETON, rig, renderer, truth.poses[0], config,
              keypoints=keypoints.window(0, 5), keypoint_weight=1.0)


@pytest.mark.slow
def test_keypoints_settle_the_punching_arm_that_silhouettes_lose(take):
    folder, rig, truth, keypoints, _ = take
    silhouettes = silhouette_views(folder, rig)
    config = preset("HPF", SKELETON, evaluations=1000)
    renderer = CapsuleRenderer(SKELETON, rig)
    errors = {}
    for weight in (0.0, 3.0):
        result = track(silhouettes, SKELETON, rig, renderer, truth.poses[0], config, bone_lengths=truth.bone_lengths,
                       likelihood_options={"floor": 0.0}, keypoints=keypoints, keypoint_weight=weight)
        errors[weight] = _mpjpe(result.joint_positions, truth.joint_positions)
    # measured: silhouettes alone 90 mm (the punching forearm lost in front of the torso), fused 53 mm (max 71)
    assert errors[3.0].mean() < errors[0.0].mean() - 25
    assert errors[3.0].mean() < 60 and errors[3.0].max() < 90


@pytest.mark.slow
def test_keypoints_hold_the_track_when_every_silhouette_follows_someone_else(take):
    folder, rig, truth, keypoints, _ = take
    silhouettes = silhouette_views(folder, rig)
    silhouettes[4:] = np.roll(silhouettes[4:], 100, axis=3)  # from frame 4 the masks show a body ≈ 1 m aside
    config = preset("HPF", SKELETON, evaluations=600)
    result = track(silhouettes, SKELETON, rig, CapsuleRenderer(SKELETON, rig), truth.poses[0], config,
                   bone_lengths=truth.bone_lengths, likelihood_options={"floor": 0.0}, keypoints=keypoints,
                   keypoint_weight=3.0)
    errors = _mpjpe(result.joint_positions, truth.joint_positions)
    # measured: 63 mm over frames 4–11, max 74 (every view's silhouette weighs 0 from frame 4); the same run
    # with the views unweighted follows the masks away: 270 mm, 556 mm by frame 11
    assert errors[4:].mean() < 80 and errors.max() < 110


def test_the_first_pose_from_keypoints_is_near_the_truth(take):
    folder, rig, truth, keypoints, _ = take
    silhouettes = silhouette_views(folder, rig)[0]
    found = keypoint_first_pose(*keypoints[0], silhouettes, rig, SKELETON, CapsuleRenderer(SKELETON, rig),
                                preset("HPF", SKELETON, evaluations=1000), refine_passes=3, floor=0.0)
    joints = SKELETON.joint_positions(found.pose[None], found.bone_lengths)[0]
    # measured 56 mm (the fit to the joints alone: 25 mm; the refinement trades it for the silhouettes, whose
    # collision term penalises the guard's fists at the chin); the frame's DLT: 36 mm
    assert _mpjpe(joints, truth.joint_positions[0]) < 65
    assert found.summary["method"].startswith("keypoints") and abs(found.summary["length_scale"] - 1.05) < 0.05
    no_torso = np.zeros_like(keypoints[0][1])
    with pytest.raises(InputError, match="torso"):
        keypoint_first_pose(keypoints[0][0], no_torso, silhouettes, rig, SKELETON, CapsuleRenderer(SKELETON, rig),
                            preset("HPF", SKELETON, evaluations=300))


def test_the_body_is_scaled_over_the_first_frames_keypoints(take):
    _, rig, _, keypoints, _ = take
    single = np.array([keypoint_frames_scale(SKELETON, [keypoints[t]], rig) for t in range(len(keypoints))])
    pooled = keypoint_frames_scale(SKELETON, [keypoints[t] for t in range(len(keypoints))], rig)
    # measured: one frame 0.99–1.07 for the subject's 1.05, the 12 frames pooled 1.027 (the simulated
    # per-joint offsets stay: they are the same in every frame)
    assert abs(pooled - 1.05) < 0.035 and np.abs(single - 1.05).max() > abs(pooled - 1.05) + 0.02


def test_recovery_reinitialises_from_the_frames_keypoints(take):
    folder, rig, truth, keypoints, _ = take
    t = 6
    recovery = Recovery(evaluations=1000, refine_passes=2)
    pose = reinitialise_from_keypoints(recovery, *keypoints[t], silhouette_views(folder, rig)[t], rig, SKELETON,
                                       CapsuleRenderer(SKELETON, rig), truth.bone_lengths, seed=0, floor=0.0)
    # measured 50 mm (the frame's DLT: 57 mm, a view's swap undone wrongly)
    assert _mpjpe(SKELETON.joint_positions(pose[None], truth.bone_lengths)[0], truth.joint_positions[t]) < 70
    unseen = np.zeros_like(keypoints[t][1])
    assert reinitialise_from_keypoints(recovery, keypoints[t][0], unseen, silhouette_views(folder, rig)[t], rig,
                                       SKELETON, CapsuleRenderer(SKELETON, rig), truth.bone_lengths, seed=0) is None


@pytest.mark.slow
def test_track_with_keypoints_fits_the_first_pose_and_says_how(take, tmp_path, capsys):
    folder, _, truth, _, _ = take
    calibration = str(next(folder.glob("calibration.*")))
    out = tmp_path / "fused"
    assert main(["track", "--silhouettes", str(folder), "--calibration", calibration, "--keypoints",
                 str(folder / "keypoints.npz"), "--preset", "DD-HPF", "--detector", "keypoints", "--evaluations",
                 "600", "--frames", "3", "--no-blend", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "fitting it to the triangulated keypoints of frame 0" in printed and "keypoint term weight 3" in printed
    stated = json.loads((out / "summary.json").read_text())
    assert stated["first_pose"]["method"].startswith("keypoints") and "detection" in stated
    assert stated["keypoints"]["weight"] == 3.0 and stated["keypoints"]["detector"].startswith("simulated")
    with np.load(out / "track.npz") as result:
        assert _mpjpe(result["joint_positions"], truth.joint_positions[:3]).mean() < 80


@pytest.mark.parametrize("content, problem", [(b"not a zip", "not a readable .npz"),
                                              (None, "no keypoints for camera")])
def test_a_bad_keypoint_file_is_a_one_line_error(take, tmp_path, capsys, content, problem):
    folder = take[0]
    path = tmp_path / "keypoints.npz"
    if content is None:  # a keypoint file of other cameras
        with np.load(folder / "keypoints.npz") as data:
            arrays = dict(data)
        arrays["cameras"] = np.array([f"other_{k}" for k in range(len(arrays["cameras"]))])
        np.savez(path, **arrays)
    else:
        path.write_bytes(content)
    assert main(["track", "--synth", str(folder), "--keypoints", str(path), "--no-blend",
                 "--out", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err.strip()
    assert problem in error and str(path) in error and len(error.splitlines()) == 1


def test_a_lost_track_restarts_from_the_keypoints_not_the_hull(take, monkeypatch):
    import addon.tracking.recovery as recovery_module
    from addon.tracking.filter import LayeredParticleFilter
    from addon.tracking.track import (
        KeypointCues,
        Recoverer,
        TrackResult,
        _frame_likelihood,
    )

    folder, rig, truth, keypoints, _ = take
    t, renderer = 6, CapsuleRenderer(SKELETON, rig)
    config = preset("HPF", SKELETON, evaluations=300)
    engine = LayeredParticleFilter(config, SKELETON.lower, SKELETON.upper, SKELETON.mirror_permutation,
                                   SKELETON.mirror_sign)
    result = TrackResult.allocate(len(truth.poses), SKELETON, len(config.layers), truth.bone_lengths)
    result.lost, result.outside = np.zeros(len(truth.poses), int), np.zeros(len(truth.poses))
    result.attempted, result.recovered = np.zeros(len(truth.poses), bool), np.zeros(len(truth.poses), bool)
    wrong = truth.poses[:t].copy()
    wrong[:, 0] += 0.4  # the track slid off the body ...
    result.poses[:t], result.joint_positions[:t] = wrong, SKELETON.joint_positions(wrong, truth.bone_lengths)
    result.lost[t - 1] = 1  # ... and frame t − 1 was judged lost
    cues = KeypointCues(keypoints, rig, 3.0)
    likelihood = _frame_likelihood(silhouette_views(folder, rig), t, SKELETON, truth.bone_lengths, renderer, rig,
                                   {"floor": 0.0}, cues)
    result.cost = np.full(len(truth.poses), likelihood.cost(truth.poses[t][None])[0])  # the level on the body
    monkeypatch.setattr(recovery_module, "reinitialise", lambda *args, **kwargs: pytest.fail("the hull was used"))
    recoverer = Recoverer(Recovery(evaluations=600, refine_passes=2), engine, 0, cues)
    particles = recoverer.restart(t, np.random.default_rng(0), engine.initial_set(wrong[-1], np.random.default_rng(1)),
                                  likelihood, result, renderer)
    assert result.attempted[t] and result.recovered[t]
    start = SKELETON.joint_positions(particles.states[:1], truth.bone_lengths)[0]
    assert _mpjpe(start, truth.joint_positions[t]) < 80  # back on the body (the wrong track: 400 mm off)
