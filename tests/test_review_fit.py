"""The fit ratio (reported, no flag) and the jump flag that watches the track itself (issue 18, item 4)."""

import numpy as np

from addon.tracking.review import JUMP_M, REASONS, fit_ratio, jump_frames, review_frames


def test_fit_ratio_is_relative_to_the_first_observed_frames():
    fit = np.array([2.0, 2.1, 1.9, 2.0, 2.0, 2.3, 2.5, 3.5, np.nan, 2.0])
    ratio = fit_ratio(fit, np.isfinite(fit))
    assert ratio[0] == 1.0 and np.isnan(ratio[8])
    np.testing.assert_allclose(ratio[7], 3.5 / 2.0)
    assert np.isnan(fit_ratio(fit, np.zeros(10, bool))).all()


def test_a_joint_that_jumps_is_flagged_across_unobserved_frames():
    joints = np.zeros((6, 3, 3))
    joints[:, 1, 0] = np.arange(6) * 0.05  # a walk: 5 cm per frame
    joints[4:, 2, 2] = JUMP_M + 0.05       # an arm that changes sides between frames 2 and 4
    observed = np.array([True, True, True, False, True, True])
    np.testing.assert_array_equal(jump_frames(joints, observed), [4])
    flags = review_frames(observed, np.zeros(6), np.ones((6, 1)), joints=joints)
    assert flags["jump"] == [4] and set(flags) == set(REASONS)


def test_tracks_saved_without_joints_keep_the_other_flags():
    flags = review_frames([True, False], [0.0, 0.5], [[1.0], [0.05]])
    assert flags["jump"] == [] and flags["unobserved"] == [1] and flags["bimodal"] == [1]
