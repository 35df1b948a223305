"""Competing hypotheses the silhouettes cannot tell apart, checked once per frame (issue 18, item 4).

The posterior's spread only measures how wide the particles spread around the mode they found;
a filter sitting in a wrong optimum spreads as little there as around the truth.  Silhouettes
have known ambiguities (§3.4.4: left/right, front/back), so each frame's estimate x̂ is compared,
with the frame's own likelihood, against its explicit alternatives (:func:`alternative_poses`):

* ``arms exchanged``: the left and right arms' joint angles swapped (the mirror map of the
  skeleton restricted to the arms), the rest kept;
* ``legs exchanged``: the same for the legs;
* ``facing turned``: the whole pose reflected through the body's coronal plane (the left/right
  mirror, then the turn of 2θ about the vertical through the pelvis, θ the facing angle): the
  torso turned 180° with the limbs where they were, seen from the ring as the same silhouettes.

Each alternative h gets its cost C_h (one batch of H + 1 poses with the estimate) and a weight
against the estimate, ``w_h = exp(−(C_h − C_0) / (τ C_0))`` capped at 1, τ =
:data:`COST_TEMPERATURE`: relative to the estimate's own cost, whose scale changes with the
renderer, the noise and the resolution.  τ = 0.1 is below the filter's own slack: on the
mismatch benchmark the estimate costs a median 15–19 % more than the true pose (quartiles
12–24 %), so an alternative within 10 % is as plausible as the estimate.  Measured (twist,
capsule model, 30 frames): τ 0.05 / 0.1 / 0.2 gave r(spread, error) 0.12 / 0.31 / 0.17 and
flagged 4 / 6 / 19 frames, of them 0 / 1 / 15 of the 25 under 50 mm.  The frame's widened spread of joint j is
``sqrt(s_j² + Σ_h w_h d_hj²)`` with s_j the posterior spread and d_hj the distance of joint j
between x̂ and h (:func:`widened_spread`): an alternative as good as the estimate widens the
joints it moves by the whole distance between the hypotheses.  The *shift*
(:attr:`HypothesisCheck.shift_mm`) Σ_h w_h max_j d_hj is what :mod:`addon.tracking.review` flags
as ``ambiguous``: an alternative about as good as the estimate that moves some joint far.  A
symmetric pose (both arms up in a jumping jack) has a cheap exchanged alternative too, but one
that moves no joint, so it neither widens nor flags.

A wrong optimum that is no exchange — an arm left down while the subject raised it over the head
(the jumping jacks with the mesh model) — leaves that limb's silhouette uncovered, which no
alternative above explains.  :func:`uncovered_share` splits the XOR of eq. 3.27: the share of
each view's foreground the estimate leaves uncovered, after a morphological opening of radius
:data:`OPENING` × the image width (1 %: 3 px at 320 px) that removes the slivers a body of other
widths than the model's leaves along every edge, keeping regions as thick as a limb.  The
frame's figure is the largest share over the views (:attr:`HypothesisCheck.uncovered`).
"""

from dataclasses import dataclass

import cv2
import numpy as np

from ..body.skeleton import matrix_to_rotation_vector, rotation_vector_to_matrix

HYPOTHESES = ("arms exchanged", "legs exchanged", "facing turned")
ARM_JOINTS = ("lshoulder", "lelbow", "rshoulder", "relbow")
LEG_JOINTS = ("lhip", "lknee", "lankle", "rhip", "rknee", "rankle")
COST_TEMPERATURE = 0.1
DISTINCT_M = 0.05
OPENING = 0.01


