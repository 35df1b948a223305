"""Action features: view-invariant body-model variables (§4.3) and silhouette shapes (§4.6.2).

A feature matrix is T×Ξ, one univariate series z^ξ per column (eq. 4.1–4.2), with ``names``
and ``groups``: the width of each input-space point, in column order (1 for an angle or a
scalar, 2 for an image point (x, y), 3 for a joint position) — the forest's relational tests compare whole points (§4.5).
"""

from dataclasses import dataclass

import numpy as np

from ..body.errors import InputError
from ..body.skeleton import matrix_to_rotation_vector, rotation_vector_to_matrix

KINDS = ("angles", "tilt", "height", "positions")


@dataclass(frozen=True)
class FeatureSpec:
    """Which body-model variables to use: ``kinds`` ⊆ KINDS, ``joints`` (names; None = all).

    angles: the joints' DOF angles; tilt: the global rotation without its yaw (rx, ry);
    height: the pelvis height; positions: view-invariant joint positions (3 columns each).
    """

    kinds: tuple = ("angles", "tilt", "height")
    joints: tuple | None = None

    def __post_init__(self):
        unknown = set(self.kinds) - set(KINDS)
        if unknown or not self.kinds:
            raise InputError(f"feature kinds must be a non-empty subset of {KINDS} (got {self.kinds})",
                             source="features")

    def to_dict(self):
        return {"kinds": list(self.kinds), "joints": None if self.joints is None else list(self.joints)}

    @classmethod
    def from_dict(cls, data):
        joints = data.get("joints")
        return cls(tuple(data.get("kinds", cls.kinds)), None if joints is None else tuple(joints))


@dataclass
class Features:
    """T×Ξ values, their column names and input-space point widths (sum = Ξ)."""

    values: np.ndarray
    names: list
    groups: list


def remove_yaw(poses):
    """Poses with the global yaw and the XY translation removed (§4.3: a treadmill view).

    The yaw is the heading of the pelvis' lateral (+X) axis in the ground plane, robust to
    bending forward; the remaining global rotation is R' = Rz(−yaw) · R.
    """
    poses = np.array(poses, dtype=float)
    R = rotation_vector_to_matrix(poses[:, 3:6])
    yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    c, s = np.cos(-yaw), np.sin(-yaw)
    Rz = np.zeros_like(R)
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
    poses[:, 3:6] = matrix_to_rotation_vector(Rz @ R)
    poses[:, 0:2] = 0.0
    return poses


def pose_features(poses, skeleton, spec=FeatureSpec(), bone_lengths=None):
    """View-invariant features (§4.3) of a T×D pose sequence as :class:`Features`."""
    poses = remove_yaw(skeleton.validate_poses(poses, source="pose features"))
    joints = list(skeleton.joint_names[1:]) if spec.joints is None else list(spec.joints)
    unknown = [j for j in joints if j not in skeleton.joint_index]
    if unknown:
        raise InputError(f"unknown joints {unknown}; known: {', '.join(skeleton.joint_names)}",
                         source="features", where="joints")
    columns, names, groups = [], [], []
    if "angles" in spec.kinds:
        for joint in joints:
            for index in (skeleton.joint_dofs(joint) if skeleton.joint_index[joint] else []):
                columns.append(poses[:, index])
                names.append(skeleton.dof_names[index])
                groups.append(1)
    if "tilt" in spec.kinds:
        columns += [poses[:, 3], poses[:, 4]]
        names += ["root_tilt_x", "root_tilt_y"]
        groups += [1, 1]
    if "height" in spec.kinds:
        columns.append(poses[:, 2])
        names.append("root_height")
        groups.append(1)
    if "positions" in spec.kinds:
        positions = skeleton.joint_positions(poses, bone_lengths)
        for joint in joints:
            j = skeleton.joint_index[joint]
            columns += [positions[:, j, 0], positions[:, j, 1], positions[:, j, 2]]
            names += [f"{joint}_x", f"{joint}_y", f"{joint}_z"]
            groups.append(3)
    if not columns:
        raise InputError("the feature selection is empty (no DOFs on the chosen joints)", source="features")
    return Features(np.column_stack(columns), names, groups)


