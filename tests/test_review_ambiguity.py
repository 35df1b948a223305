"""Competing hypotheses per frame: the exchanged and turned poses, the widened spread and the ambiguous flag
(issue 18, item 4)."""

import cv2
import numpy as np
import pytest

from addon.body.cameras import default_ring
from addon.body.skeleton import default_skeleton
from addon.tracking.ambiguity import (
    HYPOTHESES,
    HypothesisCheck,
    alternative_poses,
    check_hypotheses,
    uncovered_share,
    widened_spread,
)
from addon.tracking.filter import FrameDiagnostics, ParticleSet
from addon.tracking.likelihood import SilhouetteLikelihood
from addon.tracking.presets import preset
from addon.tracking.render import CapsuleRenderer
from addon.tracking.review import (
    AMBIGUOUS_MM,
    REASONS,
    UNCOVERED_SHARE,
    saved_track_flags,
    track_flags,
)
from addon.tracking.track import TrackResult, summary, track, write_outputs

SKELETON = default_skeleton()


def one_arm_forward(skeleton):
    """Standing at the origin in the rest T-pose, the left arm swung 80° forward about the vertical."""
    pose = np.zeros(skeleton.n_dofs)
    pose[2] = 1.0
    pose[skeleton.dof_index("lshoulder_rz")] = np.radians(-80.0)
    return skeleton.clip_to_limits(pose)


def test_exchanged_arms_put_each_arm_at_the_mirror_of_the_other():
    pose = one_arm_forward(SKELETON)
    arms, legs, _ = SKELETON.joint_positions(alternative_poses(SKELETON, pose))
    joints = SKELETON.joint_positions(pose)[0]
    mirrored = SKELETON.mirror_points(joints)  # at the origin facing −y, the body's mirror is x → −x
    for name in ("lelbow", "lwrist", "relbow", "rwrist"):
        j = SKELETON.joint_index[name]
        np.testing.assert_allclose(arms[j], mirrored[j], atol=1e-9)
    np.testing.assert_allclose(legs, joints, atol=1e-9)  # legs straight and alike: nothing to exchange
    assert len(HYPOTHESES) == 3


def test_the_turned_pose_is_the_reflection_through_the_bodys_coronal_plane():
    rng = np.random.default_rng(3)
    pose = SKELETON.sample_poses(1, rng, spread=0.3)[0]
    pose[:3] = (0.4, -0.2, 1.0)
    joints = SKELETON.joint_positions(pose)[0]
    turned = SKELETON.joint_positions(alternative_poses(SKELETON, pose)[2])[0]
    hips = joints[SKELETON.joint_index["lhip"]] - joints[SKELETON.joint_index["rhip"]]
    forward = np.array([hips[1], -hips[0], 0.0]) / np.hypot(hips[0], hips[1])  # ⟂ the hips, horizontal
    source = joints[SKELETON.joint_mirror]
    reflected = source - 2 * ((source - joints[0]) @ forward)[:, None] * forward
    assert np.abs(turned - reflected).max() < 0.02  # m; the facing direction is the root's, not the hips'


@pytest.fixture(scope="module")
def scene():
    rig = default_ring(4, width=160, height_px=120)
    renderer = CapsuleRenderer(SKELETON, rig)
    return rig, renderer


def likelihood_of(silhouettes, rig, renderer):
    return SilhouetteLikelihood(silhouettes, SKELETON, SKELETON.default_lengths, renderer, rig)


def test_a_track_on_the_exchanged_arms_widens_the_spread_and_is_flagged(scene):
    rig, renderer = scene
    pose = one_arm_forward(SKELETON)
    exchanged = alternative_poses(SKELETON, pose)[0]
    likelihood = likelihood_of(renderer(pose[None], SKELETON.default_lengths)[0], rig, renderer)
    right = check_hypotheses(likelihood, SKELETON, pose)
    wrong = check_hypotheses(likelihood, SKELETON, exchanged)  # a confident track on the wrong arms
    assert right.margin > 0.5 and right.shift_mm < 0.2 * AMBIGUOUS_MM  # the raised arm is seen: no weight on the exchange
    assert wrong.margin < -0.5 and wrong.shift_mm > AMBIGUOUS_MM  # its exchange explains the views better
    wrist = SKELETON.joint_index["lwrist"]
    distance_mm = 1000 * wrong.distances[0, wrist]
    assert distance_mm > 500  # the wrist moves from forward to the side
    spread = widened_spread(np.full(SKELETON.n_joints, 30.0), wrong)
    assert spread[wrist] > distance_mm
    assert np.allclose(widened_spread(np.full(SKELETON.n_joints, 30.0), right), 30.0, atol=5.0)


def test_a_limb_left_out_is_uncovered_foreground_and_a_broader_body_is_not(scene):
    rig, renderer = scene
    pose = one_arm_forward(SKELETON)
    observed = renderer(pose[None], SKELETON.default_lengths)[0]
    broader = np.stack([cv2.dilate(v.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) for v in observed])
    arm_down = pose.copy()
    arm_down[SKELETON.dof_index("lshoulder_rz")] = 0.0  # the estimate keeps the arm at the side
    assert np.nanmax(uncovered_share(likelihood_of(observed, rig, renderer), pose)) == 0.0
    assert np.nanmax(uncovered_share(likelihood_of(broader, rig, renderer), pose)) < 0.01  # 1 px slivers opened away
    missed = uncovered_share(likelihood_of(observed, rig, renderer), arm_down)
    assert np.nanmax(missed) > UNCOVERED_SHARE  # the forward arm, seen from the side views
    check = check_hypotheses(likelihood_of(observed, rig, renderer), SKELETON, arm_down)
    assert check.uncovered == pytest.approx(np.nanmax(missed))


