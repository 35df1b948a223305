"""The synthetic action set: the dynamics-pair actions, the generator's subjects, takes and tracker
noise, and that a phase-space forest tells time-reversed and transition pairs apart on a tiny set."""

import numpy as np
import pytest

from addon.body import procedural
from addon.body.procedural import (
    DYNAMIC_ACTIONS,
    FEET,
    FOOT_CLEARANCE,
    PARTNERS,
    TRANSITIONS,
)
from addon.body.skeleton import default_skeleton
from addon.recognition.datasets import ONE_HANDED, TrackerNoise, procedural_action_set
from addon.recognition.features import FeatureSpec, pose_features
from addon.recognition.forest import PhaseSpaceForest
from addon.recognition.pipeline import informative_channels

SKELETON = default_skeleton()
FEET_INDEX = [SKELETON.joint_index[n] for n in FEET]


@pytest.mark.parametrize("name", sorted(DYNAMIC_ACTIONS))
def test_dynamic_actions_are_inside_the_limits_on_the_floor_and_move(name):
    poses = DYNAMIC_ACTIONS[name](SKELETON, frames=75, fps=30.0)
    assert poses.shape == (75, SKELETON.n_dofs) and SKELETON.within_limits(poses).all()
    assert np.allclose(poses[:, 3:5], 0.0)  # the root rotation is a pure heading
    feet = SKELETON.joint_positions(poses)[:, FEET_INDEX, 2].min(axis=1)
    assert feet.min() == pytest.approx(FOOT_CLEARANCE, abs=1e-9)
    if name != "jog":
        assert np.allclose(feet, FOOT_CLEARANCE)
    assert np.degrees(np.abs(np.diff(poses[:, 6:], axis=0)).max()) < 45
    assert np.degrees(np.ptp(poses[:, 6:], axis=0).max()) > 20


def test_partners_share_postures_in_another_order():
    frames = 75  # a transition is over after TRANSITION_LEAD + TRANSITION_SECONDS = 2 s
    for a, b in PARTNERS.items():
        A = (DYNAMIC_ACTIONS.get(a) or procedural.ACTIONS[a])(SKELETON, frames=frames)[:, 6:]
        B = (DYNAMIC_ACTIONS.get(b) or procedural.ACTIONS[b])(SKELETON, frames=frames)[:, 6:]
        if a in TRANSITIONS:  # each starts where its partner ends, and ends where it starts
            np.testing.assert_allclose(A[0], B[-1], atol=1e-9)
            np.testing.assert_allclose(A[-1], B[0], atol=1e-9)
            assert np.degrees(np.abs(A[::-1] - B).max()) > 10, a  # … but is not its partner played backwards
    walk = procedural.walk(SKELETON, frames=60, speed=0.8)
    np.testing.assert_allclose(DYNAMIC_ACTIONS["walk_backward"](SKELETON, frames=60), walk[::-1] - np.r_[
        walk[-1, :2], np.zeros(SKELETON.n_dofs - 2)], atol=1e-12)


@pytest.mark.slow
def test_generator_is_seeded_and_varies_subjects_takes_and_hands():
    args = {"actions": ("wave", "sit_down", "jog"), "subjects": 3, "takes": 4}
    poses, labels, groups, lengths = procedural_action_set(SKELETON, seed=3, **args)
    again, _, _, _ = procedural_action_set(SKELETON, seed=3, **args)
    other, _, _, _ = procedural_action_set(SKELETON, seed=4, **args)
    assert len(poses) == 36 and labels.tolist()[:5] == ["wave"] * 4 + ["sit_down"]
    assert all(np.array_equal(p, q) for p, q in zip(poses, again))
    assert not np.array_equal(poses[0], other[0])
    sizes = np.array([bl[SKELETON.joint_index["lknee"]] for bl in lengths])
    assert len(np.unique(sizes)) == 3 and np.all(sizes[groups == 0] == sizes[0])  # one body per subject
    assert len({len(p) for p in poses}) > 10  # takes last their own time
    # some takes of a one-handed action are left-handed: the left elbow moves more than the right
    elbows = [SKELETON.dof_index(f"{s}elbow_rz") for s in "lr"]
    left = [np.ptp(p[:, elbows[0]]) > np.ptp(p[:, elbows[1]]) for p, y in zip(poses, labels) if y in ONE_HANDED]
    assert 0 < sum(left) < len(left)
    # the tracker noise: frame-to-frame angle steps of a still stretch grow from 0 to several degrees
    clean, *_ = procedural_action_set(SKELETON, actions=("sit_down",), subjects=1, takes=1, seed=0,
                                      noise=TrackerNoise(0, 0, slip_rate=0, pelvis_metres=0, tilt_degrees=0))
    noisy, *_ = procedural_action_set(SKELETON, actions=("sit_down",), subjects=1, takes=1, seed=0)
    still = slice(0, 3)  # before the transition starts
    assert np.degrees(np.abs(np.diff(clean[0][still, 6:], axis=0))).max() < 1e-9
    assert np.degrees(np.abs(noisy[0][:, 6:] - clean[0][:, 6:])).std() > 3


@pytest.mark.slow
def test_forest_tells_reversed_and_transition_pairs_apart():
    """Walking forwards / backwards (time-reversed) and sitting down / standing up (same postures):
    trained on two subjects, tested on a third (chance 0.25)."""
    poses, labels, groups, lengths = procedural_action_set(
        SKELETON, actions=("walk", "walk_backward", "sit_down", "stand_up"), subjects=3, takes=3, seed=1)
    features = [pose_features(p, SKELETON, FeatureSpec(), bl) for p, bl in zip(poses, lengths)]
    keep = informative_channels([f.values for f in features], features[0].names)
    X = [f.values[:, keep] for f in features]
    train, test = groups < 2, groups == 2
    forest = PhaseSpaceForest(n_trees=5, patches_per_class=120, random_state=0)
    forest.fit([x for x, t in zip(X, train) if t], labels[train])
    accuracy = np.mean(forest.predict([x for x, t in zip(X, test) if t]) == labels[test])
    assert accuracy >= 0.75, accuracy
