"""Body-model motion onto a user's armature: rest-pose alignment, limb IK, foot lock, twist spread.

The source is pose vectors on the body model (a track, an imported capture retarget by
:mod:`addon.body.retarget`, or an Articula armature's action); its forward kinematics (eq. A.5)
gives every segment's world rotation from rest R_j(t) and its joints x_j(t).  The target is an
armature's rest (bone matrices L_b in armature space) and a :class:`~addon.body.bone_maps.BoneMap`.

1. *Similarity.*  The source is brought into the rig's space by x ↦ s·R_f·x + o: s is the ratio
   of leg lengths (hip–knee–ankle), R_f turns the source's up and hip line onto the rig's (any
   facing, any up axis), o puts the source's ground under the rig's standing ankles.
2. *Rest alignment.*  Each role's chain gets C, the rotation taking its rest direction to the
   source segment's (the minimal one, as the retarget's C_j; a frame from the hip or shoulder line
   for the pelvis and spine), so A- against T-pose and bone rolls drop out: the chain's world
   rotation from rest is W = R_f R_j R_fᵀ · C.
3. *Limb IK.*  Ankles and wrists go to the scaled source positions by two-bone IK (law of
   cosines), so feet tread and hands reach where the source's do on a rig of other proportions;
   the knee or elbow turns about the root–goal line as near as it goes to the source's (in the
   plane of the source's hinge where the limb is straight); each segment keeps its twist (a
   minimal swing onto the IK direction).  Before that each clavicle (where the map has one) turns
   about its head by the minimal rotation that points it at the scaled source's shoulder, bounded
   by ``clavicle_deg`` (a shrug or a reach forward), so the arms start where the source's do as far
   as the clavicle's length allows; with arm IK, where the source's hand lies beyond the rig's arm
   from there, the aim moves towards the hand by the shortfall (the shoulder follows a reach).  Where the source's foot rests (slow and low), the ankle's goal is locked to
   the contact's mean position and eased back over a tenth of a second.
4. *Twist.*  A chain of n bones along one limb segment (upper arm and its twist bone) splits its
   rotation relative to the parent into swing·twist about the segment; bone k gets swing·twist^(k/n).
5. *Bases.*  Pose matrices P_b = [W_b·L_b | h_b] give the pose-bone bases
   (P_parent·L_parent⁻¹·L_b)⁻¹·P_b in the armature's own hierarchy; unmapped bones keep their rest
   relation to their parents.
"""

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from .bone_maps import TWIST_ROLES
from .errors import InputError
from .retarget import _frame_rotation, _minimal_rotation
from .skeleton import rotation_vector_to_matrix

PARENT_ROLE = {"spine": "pelvis", "neck": "spine", "lclavicle": "spine", "rclavicle": "spine",
               **{f"{s}{child}": f"{s}{parent}" for s in "lr" for child, parent in
                  (("elbow", "shoulder"), ("wrist", "elbow"), ("knee", "hip"), ("ankle", "knee"), ("toe", "ankle"))},
               "lhip": "pelvis", "rhip": "pelvis"}
CHILD_ROLE = {"pelvis": "spine", "spine": "neck", **{f"{s}{parent}": f"{s}{child}" for s in "lr" for parent, child in
              (("shoulder", "elbow"), ("elbow", "wrist"), ("hip", "knee"), ("knee", "ankle"), ("ankle", "toe"))}}
RIGID_ROLES = ("lclavicle", "rclavicle", "ltoe", "rtoe")
"""Bones the body model keeps rigid on their parent segment (the shoulder girdle, the toes); the
retarget turns the clavicles towards the source's shoulders (step 3)."""
LIMBS = tuple((f"{s}shoulder", f"{s}elbow", f"{s}wrist") for s in "lr") + \
    tuple((f"{s}hip", f"{s}knee", f"{s}ankle") for s in "lr")
ORDER = ("pelvis", "spine", "neck", "lclavicle", "rclavicle", *(r for limb in LIMBS for r in limb), "ltoe", "rtoe")
"""The roles, each after the one that carries it."""
MEASURED_ROLES = tuple(r for limb in LIMBS for r in limb)
"""The joints compared with the source: shoulders, elbows, wrists, hips, knees, ankles."""