THESIS_SILHOUETTE_NAMES = [f"{q}_{d}" for q in ("top_left", "top_right", "bottom_left", "bottom_right")
                           for d in ("width", "height")] + ["width", "height", "medial_height"]
# Extremity features (an extension beyond §4.6.2), in units of the sequence's median silhouette height,
# upwards and to the image's right of the centroid: the bands below cut the body by height (rows) and
# by sideways offset (columns); the centroid sits near the hips, the head's top about 0.45 above it.
ROW_BANDS = ((0.45, np.inf, "above_head"), (0.25, 0.45, "head"), (0.05, 0.25, "chest"), (-0.15, 0.05, "hips"),
             (-0.35, -0.15, "thighs"), (-np.inf, -0.35, "shins"))
COLUMN_BANDS = ((-np.inf, -0.3, "far_left"), (-0.3, -0.15, "left"), (-0.15, -0.05, "near_left"),
                (-0.05, 0.05, "middle"), (0.05, 0.15, "near_right"), (0.15, 0.3, "right"), (0.3, np.inf, "far_right"))
SHOULDER_HEIGHT = 0.25  # above the centroid, in silhouette heights


def _first_last(any_mask, empty):
    """Index of the first and the last True along the last axis (``empty`` where none)."""
    n = any_mask.shape[-1]
    has = any_mask.any(-1)
    return (np.where(has, any_mask.argmax(-1), empty), np.where(has, n - 1 - any_mask[..., ::-1].argmax(-1), empty))


def _extent(any_mask):
    """Length from first to last True along the last axis (0 where none)."""
    first, last = _first_last(any_mask, -1)
    return np.where(first >= 0, last - first + 1, 0)


def _centroids(masks):
    counts = masks.sum((1, 2))
    rows, cols = np.arange(masks.shape[1]), np.arange(masks.shape[2])
    return np.rint((masks.sum(2) @ rows) / counts).astype(int), np.rint((masks.sum(1) @ cols) / counts).astype(int)


def _height_scale(masks):
    """The rows of each frame's highest and lowest foreground (T each) and the sequence's median
    silhouette height (pixels, at least 1): the unit of the measures beyond §4.6.2."""
    top_row, bottom_row = _first_last(masks.any(2), 0)
    return top_row, bottom_row, max(float(np.median(bottom_row - top_row + 1)), 1.0)


def thesis_silhouette_measures(masks, cy, cx):
    """The 11 shape features of §4.6.2 (pixels): the width and height of the foreground in the four
    quadrants around the centroid, the silhouette's width and height, and the medial height (top to
    bottom foreground along the centroid's column)."""
    T, H, W = masks.shape
    upper = np.arange(H)[None, :] < cy[:, None]
    left = np.arange(W)[None, :] < cx[:, None]
    features = []
    for vertical in (upper, ~upper):
        for horizontal in (left, ~left):
            quadrant = masks & vertical[:, :, None] & horizontal[:, None, :]
            features += [_extent(quadrant.any(1)), _extent(quadrant.any(2))]
    features += [_extent(masks.any(1)), _extent(masks.any(2))]
    features.append(_extent(masks[np.arange(T), :, cx]))
    return np.column_stack(features).astype(float), list(THESIS_SILHOUETTE_NAMES)


