"""Retarget a source-skeleton motion (BVH, ASF/AMC) onto the body model.

Each body-model joint is matched by name to a source joint at the same place (for bone
lengths and ground-truth positions) and to the source joint whose rotation drives its
segment.  Names of the CMU ASF, CMU BVH (cgspeed), Mixamo, HumanEva and Articula skeletons are
recognised.  Joint centres are those of the standard benchmarks: the neck is the neck's base
(CMU's ``lowerneck``, a BVH's ``Neck``), not its top — matched at its top, the spine leaned to reach
it and carried the shoulders 26–49 mm off (docs/retargeting.md).  Bone lengths are the source's
rest distances between matched joints; rest
directions stay the body model's (its T-pose), so pose vectors mean the same across subjects —
except where the lumbar joint sits on the pelvis, which is the source's (a character's lumbar
joint behind its hip centre), the pelvis aligned to its hip line and the vertical.
The rest-pose difference is absorbed per segment by the minimal rotation C_j taking the
model's rest direction to the source's; the segment's world rotation is then Q_s · C_j, with
Q_s the source joint's rotation from its rest, and pose vectors follow from
:meth:`Skeleton.pose_from_world_rotations`.
"""

import re
from dataclasses import dataclass

import numpy as np

from .errors import InputError, quote
from .skeleton import AXES, rotation_vector_to_matrix

UPRIGHT_DEG = 30.0  # a rest pose whose trunk leans less than this is standing (its pelvis aligned to the vertical)
# body-model joint -> (candidates for the joint's position, candidates for the segment's rotation);
# names are normalised (lower case, letters and digits only); left side only, right is derived.
_ALIASES = {
    "pelvis": (["root", "hips", "pelvis", "hip"], None),
    "spine": (["lowerback", "spine", "upperback", "abdomen", "torso"],
              ["thorax", "spine2", "spine1", "chest", "spine", "upperback", "torso"]),
    "neck": (["lowerneck", "neck", "neck1", "upperneck"], ["head", "neck1", "neck", "upperneck"]),
    "head_top": (["headend", "headtopend", "headtop", "site_head"], None),
    "lshoulder": (["lhumerus", "leftarm", "lshoulder", "lupperarm", "lsho", "larm"], None),
    "lelbow": (["lradius", "leftforearm", "lelbow", "llowerarm", "lforearm", "lelb"], None),
    "lwrist": (["lwrist", "lefthand", "lwri"], None),
    "lhand": (["lhand", "lefthandend", "leftfingerbase", "lefthandmiddle1", "lfingers", "lwristend",
               "lefthandindex1"], None),
    "lhip": (["lfemur", "leftupleg", "lhip", "lthigh", "lupleg", "lupperleg"], None),
    "lknee": (["ltibia", "leftleg", "lknee", "lshin", "lkne", "llowerleg", "lleg"], None),
    "lankle": (["lfoot", "leftfoot", "lankle", "lank"], None),
    "ltoe": (["ltoes", "lefttoebase", "ltoe", "lefttoe", "lfootend", "lefttoeend", "leftfootend"], None),
}


def normalise_name(name):
    """Lower case, without a ``prefix:`` (e.g. ``mixamorig:``) and non-alphanumerics."""
    return re.sub(r"[^a-z0-9]", "", name.split(":")[-1].lower())


def _right(candidates):
    out = []
    for c in candidates:
        if c.startswith("left"):
            out.append("right" + c[4:])
        elif c.startswith("l"):
            out.append("r" + c[1:])
        else:
            out.append(c)
    return out


def aliases():
    """Candidate source names per body-model joint, both sides."""
    table = dict(_ALIASES)
    for name, (pos, drive) in _ALIASES.items():
        if name[0] == "l":
            table["r" + name[1:]] = (_right(pos), drive and _right(drive))
    return table