@dataclass
class TargetRig:
    """An armature's rest: bone names, parent indices (−1 for roots), rest matrices L_b (B×4×4,
    ``bone.matrix_local``), tails (B×3), ``connected`` flags, and its up axis in armature space."""

    names: list
    parents: np.ndarray
    rest: np.ndarray
    tails: np.ndarray
    connected: np.ndarray
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))

    def __post_init__(self):
        self.parents = np.asarray(self.parents, dtype=int)
        self.rest = np.asarray(self.rest, dtype=float)
        self.tails = np.asarray(self.tails, dtype=float)
        self.connected = np.asarray(self.connected, dtype=bool)
        self.up = np.asarray(self.up, dtype=float) / np.linalg.norm(self.up)
        self.index = {n: i for i, n in enumerate(self.names)}
        order, seen = [], set()
        while len(order) < len(self.names):  # parents first, whatever the listing order
            grew = False
            for b, p in enumerate(self.parents):
                if b not in seen and (p < 0 or p in seen):
                    order.append(b)
                    seen.add(b)
                    grew = True
            if not grew:
                raise InputError("the armature's bone parents form a loop", source="armature")
        self.order = np.array(order)

    @property
    def heads(self):
        return self.rest[:, :3, 3]


@dataclass
class RigMotion:
    """The retargeted motion: pose-bone bases (T×B×4×4, identity where unmapped), the armature-space
    pose matrices they give (T×B×4×4), which bones to key (``keyed``, B) and which of them need
    location keys (``moved``, B); the similarity (``scale``, ``turn``, ``offset``); per foot the
    source's contact frames (``contacts``, role → T bool); and, per measured role, the rig's joint
    (``rig_joints``) and the scaled source joint (``source_joints``), T×3 in armature space; per
    clavicle role, how far it turned off the spine (``clavicle_turn``, T degrees); where a bake keyed
    a rig's controls instead of the mapped bones, per control the bone it places and that bone's
    worst distance from ``pose`` (``driven``, rig units)."""

    basis: np.ndarray
    pose: np.ndarray
    keyed: np.ndarray
    moved: np.ndarray
    scale: float
    turn: np.ndarray
    offset: np.ndarray
    contacts: dict
    rig_joints: dict
    source_joints: dict
    fps: float
    clavicle_turn: dict = field(default_factory=dict)
    driven: dict = field(default_factory=dict)


@dataclass
class RetargetSettings:
    """``leg_ik``: ankles on the scaled source's (two-bone IK), so feet tread where the source's do;
    ``arm_ik``: wrists too, so hands follow (an arm longer than the source's then bends to reach;
    off, arms follow the source's directions);
    ``foot_lock``: ankles held where the source's foot rests (``contact_speed`` m/s, ``contact_height``
    m above its lowest, at least ``contact_seconds`` long, eased over ``ease_seconds``); ``twist``:
    spread along twist bones; ``clavicle_deg``: the most a clavicle turns off its rest on the spine
    towards the source's shoulder (30°, about the clavicle's own range of elevation and protraction;
    0: rigid, as the body model keeps it)."""

    leg_ik: bool = True
    arm_ik: bool = True
    foot_lock: bool = True
    twist: bool = True
    contact_speed: float = 0.15
    contact_height: float = 0.08
    contact_seconds: float = 0.1
    ease_seconds: float = 0.1
    clavicle_deg: float = 30.0


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _axis_rotation(axis, angle):
    return rotation_vector_to_matrix(axis * np.asarray(angle)[..., None])


def _twist_angle(R, axis):
    """Twist (…,) of rotations R (…×3×3) about a unit ``axis`` (swing–twist split)."""
    q = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat().reshape(R.shape[:-2] + (4,))
    return 2.0 * np.arctan2(q[..., :3] @ axis, q[..., 3])


def contact_frames(positions, fps, settings):
    """Frames (T bool) where a foot joint (T×3, source metres, z up) rests: slower than
    ``contact_speed`` and within ``contact_height`` of its lowest (5th percentile) height, in runs of
    at least ``contact_seconds``."""
    speed = np.linalg.norm(np.gradient(positions, axis=0), axis=-1) * fps
    height = positions[:, 2]
    resting = (speed < settings.contact_speed) & (height < np.percentile(height, 5) + settings.contact_height)
    shortest = max(1, round(settings.contact_seconds * fps))
    out = np.zeros_like(resting)
    for start, stop in _runs(resting):
        if stop - start >= shortest:
            out[start:stop] = True
    return out


def _runs(flags):
    edges = np.diff(np.concatenate([[0], flags.astype(int), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)))


