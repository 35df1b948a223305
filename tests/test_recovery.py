"""Recovery when lost (addon/tracking/recovery.py): the judgement from the costs, resume and
no-change when never lost, and a synthetic take with one leg cut out of every view for 10 frames."""

import numpy as np
import pytest

from addon.body.calibration_io import read_calibration
from addon.body.cameras import default_ring
from addon.body.errors import InputError
from addon.body.procedural import walk
from addon.body.skeleton import default_skeleton
from addon.tracking.observations import silhouette_views
from addon.tracking.presets import preset
from addon.tracking.recovery import (
    Recovery,
    accepted,
    due,
    hull_test_on,
    lost_reasons,
    mask_reasons,
    reason_mask,
)
from addon.tracking.render import DEFAULT_CAPSULES, CapsuleRenderer
from addon.tracking.review import review_frames
from addon.tracking.synth import read_ground_truth
from addon.tracking.track import summary, track
from headless_runner.cli import main

SKELETON = default_skeleton()
LEG = ("lhip", "lknee", "lankle", "ltoe")
LOSS = range(10, 20)


def test_a_cost_jump_over_the_recent_level_is_lost_and_a_tried_frame_sets_the_level():
    recovery = Recovery()
    costs = np.array([1.0, 1.1, 0.9, 1.0, 1.7, 1.4, np.nan, 1.2])
    lost, attempted = np.zeros(8, dtype=int), np.zeros(8, dtype=bool)
    outside = np.array([0.1, 0.0, 0.1, 0.05, 0.1, 0.6, np.nan, 0.0])
    assert lost_reasons(recovery, 4, costs, lost, attempted, outside, [0.3]) == ["cost"]  # 1.7 > 1.5 × median 1.0
    assert lost_reasons(recovery, 2, costs, lost, attempted, outside, [0.3]) == []  # too little history
    assert lost_reasons(recovery, 5, costs, lost, attempted, outside, [0.01]) == ["hull", "survival"]
    lost[4] = reason_mask(["cost"])
    assert mask_reasons(lost[4]) == ["cost"] and mask_reasons(reason_mask(["hull", "survival"])) == ["hull", "survival"]
    recovered = np.zeros(8, dtype=bool)
    assert due(recovery, 5, lost, attempted, recovered) and not due(recovery, 4, lost, attempted, recovered)
    assert due(recovery, 6, lost, attempted, recovered)  # the loss has just ended, nothing kept
    assert accepted(recovery, 1.4, 2.0, costs, lost, attempted, 5)
    assert not accepted(recovery, 1.6, 2.0, costs, lost, attempted, 5)  # over 1.5 × the level
    assert not accepted(recovery, 1.4, 1.3, costs, lost, attempted, 5)  # the track does better
    assert accepted(recovery, 9.0, 10.0, costs, lost, attempted, 0)  # no level yet
    recovered[5] = True
    assert not due(recovery, 6, lost, attempted, recovered)
    attempted[3] = True
    assert not due(recovery, 5, lost, attempted, recovered)  # once every 3 frames at most
    costs[5], lost[5], attempted[5] = 3.0, 1, True  # tried, still dear: the new level counts
    assert lost_reasons(Recovery(window=2, min_history=2), 7, costs, lost, attempted, outside, [0.3]) == []


def test_the_hull_test_is_relative_to_the_start_and_off_when_the_silhouettes_are_poor():
    recovery = Recovery()
    costs, lost, attempted = np.ones(12), np.zeros(12, dtype=int), np.zeros(12, dtype=bool)
    # a start with 15 % of the joints outside the hull: 50 % is not lost, 60 % is (15 % + 40 %)
    start = np.array([0.15, 0.1, 0.2, 0.15, 0.15, 0.1, 0.2, 0.15, 0.15, 0.15, 0.5, 0.6])
    assert hull_test_on(recovery, start, lost, 10)
    assert lost_reasons(recovery, 10, costs, lost, attempted, start, [0.3]) == []
    assert lost_reasons(recovery, 11, costs, lost, attempted, start, [0.3]) == ["hull"]
    # a start where even the first pose leaves a quarter of its joints outside: the test is off
    poor = np.r_[np.full(10, 0.25), 0.9, 1.0]
    assert not hull_test_on(recovery, poor, lost, 11)
    assert lost_reasons(recovery, 11, costs, lost, attempted, poor, [0.3]) == []
    # before min_history frames of the start are known, the test waits
    assert not hull_test_on(recovery, start, lost, 2) and hull_test_on(recovery, start, lost, 3)


