"""Procedural motion library: every action valid and grounded, parameters act, sequences blend and label."""

import numpy as np
import pytest

from addon.body.errors import InputError
from addon.body.procedural import ACTIONS, FEET, FOOT_CLEARANCE, scaled_lengths, sequence, walk
from addon.body.skeleton import default_skeleton

SKELETON = default_skeleton()
FEET_INDEX = [SKELETON.joint_index[n] for n in FEET]


def lowest_foot(poses, lengths=None):
    return SKELETON.joint_positions(poses, lengths)[:, FEET_INDEX, 2].min(axis=1)


def test_the_library_has_the_ten_actions_of_the_issue():
    assert set(ACTIONS) == {"walk", "run", "jump", "wave", "punch", "kick", "crouch", "sit", "arm_circles", "clap"}


@pytest.mark.parametrize("name", sorted(ACTIONS))
def test_every_action_is_inside_the_limits_on_the_floor_and_smooth(name):
    poses = ACTIONS[name](SKELETON, frames=75, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None)
    assert poses.shape == (75, SKELETON.n_dofs)
    assert SKELETON.within_limits(poses).all()
    assert np.allclose(poses[:, 3:5], 0.0)  # the root rotation is a pure heading
    feet = lowest_foot(poses)
    assert feet.min() == pytest.approx(FOOT_CLEARANCE, abs=1e-9)
    if name not in ("jump", "run"):
        assert np.allclose(feet, FOOT_CLEARANCE)
    assert np.degrees(np.abs(np.diff(poses[:, 6:], axis=0)).max()) < 45  # no jumps between frames
    assert np.degrees(np.ptp(poses[:, 6:], axis=0).max()) > 20  # the action moves some joint


def test_speed_amplitude_and_subject_size_act():
    base = ACTIONS["wave"](SKELETON, frames=90)
    faster = ACTIONS["wave"](SKELETON, frames=90, speed=2.0)
    still = ACTIONS["arm_circles"](SKELETON, frames=60, amplitude=0.0)
    wave_joint = SKELETON.dof_index("relbow_rz")
    crossings = [np.sum(np.diff(np.sign(np.diff(p[30:, wave_joint]))) != 0) for p in (base, faster)]
    assert crossings[1] > 1.6 * crossings[0]
    assert np.ptp(still[:, 6:], axis=0).max() < 1e-9
    assert np.linalg.norm(walk(SKELETON, 60, speed=2.0)[-1, :2]) > 1.6 * np.linalg.norm(walk(SKELETON, 60)[-1, :2])
    tall = scaled_lengths(SKELETON, 1.1)
    head = SKELETON.joint_index["head_top"]
    heights = [SKELETON.joint_positions(ACTIONS["clap"](SKELETON, 10, bone_lengths=b), b)[0, head, 2]
               for b in (None, tall)]
    assert heights[1] == pytest.approx(1.1 * heights[0] - 0.1 * FOOT_CLEARANCE, rel=0.02)
    assert lowest_foot(ACTIONS["sit"](SKELETON, 60, bone_lengths=tall), tall) == pytest.approx(FOOT_CLEARANCE)


def test_rng_varies_an_action_deterministically():
    a = ACTIONS["punch"](SKELETON, 40, rng=np.random.default_rng(5))
    b = ACTIONS["punch"](SKELETON, 40, rng=np.random.default_rng(5))
    c = ACTIONS["punch"](SKELETON, 40, rng=np.random.default_rng(6))
    assert np.array_equal(a, b) and not np.allclose(a, c)


def test_sequence_labels_frames_blends_changes_and_stays_centred():
    segments = [("walk", 40), ("wave", 30), ("run", 20), ("jump", 36), ("sit", 50), ("walk", 40)]
    poses, labels = sequence(SKELETON, segments, fps=30.0, rng=np.random.default_rng(0))
    assert poses.shape == (216, SKELETON.n_dofs) and labels.shape == (216,)
    starts = np.cumsum([0] + [n for _, n in segments])
    for (name, _), start, end in zip(segments, starts[:-1], starts[1:]):
        assert set(labels[start:end]) == {name}
    assert SKELETON.within_limits(poses).all()
    assert np.degrees(np.abs(np.diff(poses[:, 6:], axis=0)).max()) < 45  # cross-faded at every change
    assert np.abs(np.diff(poses[:, :2], axis=0)).max() < 0.15  # no teleporting (run: 0.1 m per frame)
    assert np.abs(poses[:, :2].min(axis=0) + poses[:, :2].max(axis=0)).max() < 1e-9  # centred path
    walking = labels == "walk"
    assert lowest_foot(poses[walking]).max() == pytest.approx(FOOT_CLEARANCE)
    again, _ = sequence(SKELETON, segments, fps=30.0, rng=np.random.default_rng(0))
    assert np.array_equal(poses, again)


def test_bad_input_names_the_problem():
    with pytest.raises(InputError, match="unknown action 'dance'"):
        sequence(SKELETON, [("dance", 10)])
    with pytest.raises(InputError, match="at least one"):
        sequence(SKELETON, [])
    with pytest.raises(InputError, match="frames"):
        ACTIONS["kick"](SKELETON, frames=0)
    with pytest.raises(InputError, match="speed"):
        ACTIONS["clap"](SKELETON, frames=10, speed=-1)
    with pytest.raises(InputError, match="scale"):
        scaled_lengths(SKELETON, 0)