def locked_goals(goals, contacts, ease):
    """Goals (T×3) held at each contact run's mean and eased linearly back over ``ease`` frames."""
    out = goals.copy()
    T = len(goals)
    weight = np.zeros(T)
    offset = np.zeros((T, 3))
    for start, stop in _runs(contacts):
        held = goals[start:stop].mean(axis=0)
        offset[start:stop] = held - goals[start:stop]
        weight[start:stop] = 1.0
        for frames, edge in ((np.arange(max(0, start - ease), start), start),
                             (np.arange(stop, min(T, stop + ease)), stop - 1)):
            w = 1.0 - np.abs(frames - edge) / (ease + 1)
            take = w > weight[frames]
            offset[frames[take]] = held - goals[edge]
            weight[frames[take]] = w[take]
    return out + weight[:, None] * offset


def _two_bone(root, goal, a, b, normal, side, pole):
    """Mid-joint and reached end (T×3) of a two-bone chain from ``root`` towards ``goal`` (law of
    cosines), the mid-joint turned about root→goal as near as it goes to ``pole`` (the source's
    knee or elbow); where the pole lies on that line (a straight limb) it bends in the plane normal
    to ``normal`` on the ``side`` (±1) of its hinge, blending smoothly between the two."""
    reach = goal - root
    d = np.linalg.norm(reach, axis=-1)
    w = _unit(reach)
    d = np.clip(d, abs(a - b) + 1e-6, a + b - 1e-9)
    cos = np.clip((a * a + d * d - b * b) / (2 * a * d), -1.0, 1.0)
    towards = pole - root
    towards -= np.sum(towards * w, axis=-1, keepdims=True) * w
    perp = _unit(towards + 0.05 * a * _unit(-side * np.cross(normal, w)))
    mid = root + a * (cos[:, None] * w + np.sqrt(1 - cos ** 2)[:, None] * perp)
    return mid, root + d[:, None] * w


class _Chains:
    """The rig's chains: first and last bone, rest start (the first head) and rest direction."""

    def __init__(self, rig, bone_map):
        self.bones = {role: [rig.index[b] for b in bone_map.chains[role]] for role in ORDER if role in bone_map.chains}
        heads, tails = rig.heads, rig.tails
        self.start = {role: heads[bones[0]] for role, bones in self.bones.items()}
        self.end = {}
        for role, bones in self.bones.items():
            child = CHILD_ROLE.get(role)
            self.end[role] = self.start[child] if child in self.bones else tails[bones[-1]]

    def parent(self, role):
        """The role whose chain carries this one (a shoulder: its clavicle, else the spine)."""
        if role.endswith("shoulder"):
            clavicle = role[0] + "clavicle"
            return clavicle if clavicle in self.bones else "spine"
        return PARENT_ROLE[role]


