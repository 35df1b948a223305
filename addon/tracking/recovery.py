"""Recovery when lost: tell a lost track from its costs and re-initialise it from the visual hull.

A layered filter follows the posterior only near the previous estimate (§3.4.2); once the
particles have left the body — a limb missing from the silhouettes for a while, a fast motion —
the annealed layers cannot pull them back. A frame is judged *lost* (:func:`lost_reasons`) when

* the cost of its estimate (eq. 3.27) rises well above its recent level: more than
  :attr:`Recovery.cost_ratio` times the median of the last :attr:`Recovery.window` frames that
  were not lost (a frame where a re-initialisation was tried counts, so a lasting change of level
  is accepted);
* the model leaves the visual hull: the share of its joints outside the hull of the frame's views
  (:func:`addon.tracking.hull.inside_hull`) exceeds the share at the start by more than
  :attr:`Recovery.hull_share` (:func:`hull_level`: the median over the first :attr:`Recovery.window`
  frames not lost — the model's own agreement with the hull while it is known to be on the body).
  Real silhouettes with holes (a median plate's ghosts, a limb the colour of the wall) leave joints
  of a right pose outside the hull; where the start's share exceeds :attr:`Recovery.hull_poor` the
  silhouettes are too poor for the test, and it is off for the run;
* survival collapses: a layer's survival rate (eq. 3.10) falls below :attr:`Recovery.survival`.

The frame after a lost one is re-initialised as the automatic first pose does
(:func:`addon.tracking.first_pose.estimate_first_pose`: hull, standing hypotheses, filter
refinement), keeping the current bone lengths and the facing before the loss, at most once every :attr:`Recovery.cooldown`
frames, and once more when a loss ends with none kept (:func:`due`).  With 2D keypoints for the
frame (issue 23) it is re-initialised from them first (:func:`reinitialise_from_keypoints`: the
keypoint first pose, at the current bone lengths), the hull only where they give no torso. The new pose is kept only
where it costs less than the last estimate and brings the cost back under the lost threshold
(:func:`accepted`): where it does not, the views themselves are likely at fault (a limb missing
from the silhouettes) and the track goes on as it was. Everything is read from the result's per-frame records, so a resumed run decides as an
uninterrupted one; a run that is never lost is filtered exactly as without recovery.
"""

from dataclasses import dataclass

import numpy as np

from ..body.errors import InputError
from .hull import inside_hull

REASONS = ("cost", "hull", "survival")


@dataclass(frozen=True)
class Recovery:
    """When a track counts as lost, and how it is re-initialised (module docstring).

    ``evaluations``, ``refine_passes`` and ``keep`` size the re-initialisation's HPF refinement
    (as the command's first pose: 2500 evaluations, 5 passes, the 3 best headings)."""

    cost_ratio: float = 1.5
    window: int = 10
    min_history: int = 3
    hull_share: float = 0.4
    hull_poor: float = 0.2
    survival: float = 0.02
    cooldown: int = 3
    evaluations: int = 2500
    refine_passes: int = 5
    keep: int = 3

    def __post_init__(self):
        if not (self.cost_ratio > 1 and 0 < self.hull_share <= 1 and 0 <= self.hull_poor < 1 and 0 <= self.survival < 1
                and self.window >= self.min_history >= 1 and self.cooldown >= 1 and self.evaluations > 0
                and self.refine_passes >= 1 and self.keep >= 1):
            raise InputError("cost_ratio > 1, 0 < hull_share ≤ 1, 0 ≤ hull_poor < 1, 0 ≤ survival < 1, window ≥ min_history ≥ 1, "
                             "cooldown, evaluations, refine_passes and keep ≥ 1 expected", source="recovery")


def recent_level(costs, lost, attempted, t, window):
    """The median estimate cost of the last ``window`` frames before ``t`` that were not lost or where a
    re-initialisation was tried, and how many there were (NaN costs — unobserved frames — left out)."""
    usable = np.flatnonzero(((np.asarray(lost[:t]) == 0) | attempted[:t]) & np.isfinite(costs[:t]))[-window:]
    return (float(np.median(costs[usable])) if len(usable) else np.nan), len(usable)


def hull_level(outside, lost, t, window):
    """The median share of joints outside the hull over the first ``window`` frames before ``t`` that
    were not lost (NaN — unobserved — left out), and how many there were: the start's agreement."""
    usable = np.flatnonzero((np.asarray(lost[:min(t, window)]) == 0) & np.isfinite(outside[:min(t, window)]))
    return (float(np.median(outside[usable])) if len(usable) else np.nan), len(usable)


