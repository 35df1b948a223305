"""First poses from files: a pose vector or pose array file, or one frame of a motion file.

Both rules are shared by every command and operator that starts a run from a given pose; a frame
outside the file raises :class:`InputError` naming the file.
"""

import json
from pathlib import Path

import numpy as np

from .errors import InputError, reading
from .fileio import load_npz


def read_pose_file(path, frame=0):
    """Pose ``frame`` (D,) of a ``.npy``/``.json`` pose vector or array, or of an ``.npz`` with ``poses``."""
    path = Path(path)
    if path.suffix == ".npz":
        arrays = load_npz(path)
        if "poses" not in arrays:
            raise InputError("no 'poses' array", source=path, where="poses")
        poses = arrays["poses"]
    else:
        with reading(path):
            poses = np.array(json.loads(path.read_text(encoding="utf-8")), dtype=float) if path.suffix == ".json" \
                else np.load(path, allow_pickle=False)
    with reading(path):
        poses = np.atleast_2d(np.asarray(poses, dtype=float))
    if poses.ndim != 2 or not np.all(np.isfinite(poses)):
        raise InputError("expected a finite pose vector or a 2-D array of poses", source=path, where="poses")
    if not 0 <= frame < len(poses):
        raise InputError(f"frame {frame} outside its {len(poses)} poses", source=path)
    return poses[frame]


def motion_pose(path, skeleton, frame=0, skeleton_path=None):
    """Pose ``frame`` (D,) of a ``.bvh``/``.amc`` motion retargeted onto ``skeleton``; an AMC's ASF is
    ``skeleton_path`` or the one beside it (:func:`addon.body.motion_io.find_asf`)."""
    return motion_body(path, skeleton, frame, skeleton_path)[0]


def motion_body(path, skeleton, frame=0, skeleton_path=None):
    """``(pose (D,), subject skeleton, bone lengths (J,))`` of frame ``frame`` of a motion retargeted onto
    ``skeleton``: the pose with the source's anthropometry (:func:`addon.body.retarget.retarget`),
    within the joint limits: a source rig whose joint centres differ (a character's lumbar joint
    behind its hip centre) can need angles beyond them to reach the same joint positions, and the
    tracker starts only from a pose within them — such a pose is refitted to the source's joints
    within the limits (:func:`pose_within_limits`)."""
    from .motion_io import find_asf, read_motion
    from .retarget import retarget

    if skeleton_path is None and Path(path).suffix.lower() == ".amc":
        skeleton_path = find_asf(path)
    motion = retarget(read_motion(path, skeleton_path=skeleton_path), skeleton)
    if not 0 <= frame < len(motion.poses):
        raise InputError(f"frame {frame} outside the motion's {len(motion.poses)} frames", source=path)
    pose = pose_within_limits(motion.skeleton, motion.poses[frame], motion.bone_lengths,
                              motion.joint_positions[frame])
    return pose, motion.skeleton, motion.bone_lengths


def pose_within_limits(skeleton, pose, bone_lengths, targets, step=1e-4):
    """``pose`` (D,) when it lies within ``skeleton``'s joint limits; else the pose within them whose
    joints best match ``targets`` (J×3, metres): bounded least squares from the clamped pose over the
    DOFs free to move (a locked DOF, lower = upper, stays at its value), the Jacobian by finite
    differences of one batch of poses."""
    from scipy.optimize import least_squares

    if skeleton.within_limits(pose, tol=0.0)[0]:
        return pose
    lower, upper = skeleton.lower, skeleton.upper
    free = upper > lower
    base = skeleton.clip_to_limits(pose[None])[0]
    if not free.any():
        return base

    def full(x):
        out = np.broadcast_to(base, (len(x), len(base))).copy()
        out[:, free] = x
        return out

    def joints(x):
        return skeleton.joint_positions(full(x), bone_lengths)

    def residuals(x):
        return (joints(x[None])[0] - targets).ravel()

    low, high = lower[free], upper[free]

    def jacobian(x):
        offsets = np.where(x + step <= high, step, -step)
        return ((joints(x + np.diag(offsets)) - joints(x[None])).reshape(len(x), -1) / offsets[:, None]).T

    start = np.clip(base[free], low + 1e-9, high - 1e-9)
    fit = least_squares(residuals, start, jac=jacobian, bounds=(low, high), max_nfev=200)
    return skeleton.clip_to_limits(full(fit.x[None]))[0]
