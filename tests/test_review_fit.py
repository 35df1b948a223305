"""Review flags that watch the track itself: a fit worse than at the start, a joint that jumps (issue 18, item 4)."""

import numpy as np

from addon.tracking.review import JUMP_M, POOR_FIT, REASONS, fit_ratio, jump_frames, review_frames


def test_poor_fit_is_relative_to_the_first_frames():
    fit = np.array([2.0, 2.1, 1.9, 2.0, 2.0, 2.3, 2.0 * POOR_FIT + 0.1, 3.5, np.nan, 2.0])
    observed = np.isfinite(fit)
    ratio = fit_ratio(fit, observed)
    assert ratio[0] == 1.0 and np.isnan(ratio[8])
    flags = review_frames(observed, np.zeros(10), np.ones((10, 1)), fit=fit)
    assert flags["poor_fit"] == [6, 7]
    assert set(flags) == set(REASONS)


def test_a_joint_that_jumps_is_flagged_across_unobserved_frames():
    joints = np.zeros((6, 3, 3))
    joints[:, 1, 0] = np.arange(6) * 0.05  # a walk: 5 cm per frame
    joints[4:, 2, 2] = JUMP_M + 0.05       # an arm that changes sides between frames 2 and 4
    observed = np.array([True, True, True, False, True, True])
    np.testing.assert_array_equal(jump_frames(joints, observed), [4])


def test_tracks_saved_without_fit_or_joints_keep_the_other_flags():
    flags = review_frames([True, False], [0.0, 0.5], [[1.0], [0.05]])
    assert flags["poor_fit"] == [] and flags["jump"] == [] and flags["unobserved"] == [1] and flags["bimodal"] == [1]
