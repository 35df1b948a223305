"""First poses from files: a pose vector or pose array file, or one frame of a motion file.

Both rules are shared by every command and operator that starts a run from a given pose; a frame
outside the file raises :class:`InputError` naming the file.
"""

import json
from pathlib import Path

import numpy as np

from .errors import InputError


def read_pose_file(path, frame=0):
    """Pose ``frame`` (D,) of a ``.npy``/``.json`` pose vector or array, or of an ``.npz`` with ``poses``."""
    path = Path(path)
    try:
        if path.suffix == ".json":
            poses = np.array(json.loads(path.read_text()), dtype=float)
        else:
            poses = np.load(path)["poses"] if path.suffix == ".npz" else np.load(path)
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"cannot read a pose vector or 'poses' array: {exc}", source=path) from None
    poses = np.atleast_2d(poses)
    if not 0 <= frame < len(poses):
        raise InputError(f"frame {frame} outside its {len(poses)} poses", source=path)
    return poses[frame]


def motion_pose(path, skeleton, frame=0, skeleton_path=None):
    """Pose ``frame`` (D,) of a ``.bvh``/``.amc`` motion retargeted onto ``skeleton``; an AMC's ASF is
    ``skeleton_path`` or the one beside it (:func:`addon.body.motion_io.find_asf`)."""
    from .motion_io import find_asf, read_motion
    from .retarget import retarget

    if skeleton_path is None and Path(path).suffix.lower() == ".amc":
        skeleton_path = find_asf(path)
    poses = retarget(read_motion(path, skeleton_path=skeleton_path), skeleton).poses
    if not 0 <= frame < len(poses):
        raise InputError(f"frame {frame} outside the motion's {len(poses)} frames", source=path)
    return poses[frame]
