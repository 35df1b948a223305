"""IK particles: swing–twist inverse kinematics of a limb chain to a detected end-effector (thesis §3.5.2).

Sampling eq. 3.22 starts from the IK solution closest to the particle (the smoothing term
λ‖x − x_{l−1}‖²): the hinge (elbow, knee) takes the one angle that puts the effector at the
target distance from the chain root (law of cosines), then the *swing* — the smallest rotation of
the root joint (shoulder, hip) taking the effector's direction onto the target's — keeps the
particle's twist [Kal08].  Further samples rotate the limb about the *swivel axis* (root →
target) by a random angle: all of them solve the unconstrained IK problem.  Samples outside the
joint limits (the uniform terms of eq. 3.22) draw a new swivel angle, a few times.  A target a
little beyond the limb's reach (detections sit on the surface, the bone lengths are estimates)
gets the stretched limb pointing at it; those still outside the limits, and targets more than
:data:`REACH_TOLERANCE` out of reach, are reported so the caller keeps regular particles.

An effector point is a fixed place on one segment: ``(joint, child, fraction)`` = the point
``fraction`` of the way from ``joint`` to ``child`` (the hand's centre between wrist and hand
tip, the head's centre, the ankle).  Its chain is found on the skeleton: the nearest ancestor
joint with one DOF is the hinge, the 3-DOF joint above it the root; without a hinge (the head)
the IK swings the root alone.
"""

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..body.errors import InputError
from ..body.skeleton import rotation_vector_to_matrix

# where each detectable extremity sits on the default body (see addon.body.body_mesh's part capsules)
EFFECTOR_POINTS = {
    "head": ("neck", "head_top", 0.6),
    "lhand": ("lwrist", "lhand", 0.7),
    "rhand": ("rwrist", "rhand", 0.7),
    "lfoot": ("lknee", "lankle", 1.0),
    "rfoot": ("rknee", "rankle", 1.0),
}
SWIVEL_SIGMA = 0.5  # radians: spread of the random rotations about the swivel axis
REACH_TOLERANCE = 0.06  # metres: an IK particle must put the effector this close to the target
LIMIT_RETRIES = 4


@dataclass(frozen=True)
class EffectorChain:
    """The joints an IK particle moves for one effector: ``root`` (3 DOFs), ``hinge`` (1 DOF or −1)
    and the effector point ``fraction`` of the way from ``joint`` to ``child``."""

    name: str
    root: int
    hinge: int
    joint: int
    child: int
    fraction: float


def effector_point_spec(skeleton, name):
    """``(joint, child, fraction)`` of an effector: the table above, else the end of its chain."""
    if name in EFFECTOR_POINTS and all(j in skeleton.joint_index for j in EFFECTOR_POINTS[name][:2]):
        return EFFECTOR_POINTS[name]
    chain = skeleton.effectors.get(name)
    if not chain or len(chain) < 2:
        raise InputError(f"no effector {name!r} on the skeleton; known: {', '.join(skeleton.effectors)}",
                         source="skeleton", where="effectors")
    return chain[-2], chain[-1], 1.0


def effector_chain(skeleton, name):
    """The :class:`EffectorChain` of an effector name (InputError when the skeleton has no such chain)."""
    joint_name, child_name, fraction = effector_point_spec(skeleton, name)
    joint, child = skeleton.joint_index[joint_name], skeleton.joint_index[child_name]
    n_dofs = [len(skeleton.specs[j].dofs) for j in range(skeleton.n_joints)]
    j = joint
    while j > 0 and n_dofs[j] == 0:  # segments without DOFs ride on their parent (wrist, hand)
        j = skeleton.parents[j]
    hinge = -1
    if n_dofs[j] == 1:
        hinge = j
        j = skeleton.parents[j]
        while j > 0 and n_dofs[j] == 0:
            j = skeleton.parents[j]
    if j <= 0 or n_dofs[j] != 3:
        raise InputError(f"effector {name!r}: its chain needs a 3-DOF root joint (shoulder, hip, neck)",
                         source="skeleton", where="effectors")
    return EffectorChain(name, int(j), int(hinge), int(joint), int(child), float(fraction))


def effector_positions(skeleton, joint_positions, chains):
    """Effector points (…×K×3) of posed joints (…×J×3) for K chains."""
    a = np.array([c.joint for c in chains])
    b = np.array([c.child for c in chains])
    f = np.array([c.fraction for c in chains])[:, None]
    return joint_positions[..., a, :] * (1 - f) + joint_positions[..., b, :] * f


