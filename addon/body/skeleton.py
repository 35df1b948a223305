"""Kinematic tree, pose vectors and forward kinematics with twists and exponential maps.

Thesis §3.3, §3.4.4 (kinematic tree, Fig. 3.4) and Appendix A.  World frame: Z up, metres,
the subject faces -Y in the rest pose (a T-pose), so the subject's left is +X.

Every rotational degree of freedom is a twist about a world axis (x, y or z) through its joint's
rest position (eq. A.9).  The motion of the rigid segment below joint ``j`` is the product of the
exponentials along the chain (eq. A.5)::

    G_j = G_parent(j) · exp(ξ_j1 θ_j1) · exp(ξ_j2 θ_j2) · ...,   G_root = [R(φ) | r]

where ``r`` is the global translation and ``φ`` the global rotation as a rotation vector
(exponential map of so(3)).  Pose vector layout: ``[r (3), φ (3), θ_1 ... θ_K]`` in radians
and metres.  Bone lengths (the anthropometric parameters) live apart from the pose: rest joint
positions are ``rest[j] = rest[parent] + length[j] · direction[j]``.
"""

from dataclasses import dataclass

import numpy as np

from .errors import InputError

AXES = "xyz"
ROOT_DOF_NAMES = ("root_tx", "root_ty", "root_tz", "root_rx", "root_ry", "root_rz")


@dataclass(frozen=True)
class JointSpec:
    """One joint: its rest offset from the parent and its rotational DOFs.

    ``dofs`` are world axes in product order (``"zyx"`` means R = Rz·Ry·Rx), ``limits`` the
    (low, high) range of each DOF in degrees.
    """

    name: str
    parent: str | None
    offset: tuple[float, float, float]
    dofs: str = ""
    limits: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class CollisionSphere:
    """A sphere on the segment from joint ``start`` to joint ``end`` (eq. 3.29–3.31).

    Its centre is at ``fraction`` along the segment; its radius scales with the segment.
    """

    limb: str
    start: int
    end: int
    fraction: float
    radius: float


@dataclass
class FKResult:
    """Forward kinematics of P poses: joint positions (P×J×3), bone transforms (P×B×4×4)."""

    joint_positions: np.ndarray
    bone_transforms: np.ndarray


def rotation_vector_to_matrix(rotvec):
    """Exponential map so(3) → SO(3) (Rodrigues, eq. A.6) for (...×3) rotation vectors."""
    rotvec = np.asarray(rotvec, dtype=float)
    theta = np.linalg.norm(rotvec, axis=-1)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    k = rotvec / safe[..., None]
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    zero = np.zeros_like(kx)
    K = np.stack([zero, -kz, ky, kz, zero, -kx, -ky, kx, zero], axis=-1).reshape(rotvec.shape[:-1] + (3, 3))
    s = np.where(small, 1.0, np.sin(theta))[..., None, None]
    c = np.where(small, 0.0, 1.0 - np.cos(theta))[..., None, None]
    R = np.eye(3) + s * K + c * (K @ K)
    # first-order expansion for tiny angles keeps the map smooth at the identity
    Ks = np.stack([zero, -rotvec[..., 2], rotvec[..., 1], rotvec[..., 2], zero, -rotvec[..., 0],
                   -rotvec[..., 1], rotvec[..., 0], zero], axis=-1).reshape(R.shape)
    return np.where(small[..., None, None], np.eye(3) + Ks, R)