def extremity_measures(masks, cy, cx):
    """Where the silhouette reaches (an extension beyond §4.6.2: its measures see a raised hand only as a
    pixel's shift of the centroid).  Offsets from the centroid in units of the sequence's median
    silhouette height, so they carry across subjects and distances:

    * ``top``, ``bottom`` — the highest and lowest foreground above / below the centroid;
    * ``<row band>_left``, ``<row band>_right`` — per height band (:data:`ROW_BANDS`), how far the
      foreground reaches left and right of the centroid (0 where the band is empty): arms out;
    * ``<column band>_top`` — per sideways band (:data:`COLUMN_BANDS`), the height of its highest
      foreground (the bottom's where the band is empty): the profile a raised hand draws;
    * ``above_shoulders`` — the share of the foreground above shoulder height (:data:`SHOULDER_HEIGHT`).
    """
    T, H, W = masks.shape
    top_row, bottom_row, scale = _height_scale(masks)
    up = (cy[:, None] - np.arange(H)[None, :]) / scale  # T×H: each row's height above the centroid
    right = (np.arange(W)[None, :] - cx[:, None]) / scale  # T×W: each column's offset right of it
    top, bottom = (cy - top_row) / scale, (bottom_row - cy) / scale
    columns, names = [top, bottom], ["top", "bottom"]
    for low, high, band in ROW_BANDS:
        inside = masks & ((up >= low) & (up < high))[:, :, None]
        first, last = _first_last(inside.any(1), -1)
        has = first >= 0
        idx = np.arange(T)
        columns += [np.where(has, -right[idx, np.maximum(first, 0)], 0.0),
                    np.where(has, right[idx, np.maximum(last, 0)], 0.0)]
        names += [f"{band}_left", f"{band}_right"]
    for low, high, band in COLUMN_BANDS:
        inside = masks & ((right >= low) & (right < high))[:, None, :]
        first, _ = _first_last(inside.any(2), -1)
        columns.append(np.where(first >= 0, up[np.arange(T), np.maximum(first, 0)], -bottom))
        names.append(f"{band}_top")
    counts = masks.sum((1, 2))
    above = (masks & (up >= SHOULDER_HEIGHT)[:, :, None]).sum((1, 2))
    columns.append(above / counts)
    names.append("above_shoulders")
    return np.column_stack(columns).astype(float), names


REACH_QUADRANTS = (("top_left", 1, -1), ("top_right", 1, 1))  # (name, up, right): the upper quadrants


def reach_points(masks, cy, cx):
    """Where each upper quadrant reaches farthest sideways (an extension beyond §4.6.2): the image point
    ``<quadrant>_reach_x``, ``<quadrant>_reach_y`` of the foreground pixel farthest left (top left) or
    right (top right) of the centroid, the highest of those, as offsets right of and above the centroid
    in units of the sequence's median silhouette height ((0, 0) where the quadrant is empty).

    A raised hand is the farthest point of its side, so the pair follows the hand's loop, and the
    signed area it sweeps (:func:`~addon.recognition.forest.swept_areas`) is the loop's orientation
    as the camera sees it.  The pixel counts of §4.6.2 and the band measures of
    :func:`extremity_measures` split the loop into pieces that no channel pair draws whole.
    Returns the T×4 values, their names and the input-space point widths ``[2, 2]``.
    """
    T, H, W = masks.shape
    scale = _height_scale(masks)[2]
    up = cy[:, None] - np.arange(H)[None, :]  # T×H, pixels
    right = np.arange(W)[None, :] - cx[:, None]  # T×W
    frames = np.arange(T)
    columns, names = [], []
    for quadrant, vertical, sideways in REACH_QUADRANTS:
        inside = masks & (vertical * up > 0)[:, :, None] & (sideways * right >= 0)[:, None, :]
        # farthest sideways first (the first or last column holding foreground), then the highest or
        # lowest row of that column: boolean reductions only, no T×H×W array of scores
        first_column, last_column = _first_last(inside.any(1), 0)
        column = last_column if sideways > 0 else first_column
        first_row, last_row = _first_last(inside[frames, :, column], 0)
        row = first_row if vertical > 0 else last_row
        has = inside.any((1, 2))
        columns += [np.where(has, right[frames, column] / scale, 0.0), np.where(has, up[frames, row] / scale, 0.0)]
        names += [f"{quadrant}_reach_x", f"{quadrant}_reach_y"]
    return np.column_stack(columns), names, [2] * len(REACH_QUADRANTS)


GROUND_PERCENTILE = 90  # the ground line: this percentile of the lowest foreground rows over the sequence


