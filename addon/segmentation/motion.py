"""One feature path from any motion source to the segmentation features (thesis §5.3.1, eq. 5.1).

Learning a metric (eq. 5.2–5.3) and segmenting with it both call :func:`motion_features`, so a
metric A is always applied in the space it was learned in.  Every source is first brought onto
the body model as pose vectors — a BVH/AMC file retargeted, a baked armature's poses, a
``track.npz`` — and the joints are forward kinematics of those poses, never a source's own joint
positions (those differ from the fitted body by the retarget's fit error, 3–7 cm).  A generic
T×J×3 array is its own space (``body_model="joint positions"``).  The :class:`FeatureSpace`
travels with the metric file, and :meth:`FeatureSpace.require` refuses a metric of another space.
"""

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..body.errors import InputError
from ..body.fileio import load_npz
from ..body.motion_io import read_motion
from ..body.retarget import RetargetedMotion, retarget
from ..body.skeleton import default_skeleton
from .features import FEATURE_FPS, FEATURE_JOINTS, pose_features, resample_indices

BODY_MODEL = "articula body model (forward kinematics of its poses)"
ARRAY_MODEL = "joint positions (given array)"
FEATURE_KINDS = ("pose", "angles")


@dataclass(frozen=True)
class FeatureSpace:
    """What a feature vector means: ``kind`` "pose" (eq. 5.1 on body-centred joints) or
    "angles" (the body model's joint angles), the joints or DOFs, the feature rate, the body model."""

    kind: str = "pose"
    fps: float = FEATURE_FPS
    joints: tuple = FEATURE_JOINTS
    body_model: str = BODY_MODEL

    def to_dict(self):
        return {**asdict(self), "joints": list(self.joints)}

    @classmethod
    def from_dict(cls, data, source="metric"):
        try:
            return cls(str(data["kind"]), float(data["fps"]), tuple(data["joints"]), str(data["body_model"]))
        except (KeyError, TypeError, ValueError):
            raise InputError("the feature space is malformed", source=source, where="feature_space") from None

    def describe(self):
        return f"{self.kind} features of {len(self.joints)} joints at {self.fps:g} Hz on the {self.body_model}"

    def require(self, other, source="metric"):
        """An InputError unless ``other`` (the features at hand) is this space."""
        if self != other:
            raise InputError(f"the metric was learned on {self.describe()}, but these are {other.describe()}; "
                             "learn the metric again from motions of the same kind (learn-segmentation-metric)",
                             source=source, where="feature space")


@dataclass
class BodyMotion:
    """A motion on the body model: pose vectors (T×D) of ``skeleton`` with ``bone_lengths`` at ``fps``."""

    skeleton: object
    poses: np.ndarray
    bone_lengths: np.ndarray
    fps: float
    name: str = ""

    @property
    def joint_positions(self):
        return self.skeleton.joint_positions(self.poses, self.bone_lengths)


@dataclass
class MotionFeatures:
    """Feature rows (T'×D), the source frame of each row, the source's frame count and rate, the space."""

    features: np.ndarray
    frames: np.ndarray
    frame_count: int
    fps: float
    space: FeatureSpace
    name: str = ""

    def to_source_frames(self, labels):
        """Per-feature-row labels (T',) → per-source-frame labels (frame_count,)."""
        rows = np.searchsorted(self.frames, np.arange(self.frame_count), side="right") - 1
        return np.asarray(labels)[np.clip(rows, 0, len(self.frames) - 1)]


def _track_fps(path, fps):
    if fps:
        return float(fps)
    joints_json = Path(path).with_name("joints.json")
    try:
        return float(json.loads(joints_json.read_text())["fps"])
    except (OSError, KeyError, TypeError, ValueError):
        raise InputError("the frame rate is unknown: give fps, or keep joints.json beside track.npz",
                         source=path, where="fps") from None