def retarget_to_rig(skeleton, bone_lengths, poses, fps, rig, bone_map, settings=None):
    """A :class:`RigMotion` for body-model poses (T×D) on ``rig`` through ``bone_map``; see the module
    docstring for the steps."""
    settings = settings or RetargetSettings()
    absent = [r for r in ("pelvis", "spine", "neck", *MEASURED_ROLES) if r not in skeleton.joint_index]
    if absent:
        raise InputError(f"the motion is not on the full body model: it has no {', '.join(absent)}", source="motion")
    poses = skeleton.validate_poses(poses, source="motion")
    fk = skeleton.forward_kinematics(poses, bone_lengths)
    index = skeleton.joint_index
    T = len(poses)
    src_rest = skeleton.rest_positions(bone_lengths)
    src_joints = fk.joint_positions
    src_rot = np.broadcast_to(np.eye(3), (T, skeleton.n_joints, 3, 3)).copy()
    src_rot[:, skeleton.bone_joints] = fk.bone_transforms[:, :, :3, :3]
    chains = _Chains(rig, bone_map)
    up = rig.up

    # 1. the similarity x -> s·Rf·x + o
    def leg(p, side):
        return np.linalg.norm(p[f"{side}knee"] - p[f"{side}hip"]) + np.linalg.norm(p[f"{side}ankle"] - p[f"{side}knee"])
    src_named = {r: src_rest[index[r]] for r in MEASURED_ROLES + ("spine", "neck")}
    scale = sum(leg(chains.start, s) for s in "lr") / sum(leg(src_named, s) for s in "lr")
    turn = _frame_rotation(src_named["lhip"] - src_named["rhip"], np.array([0.0, 0.0, 1.0]),
                           chains.start["lhip"] - chains.start["rhip"], up)
    ankle_height = (src_rest[index["lankle"], 2] + src_rest[index["rankle"], 2]) / 2 - src_rest[:, 2].min()
    ground = (chains.start["lankle"] + chains.start["rankle"]) / 2 - scale * ankle_height * up
    hip_centre = (chains.start["lhip"] + chains.start["rhip"]) / 2
    offset = hip_centre - np.dot(hip_centre - ground, up) * up

    def place(x):
        return scale * x @ turn.T + offset
    joints = place(src_joints)  # T×J×3 in the rig's space
    rot = turn @ src_rot @ turn.T  # T×J×3×3 world rotations from rest, in the rig's space
    rest_dir = {r: turn @ (src_rest[skeleton.children[index[r]][0]] - src_rest[index[r]])
                for r in ORDER if r in index and skeleton.children[index[r]]}

    # 2. rest alignment and the chains' world rotations
    W = {}
    src_hips = turn @ (src_named["lhip"] - src_named["rhip"])
    for role in ORDER:
        if role not in chains.bones:
            continue
        if role in RIGID_ROLES:
            W[role] = W[PARENT_ROLE[role]]
            continue
        if role == "pelvis":
            x_rig = chains.start["lhip"] - chains.start["rhip"]
            z_rig = chains.start["spine"] - hip_centre
            z_src = turn @ (src_named["spine"] - (src_named["lhip"] + src_named["rhip"]) / 2)
            align = _frame_rotation(x_rig, z_rig, src_hips, z_src)
        elif role == "spine":
            align = _frame_rotation(chains.start["lshoulder"] - chains.start["rshoulder"],
                                    chains.end["spine"] - chains.start["spine"],
                                    turn @ (src_named["lshoulder"] - src_named["rshoulder"]), rest_dir["spine"])
        else:
            with np.errstate(invalid="ignore", divide="ignore"):  # a chain without direction is refused below
                align = _minimal_rotation(chains.end[role] - chains.start[role], rest_dir[role])
        if not np.all(np.isfinite(align)):
            raise InputError(f"the rest pose of the {role!r} chain ({', '.join(bone_map.chains[role])}) has no "
                             "direction: its start and end coincide", source="armature", where=role)
        W[role] = rot[:, index[role]] @ align

    root_bone = chains.bones["pelvis"][0]
    src_hip_centre = (joints[:, index["lhip"]] + joints[:, index["rhip"]]) / 2
    root_head = src_hip_centre - np.einsum("tij,j->ti", W["pelvis"], hip_centre - rig.heads[root_bone])

    def starts(W):
        """Each chain's posed start (T×3), parents first: rigid on the parent chain's rotation."""
        out = {"pelvis": root_head}
        for role in ORDER:
            if role in chains.bones and role != "pelvis":
                parent = chains.parent(role)
                out[role] = out[parent] + np.einsum("tij,j->ti", W[parent], chains.start[role] - chains.start[parent])
        return out

    # 3. clavicles towards the source's shoulders (bounded), then limb IK with the foot lock
    clavicle_turn = {}
    if settings.clavicle_deg > 0:
        posed = starts(W)
        for s in "lr":
            clavicle, shoulder = s + "clavicle", s + "shoulder"
            if clavicle not in chains.bones:
                continue
            aim = joints[:, index[shoulder]]
            if settings.arm_ik:  # a hand beyond the arm's reach pulls the shoulder after it
                wrist, elbow = s + "wrist", s + "elbow"
                arm = sum(np.linalg.norm(chains.start[b] - chains.start[a]) for a, b in ((shoulder, elbow), (elbow, wrist)))
                to_hand = joints[:, index[wrist]] - aim
                beyond = np.maximum(np.linalg.norm(to_hand, axis=-1) - arm, 0.0)
                aim = aim + beyond[:, None] * _unit(to_hand)
            turn_to = _minimal_rotation(posed[shoulder] - posed[clavicle], aim - posed[clavicle])
            rotvec = Rotation.from_matrix(turn_to).as_rotvec()
            angle = np.linalg.norm(rotvec, axis=-1)
            bound = np.radians(settings.clavicle_deg)
            rotvec *= (np.minimum(angle, bound) / np.maximum(angle, 1e-12))[:, None]
            W[clavicle] = rotation_vector_to_matrix(rotvec) @ W[clavicle]
            clavicle_turn[clavicle] = np.degrees(np.minimum(angle, bound))
    contacts = {}
    posed = starts(W)
    for upper, mid, end in LIMBS:
        if not (settings.leg_ik if end.endswith("ankle") else settings.arm_ik):
            continue
        goal = joints[:, index[end]]
        if settings.foot_lock and end.endswith("ankle"):
            contacts[end] = contact_frames(src_joints[:, index[end]], fps, settings)
            goal = locked_goals(goal, contacts[end], max(1, round(settings.ease_seconds * fps)))
        k = skeleton.joint_dofs(mid)[0]
        hinge = np.eye(3)[skeleton.dof_axis[k - 6]]
        normal = np.einsum("tij,j->ti", rot[:, index[upper]], turn @ hinge)
        side = 1.0 if skeleton.upper[k] > -skeleton.lower[k] else -1.0
        a = np.linalg.norm(chains.start[mid] - chains.start[upper])
        b = np.linalg.norm(chains.start[end] - chains.start[mid])
        elbow, reached = _two_bone(posed[upper], goal, a, b, normal, side, joints[:, index[mid]])
        for role, direction in ((upper, elbow - posed[upper]), (mid, reached - elbow)):
            rest = _unit(chains.end[role] - chains.start[role])
            now = np.einsum("tij,j->ti", W[role], rest)
            W[role] = _minimal_rotation(now, _unit(direction)) @ W[role]
    for role in ("ltoe", "rtoe"):
        if role in W:
            W[role] = W[PARENT_ROLE[role]]

    # 4. per-bone rotations, twist spread along twist bones
    per_bone = {}
    for role, bones in chains.bones.items():
        if settings.twist and role in TWIST_ROLES and len(bones) > 1:
            parent = W[chains.parent(role)]
            axis = _unit(chains.end[role] - chains.start[role])
            local = np.swapaxes(parent, -1, -2) @ W[role]
            angle = _twist_angle(local, axis)
            swing = local @ _axis_rotation(axis, -angle)
            for k, b in enumerate(bones):
                per_bone[b] = parent @ swing @ _axis_rotation(axis, angle * (k + 1) / len(bones))
        else:
            for b in bones:
                per_bone[b] = W[role]

    # 5. pose matrices along the chains, then bases in the armature's own hierarchy
    head = starts(W)
    B = len(rig.names)
    pose = np.empty((T, B, 4, 4))
    keyed = np.zeros(B, dtype=bool)
    placed = {}
    for role, bones in chains.bones.items():
        h = head[role]
        for k, b in enumerate(bones):
            if k:
                prev = bones[k - 1]
                h = placed[prev][:, :3, 3] + np.einsum("tij,j->ti", per_bone[prev], rig.heads[b] - rig.heads[prev])
            P = np.zeros((T, 4, 4))
            P[:, :3, :3] = per_bone[b] @ rig.rest[b, :3, :3]
            P[:, :3, 3] = h
            P[:, 3, 3] = 1.0
            placed[b] = P
            keyed[b] = True
    inv_rest = np.linalg.inv(rig.rest)
    basis = np.broadcast_to(np.eye(4), (T, B, 4, 4)).copy()
    for b in rig.order:
        p = rig.parents[b]
        inherited = rig.rest[b] if p < 0 else pose[:, p] @ inv_rest[p] @ rig.rest[b]
        if b in placed:
            pose[:, b] = placed[b]
            basis[:, b] = np.linalg.solve(inherited, placed[b])
        else:
            pose[:, b] = inherited
    size = np.linalg.norm(rig.heads.max(axis=0) - rig.heads.min(axis=0))
    moved = keyed & (np.abs(basis[:, :, :3, 3]).max(axis=0).max(axis=-1) > 1e-6 * size)
    rig_joints = {r: pose[:, chains.bones[r][0], :3, 3] for r in MEASURED_ROLES}
    source_joints = {r: joints[:, index[r]] for r in MEASURED_ROLES}
    return RigMotion(basis, pose, keyed, moved, float(scale), turn, offset, contacts, rig_joints, source_joints,
                     float(fps), clavicle_turn)