def _axis_rotation(axis, angles):
    """Rotation matrices (P×3×3) about a fixed unit axis by angles (P,)."""
    return rotation_vector_to_matrix(np.asarray(angles)[:, None] * axis)


def _axis_rotation_rows(axes, angles):
    """Rotations (P×3×3) about per-row unit axes (P×3) by angles (P,)."""
    return rotation_vector_to_matrix(axes * np.asarray(angles)[:, None])


def _swing(a, b):
    """Smallest rotations (P×3×3) taking unit vectors a onto b (P×3 each)."""
    cross = np.cross(a, b)
    sin = np.linalg.norm(cross, axis=1)
    cos = np.einsum("ij,ij->i", a, b)
    axis = cross / np.maximum(sin, 1e-12)[:, None]
    opposite = (sin < 1e-9) & (cos < 0)
    if opposite.any():  # any axis perpendicular to a
        ref = np.where(np.abs(a[opposite, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        perp = np.cross(a[opposite], ref)
        axis[opposite] = perp / np.linalg.norm(perp, axis=1, keepdims=True)
    return rotation_vector_to_matrix(axis * np.arctan2(sin, cos)[:, None])


def _wrap(angles):
    return (angles + np.pi) % (2 * np.pi) - np.pi


class ChainIK:
    """Swing–twist IK of one effector chain on a skeleton with given bone lengths (vectorised over particles)."""

    def __init__(self, skeleton, chain, bone_lengths, swivel_sigma=SWIVEL_SIGMA, tolerance=None):
        self.skeleton, self.chain = skeleton, chain
        self.lengths = np.asarray(bone_lengths, dtype=float)
        self.swivel_sigma = swivel_sigma
        self.tolerance = REACH_TOLERANCE if tolerance is None else tolerance
        rest = skeleton.rest_positions(self.lengths)
        point = rest[chain.joint] * (1 - chain.fraction) + rest[chain.child] * chain.fraction
        self.root_dofs = skeleton.joint_dofs(chain.root)
        self.order = skeleton.specs[chain.root].dofs.upper()
        self.parent_bone = skeleton.bone_of_joint[int(skeleton.parents[chain.root])]
        if chain.hinge >= 0:
            self.hinge_dof = int(skeleton.joint_dofs(chain.hinge)[0])
            self.hinge_axis = np.eye(3)[skeleton.dof_axis[self.hinge_dof - 6]]
            self.upper = rest[chain.hinge] - rest[chain.root]  # root → hinge, rest frame
            self.lower = point - rest[chain.hinge]  # hinge → effector point
        else:
            self.reach = np.linalg.norm(point - rest[chain.root])
            self.upper = point - rest[chain.root]

    def reach_range(self):
        """(shortest, longest) root-to-effector distance the chain can take (metres, ignoring limits)."""
        if self.chain.hinge < 0:
            return self.reach, self.reach
        a = self.hinge_axis
        lower_perp = self.lower - a * (self.lower @ a)
        upper_perp = self.upper - a * (self.upper @ a)
        along = (self.upper @ a + self.lower @ a) ** 2
        r = np.linalg.norm(upper_perp), np.linalg.norm(lower_perp)
        return np.sqrt(along + (r[0] - r[1]) ** 2), np.sqrt(along + (r[0] + r[1]) ** 2)

    def solve(self, states, target, rng, swivel=True):
        """IK particles for ``states`` (P×D) towards ``target`` (3,): ``(new states, ok (P,) bool)``.

        ``ok`` is False where the target is out of reach or no swivel angle kept the root inside
        its limits; those rows are returned unchanged.
        """
        skeleton, chain = self.skeleton, self.chain
        states = np.array(states, dtype=float)
        P = len(states)
        fk = skeleton.forward_kinematics(states, self.lengths)
        parent_rotation = fk.bone_transforms[:, self.parent_bone, :3, :3]
        root_rotation = fk.bone_transforms[:, skeleton.bone_of_joint[chain.root], :3, :3]
        local = np.einsum("pji,pjk->pik", parent_rotation, root_rotation)  # R_l0 = R_parentᵀ R_root
        g = np.einsum("pji,pj->pi", parent_rotation, np.asarray(target, float) - fk.joint_positions[:, chain.root])
        distance = np.linalg.norm(g, axis=1)
        new = states.copy()
        if chain.hinge >= 0:
            theta = self._hinge_angle(distance, states[:, self.hinge_dof])
            reachable = np.ones(P, dtype=bool)  # the FK check below measures what the hinge reached
            new[:, self.hinge_dof] = theta
            limb = self.upper + np.einsum("pij,j->pi", _axis_rotation(self.hinge_axis, theta), self.lower)
        else:
            reachable = np.abs(distance - self.reach) <= self.tolerance
            limb = np.broadcast_to(self.upper, (P, 3))
        direction = np.einsum("pij,pj->pi", local, limb)
        g_unit = g / np.maximum(distance, 1e-9)[:, None]
        swung = np.einsum("pij,pjk->pik", _swing(direction / np.linalg.norm(direction, axis=1)[:, None], g_unit),
                          local)
        ok = np.zeros(P, dtype=bool)
        pending = reachable.copy()
        tries = LIMIT_RETRIES + 1 if swivel else 1
        for attempt in range(tries):
            idx = np.flatnonzero(pending)
            if not len(idx):
                break
            last = attempt == tries - 1  # the last try is the pure swing
            phi = np.zeros(len(idx)) if last else rng.normal(0.0, self.swivel_sigma, len(idx))
            rotated = np.einsum("pij,pjk->pik", _axis_rotation_rows(g_unit[idx], phi), swung[idx])
            angles, inside = self._root_angles(rotated, states[idx][:, self.root_dofs])
            new[idx[inside][:, None], self.root_dofs] = angles[inside]
            ok[idx[inside]] = True
            pending[idx[inside]] = False
        if ok.any():  # check the reach through the real FK (bone lengths, limits of the hinge)
            reached = effector_positions(skeleton, skeleton.joint_positions(new[ok], self.lengths), [chain])[:, 0]
            close = np.linalg.norm(reached - target, axis=1) <= self.tolerance
            ok[np.flatnonzero(ok)[~close]] = False
        new[~ok] = states[~ok]
        return new, ok

    def _hinge_angle(self, distance, current):
        """Hinge angle (P,) giving |upper + R(θ)·lower| = distance, clipped into the limits.

        |u + R(θ)f|² = |u|² + |f|² + 2(u·f∥ + A cos θ + B sin θ) with A = u·f⊥, B = u·(a × f⊥).
        """
        a, u, f = self.hinge_axis, self.upper, self.lower
        f_par = a * (f @ a)
        f_perp = f - f_par
        A, B, C = u @ f_perp, u @ np.cross(a, f_perp), u @ f_par
        R = np.hypot(A, B)
        d = (distance ** 2 - u @ u - f @ f) / 2 - C
        ratio = d / max(R, 1e-12)
        base = np.arctan2(B, A)
        spread = np.arccos(np.clip(ratio, -1.0, 1.0))
        candidates = np.stack([_wrap(base + spread), _wrap(base - spread)], axis=1)
        lo, hi = self.skeleton.lower[self.hinge_dof], self.skeleton.upper[self.hinge_dof]
        inside = (candidates >= lo) & (candidates <= hi)
        nearer = np.abs(candidates - current[:, None]).argmin(axis=1)
        outside_by = np.maximum(lo - candidates, 0) + np.maximum(candidates - hi, 0)
        pick = np.where(inside.all(axis=1), nearer, outside_by.argmin(axis=1))
        return np.clip(candidates[np.arange(len(distance)), pick], lo, hi)

    def _root_angles(self, rotations, current):
        """The root joint's Euler angles (P×3) for local rotations, the solution inside the limits
        nearest the current angles; and whether one is inside."""
        first = Rotation.from_matrix(rotations).as_euler(self.order)
        second = np.stack([first[:, 0] + np.pi, np.pi - first[:, 1], first[:, 2] + np.pi], axis=1)
        options = _wrap(np.stack([first, _wrap(second)], axis=1))  # P×2×3
        lo, hi = self.skeleton.lower[self.root_dofs], self.skeleton.upper[self.root_dofs]
        inside = np.all((options >= lo) & (options <= hi), axis=2)
        distance = np.abs(_wrap(options - current[:, None])).sum(axis=2) + np.where(inside, 0.0, 1e6)
        pick = distance.argmin(axis=1)
        return options[np.arange(len(options)), pick], inside.any(axis=1)

