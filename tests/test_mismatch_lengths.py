"""Bone lengths given with the first pose are kept, and length estimation lands on known lengths (issue 18)."""

import numpy as np
import pytest

from addon.body.cameras import default_ring
from addon.body.motion_io.bvh import write_bvh
from addon.body.pose_files import motion_body
from addon.body.procedural import walk
from addon.body.skeleton import default_skeleton
from addon.tracking.likelihood import SilhouetteLikelihood
from addon.tracking.render import CapsuleRenderer
from addon.tracking.track import LENGTH_GROUPS, estimate_bone_lengths

# a subject of other proportions than the default body: long legs, short arms, a longer torso
FACTORS = {"torso": 1.06, "head": 1.0, "upper arms": 0.92, "forearms": 0.94, "thighs": 1.10, "shins": 1.08}


def subject_lengths(skeleton):
    lengths = skeleton.default_lengths.copy()
    for group, joints in LENGTH_GROUPS:
        for joint in joints:
            lengths[skeleton.joint_index[joint]] *= FACTORS[group]
    return lengths


def group_errors_mm(skeleton, estimate, truth):
    """Largest length error (mm) of each anthropometric group."""
    return {group: 1000 * max(abs(estimate[skeleton.joint_index[j]] - truth[skeleton.joint_index[j]]) for j in joints)
            for group, joints in LENGTH_GROUPS}


def test_a_retargeted_motion_brings_its_lengths(tmp_path):
    skeleton = default_skeleton()
    lengths = subject_lengths(skeleton)
    poses = walk(skeleton, frames=3, fps=30, bone_lengths=lengths)
    path = tmp_path / "subject.bvh"
    write_bvh(path, skeleton, poses, bone_lengths=lengths)
    pose, subject, kept = motion_body(path, skeleton, frame=1)
    bones = [j for j in range(1, skeleton.n_joints) if skeleton.default_lengths[j] > 0]
    assert np.abs(kept[bones] - lengths[bones]).max() < 1e-3  # metres: the source's proportions, not the default's
    np.testing.assert_allclose(subject.default_lengths, kept)
    joints = subject.joint_positions(pose, kept)[0]
    assert 1000 * np.linalg.norm(joints - skeleton.joint_positions(poses[1], lengths)[0], axis=-1).mean() < 5.0


def test_a_first_pose_beyond_the_joint_limits_is_refitted_within_them(tmp_path):
    skeleton = default_skeleton()
    pose = walk(skeleton, frames=1, fps=30)[0]
    spine = skeleton.dof_names.index("spine_rx")
    pose[spine] = skeleton.lower[spine] - 0.3  # a source rig leaning back further than the model allows
    path = tmp_path / "leaning.bvh"
    write_bvh(path, skeleton, pose[None], bone_lengths=skeleton.default_lengths)
    start, subject, lengths = motion_body(path, skeleton)
    assert np.all(start >= subject.lower - 1e-9) and np.all(start <= subject.upper + 1e-9)
    source = skeleton.joint_positions(pose, skeleton.default_lengths)[0]

    def error_mm(candidate):
        return 1000 * np.linalg.norm(subject.joint_positions(candidate, lengths)[0] - source, axis=-1).mean()

    clamped = error_mm(subject.clip_to_limits(pose))
    assert clamped > 15.0  # the spine alone clamped: the shoulders and arms lag behind
    assert error_mm(start) < 0.5 * clamped  # the refit within the limits lets the root lean instead


def test_a_locked_joint_stays_locked_when_the_first_pose_is_refitted():
    import copy

    from addon.body.pose_files import pose_within_limits

    skeleton = copy.copy(default_skeleton())
    skeleton.lower, skeleton.upper = skeleton.lower.copy(), skeleton.upper.copy()
    locked = skeleton.dof_names.index("lknee_rx")
    skeleton.lower[locked] = skeleton.upper[locked] = 0.2  # a skeleton file may lock a DOF (lower = upper)
    pose = walk(skeleton, frames=1, fps=30)[0]
    spine = skeleton.dof_names.index("spine_rx")
    pose[spine] = skeleton.lower[spine] - 0.3
    targets = skeleton.joint_positions(pose, skeleton.default_lengths)[0]
    refitted = pose_within_limits(skeleton, pose, skeleton.default_lengths, targets)
    assert refitted[locked] == 0.2 and np.all(refitted >= skeleton.lower) and np.all(refitted <= skeleton.upper)
    error_mm = 1000 * np.linalg.norm(skeleton.joint_positions(refitted, skeleton.default_lengths)[0] - targets,
                                     axis=-1).mean()
    clamped_mm = 1000 * np.linalg.norm(skeleton.joint_positions(skeleton.clip_to_limits(pose), skeleton.default_lengths)[0]
                                       - targets, axis=-1).mean()
    assert error_mm < 0.5 * clamped_mm


@pytest.mark.slow
def test_track_with_init_motion_keeps_the_motions_lengths(tmp_path, runner):
    skeleton = default_skeleton()
    lengths = subject_lengths(skeleton)
    take, motion, out = tmp_path / "take", tmp_path / "subject.bvh", tmp_path / "tracked"
    runner("synth", "--out", take, "--actions", "walk:2", "--cameras", "3", "--width", "160", "--height", "120",
           check=True)
    write_bvh(motion, skeleton, walk(skeleton, frames=2, fps=30, bone_lengths=lengths), bone_lengths=lengths)
    runner("track", "--synth", take, "--init-motion", motion, "--frames", "1", "--preset", "HPF", "--evaluations",
           "70", "--no-blend", "--no-recovery", "--out", out, check=True)
    kept = np.load(out / "track.npz")["bone_lengths"]
    bones = skeleton.default_lengths > 0
    assert np.abs(kept[bones] - lengths[bones]).max() < 1e-3


@pytest.fixture(scope="module")
def frame_zero():
    skeleton = default_skeleton()
    rig = default_ring(4, width=160, height_px=120)
    lengths = subject_lengths(skeleton)
    pose = walk(skeleton, frames=10, fps=30, bone_lengths=lengths)[5]
    renderer = CapsuleRenderer(skeleton, rig)
    silhouettes = renderer(pose[None], lengths)[0]
    return skeleton, rig, renderer, silhouettes, pose, lengths


@pytest.mark.slow
def test_length_estimation_lands_on_known_lengths(frame_zero):
    skeleton, rig, renderer, silhouettes, pose, lengths = frame_zero
    likelihood = SilhouetteLikelihood(silhouettes, skeleton, skeleton.default_lengths, renderer, rig)
    estimate = estimate_bone_lengths(skeleton, pose, likelihood, np.random.default_rng(0))
    before = group_errors_mm(skeleton, skeleton.default_lengths, lengths)
    after = group_errors_mm(skeleton, estimate, lengths)
    assert max(after.values()) < 20.0, after  # default body: up to 45 mm off on the thighs
    for group in ("torso", "thighs", "shins"):
        assert after[group] < 0.5 * before[group], (group, before[group], after[group])


@pytest.mark.slow
def test_length_estimation_starts_from_the_given_lengths(frame_zero):
    skeleton, rig, renderer, silhouettes, pose, lengths = frame_zero
    likelihood = SilhouetteLikelihood(silhouettes, skeleton, lengths, renderer, rig)
    estimate = estimate_bone_lengths(skeleton, pose, likelihood, np.random.default_rng(0), start=lengths)
    assert max(group_errors_mm(skeleton, estimate, lengths).values()) < 12.0
