"""Pose-based features for temporal clustering (thesis §5.3.1, eq. 5.1).

14 joints in a body-centred frame (pelvis at the origin, heading turned so that the hip line
points along +X and the subject faces −Y), resampled to 30 Hz, then
``x = {q_1..q_14, q̇_1..q̇_14, q̈_1..q̈_14}`` with derivatives by time differences (per frame
at the feature rate).  Only the heading (rotation about the vertical) is removed: the tilt of
the body with respect to gravity is what tells a toe touch from standing.
"""

import numpy as np

from ..body.errors import InputError

FEATURE_JOINTS = ("head_top", "neck", "lshoulder", "lelbow", "lwrist", "rshoulder", "relbow", "rwrist",
                  "lhip", "lknee", "lankle", "rhip", "rknee", "rankle")
FEATURE_FPS = 30.0


def resample_indices(frame_count, fps, target_fps=FEATURE_FPS):
    """Source frame indices of a resampling from ``fps`` to ``target_fps`` (nearest frame)."""
    if fps <= 0 or target_fps <= 0:
        raise InputError(f"frame rates must be positive (got {fps} → {target_fps})", source="features")
    count = int(np.floor((frame_count - 1) * target_fps / fps)) + 1
    return np.minimum(np.round(np.arange(count) * fps / target_fps).astype(int), frame_count - 1)


def body_centred(joint_positions, joint_names):
    """The 14 feature joints (T×14×3) with translation and heading removed."""
    points = np.asarray(joint_positions, dtype=float)
    names = list(joint_names)
    missing = [n for n in FEATURE_JOINTS + ("pelvis",) if n not in names]
    if points.ndim != 3 or points.shape[2] != 3 or points.shape[1] != len(names):
        raise InputError(f"joint positions must be T×{len(names)}×3 (got shape {points.shape})", source="features")
    if missing:
        raise InputError(f"joints {missing} are missing", source="features", where="joint names")
    if not np.all(np.isfinite(points)):
        raise InputError("joint positions contain NaN or infinite values", source="features")
    hips = points[:, names.index("lhip")] - points[:, names.index("rhip")]
    heading = np.arctan2(hips[:, 1], hips[:, 0])
    c, s = np.cos(-heading), np.sin(-heading)
    rotation = np.zeros((len(points), 3, 3))
    rotation[:, 0, 0], rotation[:, 0, 1], rotation[:, 1, 0], rotation[:, 1, 1] = c, -s, s, c
    rotation[:, 2, 2] = 1.0
    centred = points - points[:, names.index("pelvis")][:, None]
    selected = centred[:, [names.index(n) for n in FEATURE_JOINTS]]
    return np.einsum("tij,tkj->tki", rotation, selected)


def mirror_body_centred(points):
    """Left/right mirror of body-centred feature joints (x → −x, left ⇄ right): symmetry unbiasing."""
    swap = [FEATURE_JOINTS.index(n[0].translate(str.maketrans("lr", "rl")) + n[1:])
            if n[0] in "lr" else i for i, n in enumerate(FEATURE_JOINTS)]
    mirrored = np.asarray(points, dtype=float)[:, swap].copy()
    mirrored[..., 0] *= -1.0
    return mirrored


def derivative_features(values):
    """Eq. 5.1 for a generic T×D signal: [values, first and second time differences] (T×3D)."""
    values = np.asarray(values, dtype=float)
    if values.ndim != 2 or len(values) < 3:
        raise InputError(f"a feature sequence needs at least 3 frames of T×D values (got shape {values.shape})",
                         source="features")
    velocity = np.gradient(values, axis=0)
    acceleration = np.gradient(velocity, axis=0)
    return np.hstack([values, velocity, acceleration])


def pose_features(joint_positions, joint_names, fps, target_fps=FEATURE_FPS, mirror=False):
    """Eq. 5.1 features (T'×126) of T×J×3 joint positions at ``fps``, resampled to ``target_fps``.

    Returns ``(features, source_frames)``: the source frame index of every feature row.
    """
    frames = resample_indices(len(joint_positions), fps, target_fps)
    points = body_centred(np.asarray(joint_positions)[frames], joint_names)
    if mirror:
        points = mirror_body_centred(points)
    return derivative_features(points.reshape(len(points), -1)), frames


def check_not_constant(features, source="features"):
    """A clear error when every frame is the same (nothing to cluster)."""
    if np.ptp(features, axis=0).max() <= 1e-12:
        raise InputError("all frames are identical: there is no motion to segment", source=source)