def hull_test_on(recovery, outside, lost, t):
    """Whether the hull test judges frame ``t``: the start's level is known (``min_history`` frames)
    and no worse than :attr:`Recovery.hull_poor` (else the silhouettes are too poor for it)."""
    level, history = hull_level(outside, lost, t, recovery.window)
    return history >= recovery.min_history and level <= recovery.hull_poor


def lost_reasons(recovery, t, costs, lost, attempted, outside, survival):
    """Why frame ``t`` is lost (a subset of :data:`REASONS`; empty: not lost), from the result's
    records: estimate costs, lost (reason bit masks), re-initialisation tried and the share of the
    estimate's joints outside the hull (T,), and the frame's survival rates per layer."""
    reasons = []
    level, history = recent_level(costs, lost, attempted, t, recovery.window)
    if history >= recovery.min_history and costs[t] > recovery.cost_ratio * level:
        reasons.append("cost")
    if hull_test_on(recovery, outside, lost, t) and \
            outside[t] > hull_level(outside, lost, t, recovery.window)[0] + recovery.hull_share:
        reasons.append("hull")
    if np.min(survival) < recovery.survival:
        reasons.append("survival")
    return reasons


def reason_mask(reasons):
    """The reasons as a bit mask (bit k: :data:`REASONS`[k]); 0: not lost."""
    return sum(1 << REASONS.index(reason) for reason in reasons)


def mask_reasons(mask):
    """The reasons of a bit mask of :func:`reason_mask`."""
    return [reason for k, reason in enumerate(REASONS) if int(mask) >> k & 1]


def outside_share(joints, silhouettes, rig):
    """The share of joints (J×3) outside the visual hull of one frame's views (one view may miss)."""
    return float(np.mean(~inside_hull(joints, silhouettes, rig)))


def due(recovery, t, lost, attempted, recovered):
    """Whether a re-initialisation is tried at frame ``t``: the frame before was lost and none was
    tried in the last ``cooldown`` frames, or a loss has just ended with none kept (the views are
    whole again; the filter may still hold a wrong pose)."""
    if t == 0:
        return False
    if lost[t - 1] != 0:
        return not attempted[max(0, t - recovery.cooldown):t].any()
    if t == 1 or lost[t - 2] == 0:
        return False
    kept = np.flatnonzero(lost[:t - 1] == 0)
    return not recovered[kept[-1] + 1 if len(kept) else 0:t].any()


def accepted(recovery, cost, current, costs, lost, attempted, t):
    """Whether a re-initialised pose of frame ``t`` costing ``cost`` is kept: below the cost of the
    ``current`` estimate (the last one, on this frame) and under :attr:`Recovery.cost_ratio` times
    the recent level (any level while there is none yet)."""
    level, _ = recent_level(costs, lost, attempted, t, recovery.window)
    return cost < current and not cost > recovery.cost_ratio * level


def reinitialise(recovery, silhouettes, rig, skeleton, renderer, bone_lengths, near, facing, seed, floor=None):
    """A pose (D,) for one frame's views (C×H×W) found as the automatic first pose, at ``bone_lengths``,
    for the person nearest ``near`` (x, y), facing about as the pose ``facing`` (the last estimate
    before the loss), over ``floor`` (the run's; None: the hull's); None when the hull holds no
    standing person."""
    from .first_pose import estimate_first_pose
    from .presets import preset

    try:
        found = estimate_first_pose(silhouettes, rig, skeleton, renderer,
                                    preset("HPF", skeleton, evaluations=recovery.evaluations), near=near,
                                    refine_passes=recovery.refine_passes, keep=recovery.keep, seed=seed,
                                    bone_lengths=bone_lengths, floor=floor, facing=facing)
    except InputError:
        return None
    return found.pose


def reinitialise_from_keypoints(recovery, pixels, confidences, silhouettes, rig, skeleton, renderer, bone_lengths,
                                seed, floor=None, weight=None):
    """A pose (D,) for one frame's keypoints (pixels C×K×2, confidences C×K) and views (C×H×W) found as
    the keypoint first pose (:func:`addon.tracking.first_pose.keypoint_first_pose`) at ``bone_lengths``,
    refined with the keypoint term at ``weight``; None when they give no torso."""
    from .first_pose import keypoint_first_pose
    from .presets import preset

    try:
        found = keypoint_first_pose(pixels, confidences, silhouettes, rig, skeleton, renderer,
                                    preset("HPF", skeleton, evaluations=recovery.evaluations),
                                    bone_lengths=bone_lengths, refine_passes=recovery.refine_passes, seed=seed,
                                    weight=weight, floor=floor)
    except InputError:
        return None
    return found.pose
