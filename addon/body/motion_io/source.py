"""The source-skeleton motion every reader produces, and the rotation helpers they share.

World axes are Z-up, right-handed, lengths in metres.  Each joint carries a frame whose
rest world orientation is ``rest_rotations[j]``; forward kinematics composes
``local_rotations`` down the tree, and a joint's children hang from it at
``local_translations`` (expressed in the parent's rest-world axes, so a translation
equals the rest offset unless the file animates it).
"""

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""Maps Y-up file coordinates (x, y, z) to Z-up world coordinates (x, -z, y)."""

METRES_PER_UNIT = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254}


@dataclass
class SourceMotion:
    """A motion on the file's own skeleton, in metres and Z-up world axes.

    ``joint_names`` are in topological order (a parent before its children); end sites are
    joints named ``"<parent>_end"``.  ``offsets`` (J,3) are rest offsets from the parent
    (the root's row is its rest position); ``local_translations`` (T,J,3) are the per-frame
    offsets (the root's row is its world position).
    """

    joint_names: list
    parents: np.ndarray
    offsets: np.ndarray
    rest_rotations: np.ndarray
    local_rotations: np.ndarray
    local_translations: np.ndarray
    fps: float
    source: str

    @property
    def frame_count(self):
        return len(self.local_rotations)

    @property
    def root_positions(self):
        """(T,3) world position of the root joint."""
        return self.local_translations[:, 0]

    def joint_index(self, name):
        return self.joint_names.index(name)

    def rest_positions(self):
        """(J,3) world joint positions of the rest skeleton."""
        positions = np.zeros((len(self.joint_names), 3))
        for joint, parent in enumerate(self.parents):
            positions[joint] = self.offsets[joint] + (positions[parent] if parent >= 0 else 0.0)
        return positions

    def world_transforms(self):
        """(T,J,3,3) world rotations of the joint frames and (T,J,3) world joint positions."""
        frames, joints = self.local_rotations.shape[:2]
        rotations = np.empty((frames, joints, 3, 3))
        from_rest = np.empty((frames, joints, 3, 3))
        positions = np.empty((frames, joints, 3))
        for joint, parent in enumerate(self.parents):
            if parent < 0:
                rotations[:, joint] = self.local_rotations[:, joint]
                positions[:, joint] = self.local_translations[:, joint]
            else:
                rotations[:, joint] = rotations[:, parent] @ self.local_rotations[:, joint]
                translation = self.local_translations[:, joint, :, None]
                positions[:, joint] = positions[:, parent] + (from_rest[:, parent] @ translation)[..., 0]
            from_rest[:, joint] = rotations[:, joint] @ self.rest_rotations[joint].T
        return rotations, positions

    def rotations_from_rest(self):
        """(T,J,3,3) world rotation taking each joint's rest pose to its posed one.

        A bone's posed world direction is this rotation applied to its rest direction.
        """
        rotations, _ = self.world_transforms()
        return rotations @ np.swapaxes(self.rest_rotations, -1, -2)

    def world_positions(self):
        """(T,J,3) world joint positions in metres."""
        return self.world_transforms()[1]


def axis_rotations(axis, angles):
    """(N,3,3) rotations by ``angles`` (radians) about the x, y or z axis (0, 1, 2)."""
    angles = np.asarray(angles, dtype=float)
    cos, sin = np.cos(angles), np.sin(angles)
    first, second = [(1, 2), (2, 0), (0, 1)][axis]
    matrices = np.zeros(angles.shape + (3, 3))
    matrices[..., axis, axis] = 1.0
    matrices[..., first, first] = cos
    matrices[..., second, second] = cos
    matrices[..., first, second] = -sin
    matrices[..., second, first] = sin
    return matrices


def intrinsic_euler(axes, angles):
    """(N,3,3) rotation ``R(axes[0]) @ R(axes[1]) @ ...`` for angles (N,len(axes)) in radians.

    This is BVH's convention: rotations about the moving axes, in the listed order.  The same
    product read right to left is the fixed-axes rotation ASF uses (``reversed`` order).
    """
    angles = np.asarray(angles, dtype=float)
    if not len(axes):
        return np.broadcast_to(np.eye(3), angles.shape[:-1] + (3, 3)).copy()
    result = axis_rotations(axes[0], angles[..., 0])
    for column, axis in enumerate(axes[1:], 1):
        result = result @ axis_rotations(axis, angles[..., column])
    return result


def fixed_axes_euler(axes, angles):
    """(N,3,3) rotation about the fixed axes in the listed order: ``... @ R(axes[1]) @ R(axes[0])``."""
    angles = np.asarray(angles, dtype=float)
    return intrinsic_euler(list(reversed(axes)), angles[..., ::-1])


def world_axes(file_axes, to_world):
    """World axis indices and signs that the signed permutation ``to_world`` maps ``file_axes`` onto.

    A rotation by θ about file axis ``a`` is, in world axes, a rotation by ``sign * θ`` about
    the returned axis, which spares conjugating every frame's matrices.
    """
    columns = to_world[:, list(file_axes)]
    axes = np.argmax(np.abs(columns), axis=0)
    return axes.tolist(), columns[axes, np.arange(len(axes))]


def forward_fill(values):
    """Replace NaN entries of a (T,D) array by the last value above them (0 before any)."""
    missing = np.isnan(values)
    if not missing.any():
        return values
    rows = np.where(missing, 0, np.arange(len(values))[:, None])
    np.maximum.accumulate(rows, axis=0, out=rows)
    filled = values[rows, np.arange(values.shape[1])]
    return np.nan_to_num(filled, nan=0.0)


def read_lines(path):
    """The file's lines (any line ending), or an InputError naming the file."""
    try:
        return path.read_text(encoding="utf-8-sig", errors="replace").splitlines()
    except FileNotFoundError:
        raise InputError("file not found", source=path) from None
    except OSError as error:
        raise InputError(f"cannot read the file ({error.strerror or error})", source=path) from None