def test_the_check_sees_through_the_keypoint_term(scene):
    from addon.tracking.keypoints import simulate_keypoints, skeleton_keypoints
    from addon.tracking.likelihood import KeypointCost, KeypointLikelihood

    rig, renderer = scene
    pose = one_arm_forward(SKELETON)
    arm_down = pose.copy()
    arm_down[SKELETON.dof_index("lshoulder_rz")] = 0.0
    inner = likelihood_of(renderer(pose[None], SKELETON.default_lengths)[0], rig, renderer)
    points = skeleton_keypoints(SKELETON, SKELETON.joint_positions(pose[None]))
    simulated = simulate_keypoints(points, rig, seed=0)
    fused = KeypointLikelihood(inner, KeypointCost(simulated.pixels[0], simulated.confidences[0], SKELETON, rig))
    alone, through = check_hypotheses(inner, SKELETON, arm_down), check_hypotheses(fused, SKELETON, arm_down)
    assert through.uncovered == pytest.approx(alone.uncovered) and through.uncovered > UNCOVERED_SHARE


def test_widened_spread_adds_the_weighted_distances_in_quadrature():
    distances = np.zeros((3, SKELETON.n_joints))
    distances[0, 5], distances[1, 5] = 0.3, 0.4
    check = HypothesisCheck(1.0, np.array([1.0, 1.2, 2.0]), distances, np.array([1.0, 0.25, 0.0]))
    spread = widened_spread(np.full(SKELETON.n_joints, 40.0), check)
    np.testing.assert_allclose(spread[5], np.sqrt(40 ** 2 + 300 ** 2 + 0.25 * 400 ** 2))
    assert spread[4] == 40.0 and check.shift_mm == pytest.approx(300 + 0.25 * 400)
    assert check.margin == pytest.approx(0.0)


def test_the_result_keeps_the_posterior_spread_and_old_tracks_still_flag():
    result = TrackResult.allocate(3, SKELETON, 1, SKELETON.default_lengths)
    particles = ParticleSet(np.tile(one_arm_forward(SKELETON), (4, 1)), np.full(4, 0.25))
    diagnostics = FrameDiagnostics(observed=True)
    diagnostics.survival, diagnostics.betas = [1.0], [1.0]
    distances = np.zeros((3, SKELETON.n_joints))
    distances[0, SKELETON.joint_index["lwrist"]] = 0.6
    check = HypothesisCheck(1.0, np.array([1.01, 3.0, 3.0]), distances, np.array([0.8, 0.0, 0.0]))
    result.record(0, SKELETON, particles, particles.states[0], diagnostics, 0.1, check)
    unobserved = FrameDiagnostics(observed=False)
    unobserved.survival, unobserved.betas = [1.0], [0.0]
    result.record(1, SKELETON, particles, particles.states[0], unobserved, 0.1)
    assert result.posterior_spread_mm[:2].max() == pytest.approx(0.0, abs=1e-6)
    assert result.spread_mm[0, SKELETON.joint_index["lwrist"]] == pytest.approx(1000 * 0.6 * np.sqrt(0.8))
    assert np.isnan(result.hypothesis_margin[1]) and result.hypothesis_shift_mm[0] == pytest.approx(480.0)
    assert track_flags(result)["ambiguous"] == [0]
    saved = result.arrays()
    assert saved_track_flags(saved)["ambiguous"] == [0]
    old = {k: v for k, v in saved.items() if k not in ("posterior_spread_mm", "hypothesis_margin",
                                                        "hypothesis_shift_mm", "uncovered_share")}
    flags = saved_track_flags(old)
    assert flags["ambiguous"] == [] and flags["unobserved"] == [1] and set(flags) == set(REASONS)


@pytest.mark.slow
def test_a_tracked_take_records_the_check_on_every_frame(scene, tmp_path):
    rig, renderer = scene
    truth = np.tile(one_arm_forward(SKELETON), (3, 1))
    truth[:, 0] = [0.0, 0.02, 0.04]
    silhouettes = renderer(truth, SKELETON.default_lengths)
    result = track(silhouettes, SKELETON, rig, renderer, truth[0], preset("HPF", SKELETON, evaluations=300), seed=1)
    # clean silhouettes of an asymmetric pose: every exchanged or turned pose explains them worse
    assert np.isfinite(result.hypothesis_margin).all() and (result.hypothesis_margin > 0.1).all()
    assert np.isfinite(result.uncovered_share).all()
    assert (result.spread_mm >= result.posterior_spread_mm - 1e-9).all()
    assert (result.spread_mm > result.posterior_spread_mm + 1.0).any()
    paths = write_outputs(result, SKELETON, tmp_path)
    saved = dict(np.load(paths["arrays"]))
    np.testing.assert_allclose(saved["posterior_spread_mm"], result.posterior_spread_mm)
    flags = saved_track_flags(saved)["ambiguous"]
    assert flags == track_flags(result)["ambiguous"] == summary(result, SKELETON)["ambiguous_frames"]
    assert flags == np.flatnonzero(result.hypothesis_shift_mm > AMBIGUOUS_MM).tolist()