def solve_controls(rig, controls, desired, evaluate, tolerance, passes=8):
    """Bases (name → T×4×4) of a rig's controls that put the deform bones following them on ``desired``
    (T×B×4×4 armature-space pose matrices, :attr:`RigMotion.pose`), through whatever constraints the
    rig has: ``evaluate(bases, bones, frames)`` poses the controls at those frames, lets the rig
    evaluate and returns the ``bones``' pose matrices (len(frames)×len(bones)×4×4).

    ``controls`` are (control, follower, carrier), parents first. Each pass snaps every control
    as Rigify's own FK/IK snapping does: the control goes to where it must be for its follower to
    land on the desired pose, keeping the follower's measured relation to it; its basis comes from
    its parent's measured pose, moved with the carrier's change of this pass (so a chain settles in
    one pass where it is rigid, and in the next ones where the rig interpolates); a frame whose
    followers are all within ``tolerance`` is not evaluated again. Returns the bases, per follower
    the distance (T) of its head from the desired one after the last pass, and the passes run
    (until every distance is under ``tolerance``, at most ``passes``)."""
    index = rig.index
    T = len(desired)
    parent_of = {c: (rig.names[rig.parents[index[c]]] if rig.parents[index[c]] >= 0 else None) for c, _, _ in controls}
    read = list(dict.fromkeys([name for c, f, _ in controls for name in (c, f, parent_of[c]) if name is not None]))
    bases = {c: np.broadcast_to(np.eye(4), (T, 4, 4)).copy() for c, _, _ in controls}

    static = np.arange(1)  # all bases are the identity: one evaluation holds for every frame
    now = {name: np.repeat(pose[None], T, axis=0) for name, pose in zip(read, evaluate(bases, read, static)[0])}
    active = np.arange(T)
    for done in range(1, passes + 1):
        moved = {}
        for control, follower, carrier in controls:
            c, parent = index[control], parent_of[control]
            target = desired[:, index[follower]] @ np.linalg.solve(now[follower], now[control])
            if parent is None:
                inherited = np.broadcast_to(rig.rest[c], (T, 4, 4))
            else:
                posed = now[parent]
                if carrier in moved:
                    posed = moved[carrier] @ np.linalg.solve(now[carrier], posed)
                p = index[parent]
                inherited = posed @ np.linalg.solve(rig.rest[p], rig.rest[c])
            bases[control][active] = np.linalg.solve(inherited[active], target[active])
            moved[control] = target
        for i, pose in enumerate(np.moveaxis(evaluate(bases, read, active), 1, 0)):
            now[read[i]][active] = pose
        errors = {f: np.linalg.norm(now[f][:, :3, 3] - desired[:, index[f], :3, 3], axis=-1) for _, f, _ in controls}
        active = np.flatnonzero(np.max(list(errors.values()), axis=0) >= tolerance)
        if not len(active):
            break
    return bases, errors, done