def read_body_motion(path, skeleton_path=None, fps=None):
    """A :class:`BodyMotion` from a ``.bvh``, an ``.amc`` (with its ASF) or a tracked ``track.npz``."""
    path = Path(path)
    if path.suffix.lower() != ".npz":
        moved = retarget(read_motion(path, skeleton_path=skeleton_path), default_skeleton())
        return body_motion_of(moved, path.stem)
    skeleton = default_skeleton()
    data = load_npz(path)  # sizes checked, never unpickled; a missing or broken file is a named InputError
    try:
        poses, lengths = data["poses"], data["bone_lengths"]
        names = [str(n) for n in data["joint_names"]] if "joint_names" in data else skeleton.joint_names
        frames = int(data["frames"]) if "frames" in data else len(poses)
    except (ValueError, KeyError) as error:
        raise InputError(f"not a track.npz with poses and bone_lengths ({error})", source=path) from None
    if list(names) != list(skeleton.joint_names):
        raise InputError("the track is not on the default body model (its joint names differ)", source=path)
    poses = skeleton.validate_poses(poses[:frames], source=str(path))
    return BodyMotion(skeleton, poses, np.asarray(lengths, dtype=float), _track_fps(path, fps), path.parent.name)


def body_motion_of(moved, name=""):
    """The :class:`BodyMotion` of a :class:`RetargetedMotion` (its subject skeleton and poses)."""
    return BodyMotion(moved.skeleton, moved.poses, moved.bone_lengths, moved.fps, name or Path(moved.source).stem)


def _angle_features(motion, frames, mirror):
    poses = motion.poses[frames]
    if mirror:
        poses = motion.skeleton.mirror_poses(poses)
    return poses[:, 6:]  # the joint angles: the root's position and orientation removed


def motion_features(source, space=None, skeleton_path=None, fps=None, joint_names=None, mirror=False):
    """Features (:class:`MotionFeatures`) of any motion source in ``space`` (default: eq. 5.1 poses at 30 Hz).

    ``source``: a motion file path (``.bvh``, ``.amc`` with ``skeleton_path``, ``track.npz``), a
    :class:`BodyMotion` or :class:`RetargetedMotion`, or a T×J×3 array of joint positions with
    ``joint_names`` and ``fps``.  ``mirror`` gives the left/right mirrored twin (symmetry unbiasing).
    """
    kind = (space or FeatureSpace()).kind
    if kind not in FEATURE_KINDS:
        raise InputError(f"unknown feature kind {kind!r} (expected one of {', '.join(FEATURE_KINDS)})",
                         source="features")
    target_fps = (space or FeatureSpace()).fps
    if isinstance(source, (str, Path)):
        source = read_body_motion(source, skeleton_path, fps)
    elif isinstance(source, RetargetedMotion):
        source = body_motion_of(source)
    if isinstance(source, BodyMotion):
        name, model, source_fps, count = source.name, BODY_MODEL, source.fps, len(source.poses)
        names = source.skeleton.joint_names
    else:
        if joint_names is None or fps is None:
            raise InputError("a joint-position array needs its joint_names and fps", source="features")
        name, model, source_fps, points, names = "", ARRAY_MODEL, float(fps), np.asarray(source), joint_names
        count = len(points)
    if kind == "pose" and model == BODY_MODEL:  # forward kinematics on the feature frames only
        frames = resample_indices(count, source_fps, target_fps)
        points = source.skeleton.joint_positions(source.poses[frames], source.bone_lengths)
        x, _ = pose_features(points, names, target_fps, target_fps, mirror=mirror)
        joints = FEATURE_JOINTS
    elif kind == "pose":
        x, frames = pose_features(points, names, source_fps, target_fps, mirror=mirror)
        joints = FEATURE_JOINTS
    elif model == ARRAY_MODEL:
        raise InputError("joint angles need a motion on the body model (a file, an armature or a track), "
                         "not an array of joint positions", source="features")
    else:
        frames = resample_indices(count, source_fps, target_fps)
        x = _angle_features(source, frames, mirror)
        joints = tuple(source.skeleton.dof_names[6:])
    return MotionFeatures(x, frames, count, source_fps, FeatureSpace(kind, target_fps, joints, model), name)
