"""The motion model, the widened search and the facing hypotheses of the engine (issue 18, item 3)."""

import numpy as np
import pytest
from test_tracking_engine import Quadratic

from addon.body.errors import InputError
from addon.body.skeleton import default_skeleton, rotation_vector_to_matrix
from addon.tracking.filter import (
    FilterConfig,
    Layer,
    LayeredParticleFilter,
    ParticleSet,
)
from addon.tracking.presets import preset, with_motion
from addon.tracking.track import TrackResult, motion_cues


def one_dof(**options):
    config = FilterConfig((Layer("x", (0,), 200),), np.array([0.05]), annealing="survival", **options)
    return LayeredParticleFilter(config, np.array([-10.0]), np.array([10.0]))


def test_constant_velocity_follows_a_fast_move():
    """A target jumping 0.5 per frame: zero-velocity diffusion (σ 0.05) lags, constant velocity keeps up."""
    errors = {}
    for share in (0.0, 0.5):
        engine = one_dof(velocity_share=share, velocity_damping=1.0)
        rng = np.random.default_rng(3)
        particles = engine.initial_set(np.zeros(1), rng)
        estimates = [np.zeros(1), np.array([0.5])]
        particles = ParticleSet(particles.states + 0.5, particles.weights)
        for t in range(2, 12):
            velocity = estimates[-1] - estimates[-2]
            particles, estimate, _ = engine.step(particles, Quadratic([0.5 * t]), rng, velocity=velocity)
            estimates.append(estimate)
        errors[share] = abs(estimates[-1][0] - 0.5 * 11)
    assert errors[0.5] < 0.2 and errors[0.0] > 1.0, errors  # measured 0.07 and 4.2


def test_widened_search_reruns_a_frame_whose_fit_got_worse():
    engine = one_dof(widen_ratio=1.5, widen_factor=20.0)
    rng = np.random.default_rng(0)
    particles = engine.initial_set(np.zeros(1), rng)
    _, estimate, diagnostics = engine.step(particles, Quadratic([1.0]), rng, reference_fit=0.01)
    assert diagnostics.widened
    assert diagnostics.evaluations == 400  # both passes counted
    plain = one_dof()
    _, plain_estimate, plain_diagnostics = plain.step(particles, Quadratic([1.0]), np.random.default_rng(0))
    assert not plain_diagnostics.widened and plain_diagnostics.fit > 5 * diagnostics.fit  # σ 0.05 cannot reach 1
    _, _, calm = engine.step(particles, Quadratic([0.0]), rng, reference_fit=10.0)  # fit under the ratio: one pass
    assert not calm.widened and calm.evaluations == 200


def test_facing_hypotheses_are_the_front_back_reflection():
    skeleton = default_skeleton()
    rng = np.random.default_rng(1)
    poses = skeleton.sample_poses(40, rng, spread=0.5)
    poses[:, :3] = rng.uniform(-1, 1, (40, 3))
    poses[:, 3:6] = np.outer(rng.uniform(-np.pi, np.pi, 40), [0, 0, 1.0])  # any heading, upright
    config = with_motion(preset("HPF", skeleton), turn_share=1.0)
    engine = LayeredParticleFilter(config, skeleton.lower, skeleton.upper, skeleton.mirror_permutation,
                                   skeleton.mirror_sign)
    flipped = engine._facing_hypotheses(poses, config.layers[0], rng)
    before, after = skeleton.joint_positions(poses), skeleton.joint_positions(flipped)
    forward = (rotation_vector_to_matrix(poses[:, 3:6]) @ [0, -1.0, 0])[:, None, :]
    pelvis = before[:, :1]
    reflected = before - 2 * np.sum((before - pelvis) * forward, axis=-1, keepdims=True) * forward
    inside = skeleton.within_limits(skeleton.mirror_poses(poses))
    mirror = skeleton.joint_mirror
    error = np.linalg.norm(after[:, mirror] - reflected, axis=-1).max(axis=1)
    assert inside.sum() > 10 and error[inside].max() < 1e-6  # each joint lands on its partner's reflection
    back = (rotation_vector_to_matrix(flipped[:, 3:6]) @ [0, -1.0, 0])
    assert np.allclose(np.einsum("ij,ij->i", back, forward[:, 0]), -1.0, atol=1e-6)  # it faces the other way


def test_motion_cues_come_from_the_recorded_frames():
    skeleton = default_skeleton()
    result = TrackResult.allocate(5, skeleton, 1, skeleton.default_lengths)
    assert motion_cues(result, 0) == (None, None)
    result.poses[0], result.poses[1] = 0.0, 0.1
    result.fit[:2] = [2.0, 4.0]
    velocity, reference = motion_cues(result, 2)
    np.testing.assert_allclose(velocity, 0.1)
    assert reference == 3.0
    result.observed[1] = False
    assert motion_cues(result, 2)[0] is None


def test_motion_settings_are_checked_and_fingerprinted():
    skeleton = default_skeleton()
    config = preset("HPF", skeleton)
    assert config.motion_signature() == ""
    assert with_motion(config, velocity_share=0.3).motion_signature() != ""
    with pytest.raises(InputError, match="velocity share"):
        with_motion(config, velocity_share=1.5)
    with pytest.raises(InputError, match="widen"):
        with_motion(config, widen_ratio=-1.0)