def rig_pose_matrices(rig, basis):
    """Armature-space pose matrices (T×B×4×4) of pose-bone bases, as Blender composes them."""
    pose = np.empty_like(basis)
    inv_rest = np.linalg.inv(rig.rest)
    for b in rig.order:
        p = rig.parents[b]
        pose[:, b] = (rig.rest[b] if p < 0 else pose[:, p] @ inv_rest[p] @ rig.rest[b]) @ basis[:, b]
    return pose


def joint_error(motion):
    """Per measured role, the mean distance (rig units) between the rig's joint and the scaled
    source's; divide by ``motion.scale`` for source metres."""
    return {r: float(np.linalg.norm(motion.rig_joints[r] - motion.source_joints[r], axis=-1).mean())
            for r in MEASURED_ROLES}


def contact_speed(positions, contacts, fps):
    """Speeds (units/s) of a joint (T×3) on the frames inside contact runs (edges excluded)."""
    speed = np.linalg.norm(np.gradient(positions, axis=0), axis=-1) * fps
    inside = contacts & np.roll(contacts, 1) & np.roll(contacts, -1)
    inside[[0, -1]] = False
    return speed[inside]


def proportion_gap(skeleton, bone_lengths, rig, bone_map, arm_ik=False):
    """Per measured role, how far (rig units) the rig's joint stays from the scaled source's when the
    source stands in its rest pose: what the rig's own proportions force on a retarget that only
    turns bones (a longer thigh cannot put the knee where the source's is); the arms point where the
    source's do, or with ``arm_ik`` reach for its wrists (an elbow then goes where the rig's arm
    lengths put it)."""
    standing = skeleton.rest_pose()
    standing[2] = -skeleton.rest_positions(bone_lengths)[:, 2].min()
    motion = retarget_to_rig(skeleton, bone_lengths, np.stack([standing] * 3), 30.0, rig, bone_map,
                             RetargetSettings(arm_ik=arm_ik, foot_lock=False))
    return joint_error(motion)