@dataclass
class RetargetedMotion:
    """A motion on the body model: pose vectors (T×D), the subject's skeleton (the body
    model with the source's anthropometry) and bone lengths (J,), and the ground truth.

    ``joint_positions`` (T×J×3, metres) are the source's positions of the matched joints
    (the ground truth); ``fit_error`` the per-joint mean distance between FK of the poses and
    that ground truth.  ``mapping`` names each model joint's source joint.
    """

    poses: np.ndarray
    skeleton: object
    bone_lengths: np.ndarray
    joint_positions: np.ndarray
    fps: float
    source: str
    mapping: dict
    fit_error: np.ndarray


def _minimal_rotation(a, b):
    """The smallest rotations (…×3×3) taking directions a (…×3) to b (…×3), via the exponential map."""
    a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
    shape = a.shape[:-1]
    a = a.reshape(-1, 3) / np.linalg.norm(a.reshape(-1, 3), axis=-1, keepdims=True)
    b = b.reshape(-1, 3) / np.linalg.norm(b.reshape(-1, 3), axis=-1, keepdims=True)
    axis = np.cross(a, b)
    sin, cos = np.linalg.norm(axis, axis=-1), np.sum(a * b, axis=-1)
    opposite = (sin < 1e-9) & (cos < 0)  # half a turn about any perpendicular axis
    perpendicular = np.cross(a, np.where(np.abs(a[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    axis = np.where(opposite[:, None], perpendicular, axis)
    axis /= np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-12)
    return rotation_vector_to_matrix(axis * np.arctan2(sin, cos)[:, None]).reshape(shape + (3, 3))


def _frame_rotation(x_from, z_from, x_to, z_to):
    """Rotations taking the frame (z, then x orthogonalised) of one vector pair to another's."""
    def frame(x, z):
        z = z / np.linalg.norm(z, axis=-1, keepdims=True)
        x = x - z * np.sum(x * z, axis=-1, keepdims=True)
        x = x / np.linalg.norm(x, axis=-1, keepdims=True)
        return np.stack([x, np.cross(z, x), z], axis=-1)
    return frame(x_to, z_to) @ np.swapaxes(frame(x_from, z_from), -1, -2)


def match_joints(skeleton, motion):
    """Map body-model joints to source joints: (position index per joint, drive index per bone)."""
    by_name = {}
    for i, name in enumerate(motion.joint_names):
        by_name.setdefault(normalise_name(name), i)
    table = aliases()
    position, drive, missing = {}, {}, []
    for j, name in enumerate(skeleton.joint_names):
        pos_candidates, drive_candidates = table.get(name, ([normalise_name(name)], None))
        found = next((by_name[c] for c in pos_candidates if c in by_name), None)
        if found is None and not skeleton.children[j]:  # an end site: the parent's end
            parent_src = position.get(int(skeleton.parents[j]))
            if parent_src is not None:
                kids = [i for i, p in enumerate(motion.parents) if p == parent_src]
                found = kids[0] if len(kids) == 1 else None
        if found is None:
            missing.append(name)
            continue
        position[j] = found
        if skeleton.children[j]:
            drive_found = next((by_name[c] for c in (drive_candidates or []) if c in by_name), found)
            drive[j] = drive_found
    if missing:
        names = ", ".join(quote(name, 16) for name in motion.joint_names[:12])
        more = f" … ({len(motion.joint_names)} in all)" if len(motion.joint_names) > 12 else ""
        raise InputError(
            f"the file was read, but its skeleton is not a human one this body model maps onto: no joint matches "
            f"{', '.join(missing[:6])}{' …' if len(missing) > 6 else ''}; its joints are {names}{more}",
            source=motion.source, where="joint names")
    return position, drive


def subject_skeleton(skeleton, rest_mapped):
    """The body model with a source subject's anthropometry (rest joint positions J×3 given).

    Primary children (the segment a joint's DOFs point) keep the model's T-pose direction
    with the source's length; other children (hips on the pelvis, shoulders on the spine)
    take the source's offset, brought into the model's frame by the parent's rest alignment.
    The pelvis is aligned by its hip line and the trunk's axis (:func:`_trunk_up`), and its spine
    child takes the source's offset too: a rig whose lumbar joint lies behind the hip centre
    (MakeHuman's, 35° off the vertical) keeps an upright pelvis instead of one tilted to point at
    that joint. Returns the skeleton and the per-bone rest alignment rotations C (J×3×3).
    """
    model_rest = skeleton.rest_positions()
    index = skeleton.joint_index
    align = np.broadcast_to(np.eye(3), (skeleton.n_joints, 3, 3)).copy()
    trunk = index.get("neck", skeleton.children[0][0] if skeleton.children[0] else 0)
    for j in skeleton.bone_joints:
        child = skeleton.children[j][0]
        if j == 0 and {"lhip", "rhip"} <= set(index):
            l, r = index["lhip"], index["rhip"]
            align[j] = _frame_rotation(model_rest[l] - model_rest[r], _trunk_up(model_rest[trunk] - model_rest[j]),
                                       rest_mapped[l] - rest_mapped[r], _trunk_up(rest_mapped[trunk] - rest_mapped[j])) \
                if np.linalg.norm(rest_mapped[trunk] - rest_mapped[j]) > 1e-6 else np.eye(3)
        elif np.linalg.norm(rest_mapped[child] - rest_mapped[j]) > 1e-6:
            align[j] = _minimal_rotation(model_rest[child] - model_rest[j], rest_mapped[child] - rest_mapped[j])
    offsets = np.zeros((skeleton.n_joints, 3))
    for j in range(1, skeleton.n_joints):
        p = skeleton.parents[j]
        source_offset = rest_mapped[j] - rest_mapped[p]
        if skeleton.children[p][0] == j and p != 0:
            offsets[j] = skeleton.rest_directions[j] * np.linalg.norm(source_offset)
        else:
            offsets[j] = align[p].T @ source_offset
    return skeleton.with_offsets(offsets), align


def _trunk_up(pelvis_to_neck):
    """The trunk's axis in a rest pose: the vertical when the pelvis → neck direction is within
    :data:`UPRIGHT_DEG` of it (a standing rest pose, whatever the rig's lumbar and neck joints
    lean), else that direction (a rest pose lying down)."""
    axis = pelvis_to_neck / np.linalg.norm(pelvis_to_neck)
    return np.array([0.0, 0.0, 1.0]) if axis[2] >= np.cos(np.radians(UPRIGHT_DEG)) else axis


def _signed_angle(v, reference, axis):
    """Angle (T,) rotating ``reference`` towards ``v`` about ``axis``, v projected ⟂ axis."""
    v = v - np.outer(v @ axis, axis)
    return np.arctan2(np.cross(reference, v) @ axis, v @ reference)


def retarget(motion, skeleton, check_units=True):
    """Pose vectors on ``skeleton`` for a :class:`SourceMotion`; see the module docstring.

    Segment directions follow the source's joint positions; each 3-DOF joint takes its
    twist from the source joint's rotation, except the spine, whose twist follows the
    shoulder line; a hinge takes the angle of its segment projected on the hinge plane.
    ``check_units`` rejects a body shorter than 0.5 m or taller than 3 m (a wrong unit).
    """
    position, drive = match_joints(skeleton, motion)
    pos_idx = np.array([position[j] for j in range(skeleton.n_joints)])
    rest_mapped = motion.rest_positions()[pos_idx]
    truth = motion.world_positions()[:, pos_idx]
    from_rest = motion.rotations_from_rest()
    subject, align = subject_skeleton(skeleton, rest_mapped)
    rest = subject.rest_positions()
    if check_units:
        height = rest[:, 2].max() - rest[:, 2].min()
        if not 0.5 < height < 3.0:
            raise InputError(f"the retargeted body is {height:.2f} m tall: the file's length unit is probably "
                             "not what was assumed (pass units=...)", source=motion.source, where="units")
    T, J = motion.frame_count, subject.n_joints
    world = np.broadcast_to(np.eye(3), (T, J, 3, 3)).copy()
    index = subject.joint_index
    for j in range(J):
        if not subject.children[j]:
            continue
        parent = subject.parents[j]
        if j == 0:
            world[:, 0] = from_rest[:, drive[0]] @ align[0]
            continue
        axes = subject.specs[j].dofs
        child = subject.children[j][0]
        d = rest[child] - rest[j]
        d /= np.linalg.norm(d)
        u = truth[:, child] - truth[:, j]
        u /= np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), 1e-12)
        if len(axes) == 0:
            world[:, j] = world[:, parent]
        elif len(axes) == 1:
            a = np.eye(3)[AXES.index(axes)]
            local_u = np.einsum("tji,tj->ti", world[:, parent], u)
            angle = _signed_angle(local_u, d, a)
            world[:, j] = world[:, parent] @ rotation_vector_to_matrix(angle[:, None] * a)
        else:
            guess = from_rest[:, drive[j]] @ align[j]
            if j == index.get("spine") and {"lshoulder", "rshoulder"} <= set(index):
                l, r = index["lshoulder"], index["rshoulder"]
                world[:, j] = _frame_rotation(rest[l] - rest[r], d, truth[:, l] - truth[:, r], u)
            else:
                world[:, j] = _minimal_rotation(guess @ d, u) @ guess
                if len(subject.specs[child].dofs) == 1 and subject.children[child]:
                    _twist_to_hinge_plane(world[:, j], subject, j, child, rest, truth, u)
    poses = subject.pose_from_world_rotations(truth[:, 0], world)
    fit = np.linalg.norm(subject.joint_positions(poses) - truth, axis=-1).mean(axis=0)
    names = motion.joint_names
    return RetargetedMotion(poses, subject, subject.default_lengths.copy(), truth, motion.fps, motion.source,
                            {skeleton.joint_names[j]: names[i] for j, i in position.items()}, fit)


def _twist_to_hinge_plane(world_j, skeleton, j, hinge, rest, truth, u):
    """Re-twist a 3-DOF joint so its child's hinge axis is normal to the limb's bend plane.

    Where the limb bends (more than ~3°), the segment keeps its direction ``u`` and turns
    about it until the hinge can reach the next segment exactly; the side of the bend is the
    one whose hinge angle falls inside the limits.  Straight limbs keep the source's twist.
    """
    axis = np.eye(3)[AXES.index(skeleton.specs[hinge].dofs)]
    d = rest[hinge] - rest[j]
    d /= np.linalg.norm(d)
    grandchild = skeleton.children[hinge][0]
    d_next = rest[grandchild] - rest[hinge]
    d_next /= np.linalg.norm(d_next)
    u_next = truth[:, grandchild] - truth[:, hinge]
    u_next /= np.maximum(np.linalg.norm(u_next, axis=-1, keepdims=True), 1e-12)
    normal = np.cross(u, u_next)
    bent = np.linalg.norm(normal, axis=-1) > 0.05
    if not bent.any():
        return
    k = skeleton.dof_index(f"{skeleton.joint_names[hinge]}_r{skeleton.specs[hinge].dofs}")
    lo, hi = skeleton.lower[k], skeleton.upper[k]
    best = None
    for side in (1.0, -1.0):
        W = _frame_rotation(axis, d, side * normal[bent], u[bent])
        local = np.einsum("tji,tj->ti", W, u_next[bent])
        angle = _signed_angle(local, d_next, axis)
        outside = np.maximum(lo - angle, 0) + np.maximum(angle - hi, 0)
        if best is None:
            best = (W, outside)
        else:
            pick = outside < best[1]
            best = (np.where(pick[:, None, None], W, best[0]), np.minimum(outside, best[1]))
    world_j[bent] = best[0]