def matrix_to_rotation_vector(R):
    """Logarithm SO(3) → so(3) for (...×3×3) rotation matrices (inverse of the exponential map)."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=float)
    flat = R.reshape(-1, 3, 3)
    return Rotation.from_matrix(flat).as_rotvec().reshape(R.shape[:-2] + (3,))


class Skeleton:
    """A kinematic tree of named joints with per-DOF limits (thesis §3.4.4, App. A).

    Joints are kept in topological order (parents first).  A *bone* is a joint that owns a
    segment, i.e. has at least one child; leaves are end sites (head top, hand, toe).
    """

    def __init__(self, joints, spheres=(), collision_pairs=(), mirror_pairs=(), effectors=None):
        self.specs = tuple(joints)
        names = [j.name for j in self.specs]
        if len(set(names)) != len(names):
            raise InputError("joint names must be unique", source="skeleton")
        self.joint_names = names
        index = {n: i for i, n in enumerate(names)}
        self.joint_index = index
        parents = []
        for i, spec in enumerate(self.specs):
            if spec.parent is None:
                if i != 0:
                    raise InputError(f"joint {spec.name!r} has no parent; only the first joint is the root",
                                     source="skeleton")
                parents.append(-1)
                continue
            if spec.parent not in index or index[spec.parent] >= i:
                raise InputError(f"joint {spec.name!r}: parent {spec.parent!r} must be listed before it",
                                 source="skeleton")
            parents.append(index[spec.parent])
        self.parents = np.array(parents)
        offsets = np.array([j.offset for j in self.specs], dtype=float)
        self.default_lengths = np.linalg.norm(offsets, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            self.rest_directions = np.where(self.default_lengths[:, None] > 0,
                                            offsets / np.maximum(self.default_lengths[:, None], 1e-12), 0.0)
        children = [[] for _ in names]
        for i, p in enumerate(self.parents):
            if p >= 0:
                children[p].append(i)
        self.children = children
        self.bone_joints = np.array([i for i in range(len(names)) if children[i]])
        self.bone_of_joint = {int(j): b for b, j in enumerate(self.bone_joints)}
        depth = np.zeros(len(names), dtype=int)
        for i in range(1, len(names)):
            depth[i] = depth[self.parents[i]] + 1
        self._levels = [np.flatnonzero(depth == d) for d in range(1, depth.max() + 1)]

        dof_names, dof_joint, dof_axis, dof_slot, lower, upper = list(ROOT_DOF_NAMES), [], [], [], [], []
        for i, spec in enumerate(self.specs):
            if len(spec.dofs) > 3 or any(a not in AXES for a in spec.dofs) or len(set(spec.dofs)) != len(spec.dofs):
                raise InputError(f"joint {spec.name!r}: dofs {spec.dofs!r} must be up to 3 distinct axes of 'xyz'",
                                 source="skeleton")
            if len(spec.limits) != len(spec.dofs):
                raise InputError(f"joint {spec.name!r}: one (low, high) limit per DOF is required", source="skeleton")
            for slot, (axis, (lo, hi)) in enumerate(zip(spec.dofs, spec.limits)):
                if not lo <= hi:
                    raise InputError(f"joint {spec.name!r}: limit ({lo}, {hi}) has low > high", source="skeleton")
                dof_names.append(f"{spec.name}_r{axis}")
                dof_joint.append(i)
                dof_axis.append(AXES.index(axis))
                dof_slot.append(slot)
                lower.append(np.radians(lo))
                upper.append(np.radians(hi))
        self.dof_names = dof_names
        self.dof_joint = np.array(dof_joint, dtype=int)
        self.dof_axis = np.array(dof_axis, dtype=int)
        self.dof_slot = np.array(dof_slot, dtype=int)
        self.lower = np.concatenate([np.full(6, -np.inf), lower])
        self.upper = np.concatenate([np.full(6, np.inf), upper])

        self.spheres = tuple(spheres)
        limbs = sorted({s.limb for s in self.spheres})
        self.limbs = limbs
        self.collision_pairs = tuple(tuple(p) for p in collision_pairs)
        for a, b in self.collision_pairs:
            if a not in limbs or b not in limbs:
                raise InputError(f"collision pair ({a}, {b}) names a limb without spheres", source="skeleton")
        self._pair_index = self._collision_index()

        self.mirror_pairs = tuple(tuple(p) for p in mirror_pairs)
        self.joint_mirror = self._joint_mirror()
        self.mirror_permutation, self.mirror_sign = self._pose_mirror()
        self.effectors = dict(effectors or {})
        for name, chain in self.effectors.items():
            for j in chain:
                if j not in index:
                    raise InputError(f"effector {name!r} names unknown joint {j!r}", source="skeleton")

    def with_offsets(self, offsets):
        """The same joints, DOFs, limits, spheres and mirror map with new rest offsets (J×3).

        Offsets are the anthropometry of one subject (lengths and the fixed shape of the pelvis
        and shoulder girdle); poses keep their meaning because DOF axes stay world-aligned.
        """
        offsets = np.asarray(offsets, dtype=float)
        specs = [JointSpec(s.name, s.parent, tuple(float(v) for v in o), s.dofs, s.limits)
                 for s, o in zip(self.specs, offsets)]
        return Skeleton(specs, self.spheres, self.collision_pairs, self.mirror_pairs, self.effectors)

    # ------------------------------------------------------------------ layout
    @property
    def n_joints(self):
        return len(self.joint_names)

    @property
    def n_dofs(self):
        return len(self.dof_names)

    @property
    def bone_names(self):
        return [self.joint_names[j] for j in self.bone_joints]

    def dof_index(self, name):
        """Index of a pose-vector entry by name (``"lknee_rx"``, ``"root_tz"``)."""
        try:
            return self.dof_names.index(name)
        except ValueError:
            raise InputError(f"unknown DOF {name!r}; known: {', '.join(self.dof_names)}", source="skeleton")

    def joint_dofs(self, joint):
        """Pose-vector indices of the DOFs of one joint (by name or index), in product order."""
        j = self.joint_index[joint] if isinstance(joint, str) else int(joint)
        if j == 0:
            return np.arange(6)
        return 6 + np.flatnonzero(self.dof_joint == j)

    def rest_pose(self):
        """The zero pose vector: the T-pose at the origin."""
        return np.zeros(self.n_dofs)

    def rest_positions(self, bone_lengths=None):
        """Rest joint positions (…×J×3) for bone lengths (…×J), default lengths if None."""
        lengths = self._lengths(bone_lengths)
        segs = lengths[..., :, None] * self.rest_directions
        rest = np.zeros(segs.shape)
        for level in self._levels:
            rest[..., level, :] = rest[..., self.parents[level], :] + segs[..., level, :]
        return rest

    def _lengths(self, bone_lengths):
        if bone_lengths is None:
            return self.default_lengths
        lengths = np.asarray(bone_lengths, dtype=float)
        if lengths.shape[-1] != self.n_joints:
            raise InputError(f"bone lengths have {lengths.shape[-1]} entries, the skeleton has {self.n_joints} joints",
                             source="bone lengths")
        if not np.all(np.isfinite(lengths)) or np.any(lengths < 0):
            raise InputError("bone lengths must be finite and non-negative (metres)", source="bone lengths")
        return lengths

    # ------------------------------------------------------------------ limits
    def within_limits(self, poses, tol=1e-9):
        """Boolean (P,) — every DOF inside its limits."""
        poses = np.atleast_2d(poses)
        return np.all((poses >= self.lower - tol) & (poses <= self.upper + tol), axis=-1)

    def clip_to_limits(self, poses):
        """Poses with every DOF clamped into its limits."""
        return np.clip(poses, self.lower, self.upper)

    def sample_poses(self, n, rng, spread=1.0):
        """``n`` random valid poses: joint DOFs uniform in their limits around the T-pose.

        ``spread`` scales the sampled range about zero (clipped to the limits); the root is at
        the origin with a uniform heading.
        """
        poses = np.zeros((n, self.n_dofs))
        lo, hi = self.lower[6:], self.upper[6:]
        poses[:, 6:] = rng.uniform(np.maximum(lo, lo * spread), np.minimum(hi, hi * spread), size=(n, len(lo)))
        poses[:, 5] = rng.uniform(-np.pi, np.pi, size=n)
        return poses

    # ------------------------------------------------------------------ kinematics
    def forward_kinematics(self, poses, bone_lengths=None):
        """FK for P poses (P×D or D) with twists and exponential maps (eq. A.5, A.9).

        Returns joint positions (P×J×3, metres) and bone transforms (P×B×4×4) that map rest
        points of each bone's segment to their posed world positions — ready for skinning.
        Bone lengths are (J,) for all poses or (P×J) per pose.

        Each twist is about a world axis through the joint, so right-multiplying by its
        exponential rotates two columns of the accumulated rotation; arrays are kept
        component-major (…×P) so every step is a contiguous vector operation over particles.
        """
        poses = self.validate_poses(poses)
        P = poses.shape[0]
        q = np.moveaxis(self.rest_positions(bone_lengths), -1, 0)  # 3×J or 3×P×J
        if q.ndim == 3:
            q = np.moveaxis(q, 1, 2)  # 3×J×P
        J = self.n_joints
        Rw = np.empty((J, 3, 3, P))
        tw = np.empty((J, 3, P))
        pos = np.empty((J, 3, P))
        Rw[0] = np.moveaxis(rotation_vector_to_matrix(poses[:, 3:6]), 0, -1)
        pos[0] = poses[:, :3].T
        cos, sin = np.cos(poses[:, 6:].T), np.sin(poses[:, 6:].T)
        dofs_of = [np.flatnonzero(self.dof_joint == j) for j in range(J)]
        for j in range(J):
            qj = q[:, j, None] if q.ndim == 2 else q[:, j]
            if j:
                p = self.parents[j]
                pos[j] = np.einsum("ikp,kp->ip", Rw[p], np.broadcast_to(qj, (3, P))) + tw[p]
                Rw[j] = Rw[p]
            R = Rw[j]
            for k in dofs_of[j]:
                a = self.dof_axis[k]
                ci, cj = (a + 1) % 3, (a + 2) % 3
                col_i = R[:, ci] * cos[k] + R[:, cj] * sin[k]
                R[:, cj] = R[:, cj] * cos[k] - R[:, ci] * sin[k]
                R[:, ci] = col_i
            tw[j] = pos[j] - np.einsum("ikp,kp->ip", R, np.broadcast_to(qj, (3, P)))
        T = np.zeros((P, len(self.bone_joints), 4, 4))
        T[:, :, :3, :3] = np.moveaxis(Rw[self.bone_joints], -1, 0)
        T[:, :, :3, 3] = np.moveaxis(tw[self.bone_joints], -1, 0)
        T[:, :, 3, 3] = 1.0
        return FKResult(joint_positions=np.moveaxis(pos, -1, 0).copy(), bone_transforms=T)

    def pose_from_world_rotations(self, root_positions, world_rotations):
        """Pose vectors (T×D) whose segments best follow given world rotations (T×J×3×3).

        ``world_rotations[t, j]`` is the rotation of joint j's segment relative to the rest
        pose.  Joints are visited parents first; each joint's local rotation is taken relative
        to the *reconstructed* parent, so what a joint with fewer than 3 DOFs cannot express
        is absorbed by its children.  3 DOFs: exact Euler angles in the joint's product order;
        2 DOFs: the first two of a 3-axis decomposition; 1 DOF: the twist about the hinge axis
        (swing–twist split).  Angles are in (−π, π]; limits are not applied.
        """
        from scipy.spatial.transform import Rotation

        Rs = np.asarray(world_rotations, dtype=float)
        T = Rs.shape[0]
        poses = np.zeros((T, self.n_dofs))
        poses[:, :3] = root_positions
        poses[:, 3:6] = matrix_to_rotation_vector(Rs[:, 0])
        rebuilt = np.empty_like(Rs)
        rebuilt[:, 0] = rotation_vector_to_matrix(poses[:, 3:6])
        for j in range(1, self.n_joints):
            parent = rebuilt[:, self.parents[j]]
            dofs = self.joint_dofs(j)
            axes = self.specs[j].dofs
            if len(axes) == 0:
                rebuilt[:, j] = parent
                continue
            local = Rotation.from_matrix(np.swapaxes(parent, -1, -2) @ Rs[:, j])
            if len(axes) == 1:
                q = local.as_quat()  # x, y, z, w
                a = AXES.index(axes)
                angles = (2.0 * np.arctan2(q[:, a], q[:, 3]))[:, None]
                angles = (angles + np.pi) % (2 * np.pi) - np.pi
            else:
                order = axes + "".join(a for a in AXES if a not in axes)
                angles = local.as_euler(order.upper())[:, :len(axes)]
            poses[:, dofs] = angles
            kept = Rotation.from_euler(axes.upper(), angles).as_matrix()
            rebuilt[:, j] = parent @ kept
        return poses

    def joint_positions(self, poses, bone_lengths=None):
        """Joint positions only (P×J×3)."""
        return self.forward_kinematics(poses, bone_lengths).joint_positions

    def validate_poses(self, poses, source="pose"):
        """Poses as a float (P×D) array; a clear error for a wrong width or NaN."""
        poses = np.asarray(poses, dtype=float)
        if poses.ndim == 1:
            poses = poses[None]
        if poses.ndim != 2 or poses.shape[1] != self.n_dofs:
            raise InputError(f"pose vectors must have {self.n_dofs} entries (got shape {poses.shape})", source=source)
        if not np.all(np.isfinite(poses)):
            raise InputError("pose vectors contain NaN or infinite values", source=source)
        return poses

    # ------------------------------------------------------------------ mirror
    def _joint_mirror(self):
        perm = np.arange(self.n_joints)
        for a, b in self.mirror_pairs:
            ia, ib = self.joint_index[a], self.joint_index[b]
            perm[ia], perm[ib] = ib, ia
        return perm

    def _pose_mirror(self):
        """Reflection x → -x is a signed permutation of the pose vector.

        For a reflection M = diag(-1, 1, 1): M R(ω) M = R(-M ω), so rotations about x keep
        their sign while rotations about y and z flip; the translation's x flips.
        """
        perm = np.arange(self.n_dofs)
        sign = np.ones(self.n_dofs)
        sign[[0, 4, 5]] = -1.0
        for k in range(6, self.n_dofs):
            joint = self.dof_joint[k - 6]
            axis = self.dof_axis[k - 6]
            target = self.joint_mirror[joint]
            match = np.flatnonzero((self.dof_joint == target) & (self.dof_axis == axis))
            if len(match) != 1:
                raise InputError(f"joint {self.joint_names[joint]!r} and its mirror "
                                 f"{self.joint_names[target]!r} have different DOFs", source="skeleton")
            perm[k] = 6 + match[0]
            sign[k] = 1.0 if axis == 0 else -1.0
        return perm, sign

    def mirror_poses(self, poses):
        """Left/right mirrored poses (reflection through the sagittal plane x = 0)."""
        poses = np.asarray(poses, dtype=float)
        return poses[..., self.mirror_permutation] * self.mirror_sign

    def mirror_points(self, points):
        """Mirror joint positions (…×J×3): reflect x and swap left/right joints."""
        points = np.asarray(points, dtype=float)[..., self.joint_mirror, :].copy()
        points[..., 0] *= -1.0
        return points

    # ------------------------------------------------------------------ collision
    def _collision_index(self):
        by_limb = {limb: [i for i, s in enumerate(self.spheres) if s.limb == limb] for limb in self.limbs}
        ks, ls = [], []
        for a, b in self.collision_pairs:
            for k in by_limb[a]:
                for l in by_limb[b]:
                    ks.append(k)
                    ls.append(l)
        return np.array(ks, dtype=int), np.array(ls, dtype=int)

    def sphere_centres_and_radii(self, joint_positions, bone_lengths=None):
        """Limb sphere centres (P×S×3) and radii (S,) or (P×S) for posed joints."""
        start = np.array([s.start for s in self.spheres])
        end = np.array([s.end for s in self.spheres])
        frac = np.array([s.fraction for s in self.spheres])[:, None]
        centres = joint_positions[..., start, :] * (1 - frac) + joint_positions[..., end, :] * frac
        radii = np.array([s.radius for s in self.spheres])
        if bone_lengths is not None:
            default = self.default_lengths[end]  # a collapsed segment (a CMU spine at the pelvis) keeps its radius
            scale = self._lengths(bone_lengths)[..., end] / np.where(default > 0, default, 1.0)
            radii = radii * np.where(default > 0, scale, 1.0)
        return centres, radii

    def collision_depth(self, joint_positions, bone_lengths=None):
        """Interpenetration ζ of the colliding limb pairs (P,), metres (eq. 3.29–3.31).

        Eq. 3.29 as printed sums d·u(d − r); the intended penalty grows with the overlap, so we
        sum the penetration depth (r − d)·u(r − d) over sphere pairs of the listed limb pairs.
        """
        ks, ls = self._pair_index
        if len(ks) == 0:
            return np.zeros(joint_positions.shape[:-2])
        centres, radii = self.sphere_centres_and_radii(joint_positions, bone_lengths)
        d = np.linalg.norm(centres[..., ks, :] - centres[..., ls, :], axis=-1)
        r = radii[..., ks] + radii[..., ls]
        return np.sum(np.maximum(r - d, 0.0), axis=-1)

    # ------------------------------------------------------------------ serialisation
    def to_dict(self):
        """A JSON-ready description (joint specs, spheres, pairs, mirror, effectors)."""
        return {
            "joints": [{"name": j.name, "parent": j.parent, "offset": list(j.offset), "dofs": j.dofs,
                        "limits": [list(lim) for lim in j.limits]} for j in self.specs],
            "spheres": [{"limb": s.limb, "start": self.joint_names[s.start], "end": self.joint_names[s.end],
                         "fraction": s.fraction, "radius": s.radius} for s in self.spheres],
            "collision_pairs": [list(p) for p in self.collision_pairs],
            "mirror_pairs": [list(p) for p in self.mirror_pairs],
            "effectors": {k: list(v) for k, v in self.effectors.items()},
        }

    @classmethod
    def from_dict(cls, data, source="skeleton"):
        """Rebuild a skeleton from :meth:`to_dict` output; errors name the missing field."""
        try:
            joints = [JointSpec(j["name"], j["parent"], tuple(float(v) for v in j["offset"]), j.get("dofs", ""),
                                tuple(tuple(float(v) for v in lim) for lim in j.get("limits", [])))
                      for j in data["joints"]]
            index = {j.name: i for i, j in enumerate(joints)}
            spheres = [CollisionSphere(s["limb"], index[s["start"]], index[s["end"]], float(s["fraction"]),
                                       float(s["radius"])) for s in data.get("spheres", [])]
        except KeyError as exc:
            raise InputError(f"missing field {exc.args[0]!r}", source=source) from None
        return cls(joints, spheres, data.get("collision_pairs", ()), data.get("mirror_pairs", ()),
                   data.get("effectors", {}))


def _mirrored(spec, name, parent):
    """The right-side twin of a left-side joint: x offset flipped, y/z limits mirrored."""
    limits = []
    for axis, (lo, hi) in zip(spec.dofs, spec.limits):
        limits.append((lo, hi) if axis == "x" else (-hi, -lo))
    x, y, z = spec.offset
    return JointSpec(name, parent, (-x, y, z), spec.dofs, tuple(limits))


def default_skeleton():
    """The default 20-joint, 30-DOF body (6 global + 24 joint rotations), T-pose, 1.72 m from toe to head top.

    Joint names follow the HumanEva / CMU vocabulary (pelvis, spine, neck, shoulders, elbows,
    wrists, hips, knees, ankles) so BVH, ASF/AMC and HumanEva skeletons map onto it by name.
    Limits are anatomical ranges in degrees for the left side (the right side mirrors them),
    widened where the CMU exercise captures of ../shared/data/mocap6 go further (shoulder
    swing and twist, ankle): 99 % of their retargeted frames fall inside.
    """
    left_arm = [
        JointSpec("lshoulder", "spine", (0.18, 0.0, 0.38), "zyx", ((-135, 100), (-100, 95), (-110, 110))),
        JointSpec("lelbow", "lshoulder", (0.28, 0.0, 0.0), "z", ((-150, 0),)),
        JointSpec("lwrist", "lelbow", (0.25, 0.0, 0.0)),
        JointSpec("lhand", "lwrist", (0.09, 0.0, 0.0)),
    ]
    left_leg = [
        JointSpec("lhip", "pelvis", (0.09, 0.0, -0.06), "xyz", ((-120, 30), (-60, 25), (-45, 45))),
        JointSpec("lknee", "lhip", (0.0, 0.0, -0.42), "x", ((0, 150),)),
        JointSpec("lankle", "lknee", (0.0, 0.0, -0.41), "x", ((-60, 55),)),
        JointSpec("ltoe", "lankle", (0.0, -0.14, -0.05)),
    ]
    rename = {"lshoulder": "rshoulder", "lelbow": "relbow", "lwrist": "rwrist", "lhand": "rhand",
              "lhip": "rhip", "lknee": "rknee", "lankle": "rankle", "ltoe": "rtoe"}

    def right(side):
        return [_mirrored(j, rename[j.name], rename.get(j.parent, j.parent)) for j in side]

    joints = [
        JointSpec("pelvis", None, (0.0, 0.0, 0.0)),
        JointSpec("spine", "pelvis", (0.0, 0.0, 0.10), "xyz", ((-30, 90), (-40, 40), (-60, 60))),
        JointSpec("neck", "spine", (0.0, 0.0, 0.44), "xyz", ((-50, 60), (-45, 45), (-80, 80))),
        JointSpec("head_top", "neck", (0.0, 0.0, 0.24)),
        *left_arm, *right(left_arm), *left_leg, *right(left_leg),
    ]
    index = {j.name: i for i, j in enumerate(joints)}

    def on(limb, start, end, radius, fractions):
        return [CollisionSphere(limb, index[start], index[end], f, radius) for f in fractions]

    spheres = [
        *on("torso", "spine", "neck", 0.14, (0.15, 0.5, 0.85)),
        *on("head", "neck", "head_top", 0.10, (0.5,)),
        *on("pelvis", "pelvis", "spine", 0.15, (0.0,)),
    ]
    for s in "lr":
        spheres += on(f"{s}upperarm", f"{s}shoulder", f"{s}elbow", 0.05, (0.3, 0.75))
        spheres += on(f"{s}forearm", f"{s}elbow", f"{s}wrist", 0.04, (0.25, 0.75))
        spheres += on(f"{s}hand", f"{s}wrist", f"{s}hand", 0.045, (0.5,))
        spheres += on(f"{s}thigh", f"{s}hip", f"{s}knee", 0.075, (0.3, 0.75))
        spheres += on(f"{s}shin", f"{s}knee", f"{s}ankle", 0.055, (0.3, 0.75))
    pairs = []
    for s in "lr":
        for limb in ("forearm", "hand"):
            pairs += [(f"{s}{limb}", "torso"), (f"{s}{limb}", "head"), (f"{s}{limb}", "pelvis")]
        pairs.append((f"{s}upperarm", "head"))
    pairs += [("lforearm", "rforearm"), ("lhand", "rforearm"), ("rhand", "lforearm"),
              ("lupperarm", "rforearm"), ("rupperarm", "lforearm"),
              ("lthigh", "rthigh"), ("lshin", "rshin"), ("lthigh", "rshin"), ("rthigh", "lshin")]
    mirror = [(a, b) for a, b in rename.items()]
    effectors = {
        "head": ["spine", "neck", "head_top"],
        "lhand": ["lshoulder", "lelbow", "lwrist", "lhand"],
        "rhand": ["rshoulder", "relbow", "rwrist", "rhand"],
        "lfoot": ["lhip", "lknee", "lankle", "ltoe"],
        "rfoot": ["rhip", "rknee", "rankle", "rtoe"],
    }
    return Skeleton(joints, spheres, pairs, mirror, effectors)