def test_lost_and_recovered_frames_are_flagged_for_review():
    flags = review_frames(np.ones(4, bool), np.zeros(4), np.full((4, 2), 0.3), np.array([0, 3, 1, 0]),
                          np.array([False, False, True, False]))
    assert flags["lost"] == [1, 2] and flags["recovered"] == [2]
    assert review_frames(np.ones(2, bool), np.zeros(2), np.full((2, 1), 0.3))["lost"] == []


@pytest.mark.parametrize("bad", [{"cost_ratio": 1.0}, {"hull_share": 0.0}, {"window": 2, "min_history": 3},
                                 {"cooldown": 0}, {"survival": 1.0},
                                 {"hull_poor": 1.0}])
def test_bad_recovery_settings_are_input_errors(bad):
    with pytest.raises(InputError):
        Recovery(**bad)


def test_recovery_never_lost_changes_nothing_and_resumes_bit_identical(tmp_path):
    rig = default_ring(4, width=160, height_px=120)
    truth = walk(SKELETON, frames=6, fps=30)
    renderer = CapsuleRenderer(SKELETON, rig)
    silhouettes = renderer(truth, SKELETON.default_lengths)
    config = preset("HPF", SKELETON, evaluations=300)
    plain = track(silhouettes, SKELETON, rig, renderer, truth[0], config, seed=2)
    watched = track(silhouettes, SKELETON, rig, renderer, truth[0], config, seed=2, recovery=Recovery())
    assert not watched.lost.any() and not watched.attempted.any() and np.isfinite(watched.cost).all()
    np.testing.assert_array_equal(watched.poses, plain.poses)
    assert summary(watched, SKELETON)["recovery"] == {"lost_frames": [], "attempted_frames": [], "recovered_frames": [],
                                                       "lost_reasons": {"cost": 0, "hull": 0, "survival": 0}}
    checkpoint = tmp_path / "checkpoint.npz"
    stopped = track(silhouettes, SKELETON, rig, renderer, truth[0], config, seed=2, recovery=Recovery(),
                    checkpoint=checkpoint, should_stop=lambda: True)
    assert stopped.frames == 1
    resumed = track(silhouettes, SKELETON, rig, renderer, truth[0], config, seed=2, recovery=Recovery(),
                    checkpoint=checkpoint)
    for name in ("poses", "cost", "lost", "attempted", "recovered", "outside"):
        np.testing.assert_array_equal(getattr(resumed, name), getattr(watched, name))


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """A 30-frame walk, 4 cameras at 320×240, and the same views with the left leg cut out (the
    pixels its capsules, 1.6 × as thick, cover at the true pose) in frames 10–19."""
    folder = tmp_path_factory.mktemp("recovery") / "take"
    assert main(["synth", "--out", str(folder), "--actions", "walk:30", "--cameras", "4", "--width", "320",
                 "--height", "240", "--seed", "3"]) == 0
    rig = read_calibration(next(folder.glob("calibration.*")))
    truth = read_ground_truth(folder)
    views = np.array(silhouette_views(folder, rig))
    eraser = CapsuleRenderer(SKELETON, rig, tuple((a, b, 1.6 * r) for a, b, r in DEFAULT_CAPSULES
                                                  if a in LEG and b in LEG))
    cut = views.copy()
    cut[list(LOSS)] &= ~eraser.draw_joints(truth.joint_positions[list(LOSS)])
    return rig, truth, views, cut


def _track(take, views, recovery):
    rig, truth = take[:2]
    result = track(views, SKELETON, rig, CapsuleRenderer(SKELETON, rig), truth.poses[0],
                   preset("HPF", SKELETON, evaluations=1000), bone_lengths=truth.bone_lengths, seed=1,
                   likelihood_options={"floor": 0.0}, recovery=recovery)
    return result, 1000 * np.linalg.norm(result.joint_positions - truth.joint_positions, axis=-1).mean(axis=1)


@pytest.mark.slow
def test_a_track_lost_to_a_missing_leg_comes_back_from_the_hull(take):
    result, error = _track(take, take[3], Recovery())
    flags = review_frames(result.observed, result.mirrored_mass, result.survival, result.lost, result.recovered)
    assert set(LOSS) <= set(flags["lost"]) and max(flags["lost"]) < 25
    assert [f for f in flags["recovered"] if f >= 20]  # kept once the views are whole again
    # measured: 53 mm at frame 21 (86–93 mm in frames 20–22 without recovery; 42–54 on the clean take),
    # 74 mm over frames 20–29 (78 without; 64 on the clean take; 93 during the loss)
    assert error[20:23].min() < 65.0 and error[20:30].mean() < 90.0, error.round()


@pytest.mark.slow
def test_without_a_loss_no_recovery_fires(take):
    watched, _ = _track(take, take[2], Recovery())
    plain, _ = _track(take, take[2], None)
    assert not watched.lost.any() and not watched.attempted.any()
    np.testing.assert_array_equal(watched.poses, plain.poses)