def ground_measures(masks, cy, cx):
    """How far the body is off the ground (an extension beyond §4.6.2, whose measures are all taken about
    the centroid and so cannot see a hop: the whole silhouette moves up together).  In units of the
    sequence's median silhouette height, for a camera that stays still in height:

    * ``clearance`` — the lowest foreground pixel's height above the sequence's ground line, the
      :data:`GROUND_PERCENTILE` percentile of the lowest rows (the frames with a foot down): zero in
      a walk, a flight phase in a run, a step-hop in a skip, the whole jump in a jump;
    * ``rise`` — the centroid's height above its median over the sequence: the pelvis' bounce.

    A subject walking towards or away from the camera drifts both (the ground line moves in the image);
    Weizmann's subjects cross the view sideways, the rendered set's stay in place.
    """
    _, bottom_row, scale = _height_scale(masks)
    ground = np.percentile(bottom_row, GROUND_PERCENTILE)
    clearance = np.maximum(ground - bottom_row, 0.0) / scale
    rise = (np.median(cy) - cy) / scale
    return np.column_stack([clearance, rise]).astype(float), ["clearance", "rise"]


# Named silhouette feature sets, the measures each joins in column order, each set a superset of the one
# before by name (so a model trained on a smaller set selects its channels from a larger one): §4.6.2's
# 11 measures, with the extremities, with the reach points, with the ground measures.
_THESIS = (thesis_silhouette_measures,)
SILHOUETTE_FEATURE_SETS = {"thesis": _THESIS, "extremities": (*_THESIS, extremity_measures),
                           "reach": (*_THESIS, extremity_measures, reach_points),
                           "ground": (*_THESIS, extremity_measures, reach_points, ground_measures)}
DEFAULT_SILHOUETTE_FEATURES = "reach"  # chosen on the development subjects (docs/recognition.md)


def silhouette_features(masks, feature_set=None):
    """Shape features of T×H×W foreground masks as :class:`Features`, on masks aligned on their
    centroid: ``feature_set`` names one of :data:`SILHOUETTE_FEATURE_SETS` (default
    :data:`DEFAULT_SILHOUETTE_FEATURES`) — ``"thesis"``, the 11 measures of §4.6.2 (pixels), or
    ``"extremities"``, those and :func:`extremity_measures`, or ``"reach"``, those and :func:`reach_points`
    (whose (x, y) pairs are 2-wide groups: the forest's area tests read them as one point's loop), or
    ``"ground"``, those and :func:`ground_measures`."""
    feature_set = DEFAULT_SILHOUETTE_FEATURES if feature_set is None else feature_set
    if feature_set not in SILHOUETTE_FEATURE_SETS:
        raise InputError(f"unknown silhouette features {feature_set!r}; known: {', '.join(SILHOUETTE_FEATURE_SETS)}",
                         source="silhouette features")
    masks = np.asarray(masks).astype(bool)
    if masks.ndim != 3:
        raise InputError(f"expected T×H×W masks, got shape {masks.shape}", source="silhouette features")
    counts = masks.sum((1, 2))
    if np.any(counts == 0):
        raise InputError(f"empty masks at frames {np.flatnonzero(counts == 0)[:5].tolist()}",
                         source="silhouette features")
    cy, cx = _centroids(masks)
    values, names, groups = [], [], []
    for measure in SILHOUETTE_FEATURE_SETS[feature_set]:
        columns, more, *widths = measure(masks, cy, cx)  # measures of image points give their widths
        values.append(columns)
        names += more
        groups += widths[0] if widths else [1] * len(more)
    return Features(np.column_stack(values).astype(float), names, groups)


def validate_sequences(sequences, source="sequences"):
    """A list of finite T_i×Ξ float arrays with the same Ξ (a single 2-D array is one sequence)."""
    if isinstance(sequences, np.ndarray) and sequences.ndim == 2:
        sequences = [sequences]
    out = []
    for i, Z in enumerate(sequences):
        Z = np.asarray(Z, dtype=float)
        if Z.ndim == 1:
            Z = Z[:, None]
        if Z.ndim != 2:
            raise InputError(f"sequence {i} must be a T×Ξ array (got shape {Z.shape})", source=source)
        if not np.all(np.isfinite(Z)):
            bad = np.argwhere(~np.isfinite(Z))[0]
            raise InputError(f"sequence {i} holds NaN or infinite values (first at frame {bad[0]}, "
                             f"channel {bad[1]})", source=source)
        out.append(Z)
    if not out:
        raise InputError("no sequences given", source=source)
    widths = {Z.shape[1] for Z in out}
    if len(widths) > 1:
        raise InputError(f"sequences have different channel counts {sorted(widths)}", source=source)
    return out