@dataclass
class HypothesisCheck:
    """One frame's check: the estimate's cost and its alternatives' (H,), their joints' distances to
    the estimate's (H×J, m), the weights ``w_h`` (H,) and the largest share of a view's foreground
    the estimate leaves uncovered (:func:`uncovered_share`; NaN: not measured)."""

    cost: float
    alternative_costs: np.ndarray
    distances: np.ndarray
    weights: np.ndarray
    uncovered: float = float("nan")

    @property
    def margin(self):
        """min_h (C_h − C_0) / C_0 over the distinct alternatives (some joint moved over :data:`DISTINCT_M`):
        how much worse the best of them explains the frame (negative: better; inf: none distinct)."""
        distinct = self.distances.max(axis=1) > DISTINCT_M
        if not distinct.any():
            return float("inf")
        return float((self.alternative_costs[distinct].min() - self.cost) / max(self.cost, 1e-12))

    @property
    def shift_mm(self):
        """Σ_h w_h max_j d_hj (mm): how far the alternatives as good as the estimate move some joint."""
        return float(self.weights @ (1000.0 * self.distances.max(axis=1)))


def _limb_dofs(skeleton, joints):
    return np.array([k for k in range(6, skeleton.n_dofs)
                     if skeleton.joint_names[skeleton.dof_joint[k - 6]] in joints], dtype=int)


def alternative_poses(skeleton, pose):
    """The :data:`HYPOTHESES` of one pose (D,) as poses (H×D), inside the limits."""
    pose = np.asarray(pose, dtype=float)
    mirrored = skeleton.mirror_poses(pose)
    alternatives = []
    for joints in (ARM_JOINTS, LEG_JOINTS):
        dofs = _limb_dofs(skeleton, joints)
        exchanged = pose.copy()
        exchanged[dofs] = mirrored[dofs]
        alternatives.append(exchanged)
    forward = rotation_vector_to_matrix(pose[3:6]) @ np.array([0.0, -1.0, 0.0])
    theta = np.arctan2(forward[1], forward[0])
    turned = mirrored.copy()
    turn = rotation_vector_to_matrix(np.array([0.0, 0.0, 2 * theta]))
    turned[3:6] = matrix_to_rotation_vector(turn @ rotation_vector_to_matrix(mirrored[3:6]))
    turned[:3] = pose[:3]
    alternatives.append(turned)
    return skeleton.clip_to_limits(np.stack(alternatives))


def check_hypotheses(likelihood, skeleton, pose, temperature=COST_TEMPERATURE):
    """:class:`HypothesisCheck` of the estimate ``pose`` against its alternatives, with the frame's
    whole-body silhouette likelihood (one batch of H + 1 poses, and one drawing of the estimate)."""
    poses = np.vstack([pose, alternative_poses(skeleton, pose)])
    costs = likelihood.cost(poses, likelihood.region(None, pose, True))
    joints = likelihood.joint_positions(poses)
    distances = np.linalg.norm(joints[1:] - joints[0], axis=-1)
    weights = np.minimum(np.exp(-(costs[1:] - costs[0]) / (temperature * max(float(costs[0]), 1e-12))), 1.0)
    uncovered = uncovered_share(likelihood, pose)
    return HypothesisCheck(float(costs[0]), costs[1:], distances, weights,
                           float(np.nanmax(uncovered)) if np.isfinite(uncovered).any() else float("nan"))


def uncovered_share(likelihood, pose, opening=OPENING):
    """Per view (C,): the share of the observed foreground that the pose's model leaves uncovered in
    regions thicker than the opening (radius ``opening`` × the view's width); NaN without foreground."""
    drawn = np.asarray(likelihood.renderer(np.atleast_2d(pose), likelihood.bone_lengths))[0]
    shares = np.full(len(likelihood.rig), np.nan)
    for v in likelihood.views:
        camera = likelihood.rig[v]
        observed = likelihood.silhouettes[v, :camera.height, :camera.width]
        radius = max(1, round(opening * camera.width))
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
        left = (observed & ~drawn[v, :camera.height, :camera.width]).astype(np.uint8)
        shares[v] = cv2.morphologyEx(left, cv2.MORPH_OPEN, kernel).sum() / max(int(observed.sum()), 1)
    return shares


def widened_spread(spread_mm, check):
    """Per-joint spread (J,, mm) including the alternatives: sqrt(s² + Σ_h w_h (1000 d_h)²)."""
    extra = check.weights @ (1000.0 * check.distances) ** 2
    return np.sqrt(np.asarray(spread_mm, dtype=float) ** 2 + extra)

