"""Learned 2D keypoints as the part detector of the detector-driven presets (issue 23).

Per frame and view a keypoint model gives 2D joints (:data:`JOINTS`, pixels) with confidences;
:func:`fix_swaps` undoes left/right label swaps of single views against the others,
:func:`triangulate` turns them into 3D joints (DLT per joint over the views above a confidence
threshold, the inliers chosen by reprojection error) and :class:`KeypointPartDetector` hands the
end-effector joints to DD-HPF's assignment as :class:`addon.tracking.detection.Detections`.

The 2D source is anything indexable by frame giving ``(pixels C×J×2, confidences C×J)`` in
:data:`JOINTS` order; :class:`MediaPipeKeypoints` runs MediaPipe Pose (the optional extra
``articula[keypoints]``; its ``model_complexity=1`` landmark model ships inside the wheel, the
others would be downloaded at run time and are not used); :func:`simulate_keypoints` makes such
keypoints from known 3D joints, with the failures of a learned detector (:class:`KeypointNoise`),
and :func:`write_simulated_keypoints` writes them as a keypoint file for a synthetic take, so the
fused tracker is tested and benchmarked without MediaPipe.
"""

from dataclasses import dataclass
from itertools import combinations
from pathlib import Path

import numpy as np

from ..body.errors import InputError
from .detection import Detections
from .ik import EFFECTOR_POINTS

JOINTS = ("head", "lshoulder", "rshoulder", "lelbow", "relbow", "lwrist", "rwrist", "lhand", "rhand",
          "lhip", "rhip", "lknee", "rknee", "lankle", "rankle")
JOINT_INDEX = {name: j for j, name in enumerate(JOINTS)}
MIRROR = np.array([JOINT_INDEX.get({"l": "r", "r": "l"}[n[0]] + n[1:], j) if n[0] in "lr" else j
                   for j, n in enumerate(JOINTS)])  # each joint's left/right counterpart (itself for the head)
LIMBS = {"arms": ("shoulder", "elbow", "wrist", "hand"), "legs": ("hip", "knee", "ankle")}  # swapped as a whole
PARTS = {"head": "head", "lhand": "lhand", "rhand": "rhand", "lfoot": "lankle", "rfoot": "rankle"}  # effector: joint
# MediaPipe Pose landmarks averaged into each joint (ears for the head centre; wrist, pinky and index
# knuckles for the hand centre)
MEDIAPIPE_LANDMARKS = {"head": (7, 8), "lshoulder": (11,), "rshoulder": (12,), "lelbow": (13,), "relbow": (14,),
                       "lwrist": (15,), "rwrist": (16,), "lhand": (15, 17, 19), "rhand": (16, 18, 20),
                       "lhip": (23,), "rhip": (24,), "lknee": (25,), "rknee": (26,), "lankle": (27,),
                       "rankle": (28,)}
MIN_CONFIDENCE = 0.5  # a view counts for a joint above this confidence
MAX_ERROR = 12.0  # pixels: a view whose reprojection error exceeds this is an outlier for the joint
SWAP_RATIO = 0.5  # a limb's labels swap in a view when the swapped labels reproject at most this share of the error
INSTALL = 'pip install "articula[keypoints]"  (mediapipe==0.10.14)'


def keypoint_map(skeleton):
    """Where each :data:`JOINTS` entry lies on a skeleton: ``(a, b, f)`` (K each), keypoint k at
    ``joint a_k · (1 − f_k) + joint b_k · f_k`` — the head and hand centres the effector points of
    :data:`addon.tracking.ik.EFFECTOR_POINTS`, the others the joints themselves (a = b, f = 0)."""
    index = skeleton.joint_index
    a = np.array([index[EFFECTOR_POINTS[n][0]] if n in EFFECTOR_POINTS else index[n] for n in JOINTS])
    b = np.array([index[EFFECTOR_POINTS[n][1]] if n in EFFECTOR_POINTS else index[n] for n in JOINTS])
    f = np.array([EFFECTOR_POINTS[n][2] if n in EFFECTOR_POINTS else 0.0 for n in JOINTS])[:, None]
    return a, b, f


def skeleton_keypoints(skeleton, joint_positions, mapping=None):
    """The :data:`JOINTS` (…×K×3) of a skeleton's posed joints (…×J×3); ``mapping``: the skeleton's
    :func:`keypoint_map`, when the caller keeps it."""
    joint_positions = np.asarray(joint_positions, float)
    a, b, f = keypoint_map(skeleton) if mapping is None else mapping
    return joint_positions[..., a, :] * (1 - f) + joint_positions[..., b, :] * f


def keypoint_anchors(skeleton):
    """Per :data:`JOINTS` entry, the skeleton joint whose subtree moves it (K,): the child of an
    effector point's segment, else the joint itself (a layer's keypoints are those of its subtree)."""
    return keypoint_map(skeleton)[1]


def _checked(pixels, confidences, rig, source):
    pixels, confidences = np.asarray(pixels, float), np.asarray(confidences, float)
    if pixels.ndim != 3 or pixels.shape[2] != 2 or pixels.shape[0] != len(rig):
        raise InputError(f"expected keypoints of shape ({len(rig)}, J, 2), got {pixels.shape}", source=source)
    if confidences.shape != pixels.shape[:2]:
        raise InputError(f"expected confidences of shape {pixels.shape[:2]}, got {confidences.shape}", source=source)
    usable = np.isfinite(pixels).all(axis=2) & np.isfinite(confidences)
    return np.where(usable[..., None], pixels, 0.0), np.where(usable, confidences, 0.0)


def _dlt(rays, projections, weights):
    """3D points (J×3) from normalised image points (C×J×2) of cameras [R|t] (C×3×4), each view's
    two DLT rows scaled by its weight (C×J, 0 leaves the view out); NaN where fewer than two views count."""
    rows = rays[..., None] * projections[:, None, None, 2] - projections[:, None, :2]  # C×J×2×4
    A = np.transpose(rows * weights[..., None, None], (1, 0, 2, 3)).reshape(rays.shape[1], -1, 4)
    h = np.linalg.svd(A)[2][:, -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        points = h[:, :3] / h[:, 3:]
    return np.where((np.sum(weights > 0, axis=0) >= 2)[:, None], points, np.nan)


def _errors(points, pixels, rig):
    """Reprojection errors (C×J pixels) of 3D points (J×3) against observed pixels (C×J×2); inf behind a camera."""
    out = np.full(pixels.shape[:2], np.inf)
    for c, camera in enumerate(rig):
        projected, depth = camera.project_with_depth(points)
        e = np.linalg.norm(projected - pixels[c], axis=1)
        out[c] = np.where((depth > 0) & np.isfinite(e), e, np.inf)
    return out


def triangulate(pixels, confidences, rig, min_confidence=MIN_CONFIDENCE, max_error=MAX_ERROR,
                source="keypoints"):
    """Robust multi-view triangulation of 2D joints (C×J×2 pixels, confidences C×J) seen by ``rig``.

    Per joint, every pair of views above ``min_confidence`` is triangulated (DLT) and the pair whose
    point has the most views within ``max_error`` pixels (then the least error) wins; its inliers are
    triangulated again, weighted by confidence, and views still beyond ``max_error`` are dropped.
    Returns the points (J×3, NaN where fewer than two views agree), the inlier mask (C×J) and
    the reprojection errors (C×J)."""
    pixels, confidences = _checked(pixels, confidences, rig, source)
    if len(rig) < 2:
        raise InputError(f"triangulation needs two cameras or more, got {len(rig)}", source=source)
    rays = np.stack([(camera.undistort_pixels(p) - camera.K[:2, 2]) / np.diag(camera.K)[:2]
                     for camera, p in zip(rig, pixels)])
    projections = np.stack([np.hstack([camera.R, camera.t[:, None]]) for camera in rig])
    confident = confidences > min_confidence
    best_score = np.full(pixels.shape[1], -np.inf)
    inliers = np.zeros_like(confident)
    for a, b in combinations(range(len(rig)), 2):
        weights = np.zeros_like(confidences)
        weights[[a, b]] = confident[[a, b]]
        errors = _errors(_dlt(rays, projections, weights), pixels, rig)
        agree = confident & (errors <= max_error)
        score = np.sum(agree, axis=0) - np.sum(np.where(agree, errors, 0.0), axis=0) / (max_error * len(rig) + 1)
        score = np.where(agree[a] & agree[b], score, -np.inf)
        better = score > best_score
        best_score = np.where(better, score, best_score)
        inliers[:, better] = agree[:, better]
    points = _dlt(rays, projections, inliers * confidences)
    errors = _errors(points, pixels, rig)
    inliers &= errors <= max_error
    points = np.where((inliers.sum(axis=0) >= 2)[:, None], points, np.nan)
    return points, inliers, errors


def fix_swaps(pixels, confidences, rig, min_confidence=MIN_CONFIDENCE, max_error=MAX_ERROR, source="keypoints"):
    """Undo left/right label swaps: each view's limbs (:data:`LIMBS`) are checked against the joints
    triangulated from the other views and swapped back when the mirrored labels reproject at most
    :data:`SWAP_RATIO` of the error.  Returns the pixels and confidences with the swaps undone and
    the swaps made as (camera name, limb) pairs."""
    pixels, confidences = _checked(pixels, confidences, rig, source)
    pixels, confidences, swaps = pixels.copy(), confidences.copy(), []
    if len(rig) < 3 or pixels.shape[1] != len(JOINTS):
        return pixels, confidences, swaps
    confident = confidences > min_confidence
    for c, camera in enumerate(rig):
        others = confidences.copy()
        others[c] = 0.0
        points = triangulate(pixels, others, rig, min_confidence, max_error, source)[0]
        projected = camera.project(np.nan_to_num(points))
        same = np.linalg.norm(projected - pixels[c], axis=1)
        mirrored = np.linalg.norm(projected[MIRROR] - pixels[c], axis=1)
        triangulated = np.isfinite(points).all(axis=1)
        known = confident[c] & confident[c, MIRROR] & triangulated & triangulated[MIRROR]
        cap = 4 * max_error
        for limb, segments in LIMBS.items():
            joints = np.array([JOINT_INDEX[side + s] for s in segments for side in "lr"])
            joints = joints[known[joints]]
            if not len(joints):
                continue
            kept, swapped = np.minimum(same[joints], cap).sum(), np.minimum(mirrored[joints], cap).sum()
            if kept > max_error * len(joints) and swapped <= SWAP_RATIO * kept:
                pixels[c, joints], confidences[c, joints] = pixels[c, MIRROR[joints]], confidences[c, MIRROR[joints]]
                swaps.append((camera.name, limb))
    return pixels, confidences, swaps


def joints_from_landmarks(landmarks, width, height):
    """:data:`JOINTS` pixels (J×2) and confidences (J) of one image's MediaPipe Pose landmarks
    (33×4: x, y normalised to the image, z, visibility); a joint of several landmarks is their mean
    with their least visibility."""
    landmarks = np.asarray(landmarks, float)
    if landmarks.shape != (33, 4):
        raise InputError(f"expected 33 landmarks of (x, y, z, visibility), got shape {landmarks.shape}",
                         source="MediaPipe Pose")
    scale = np.array([width, height], float)
    pixels = np.stack([landmarks[list(MEDIAPIPE_LANDMARKS[n]), :2].mean(axis=0) for n in JOINTS]) * scale - 0.5
    confidences = np.array([landmarks[list(MEDIAPIPE_LANDMARKS[n]), 3].min() for n in JOINTS])
    return pixels, np.clip(confidences, 0.0, 1.0)


def _pose_class():
    """MediaPipe's Pose solution, or an InputError naming the install line."""
    try:
        from mediapipe.python.solutions.pose import Pose
    except ImportError as error:
        raise InputError(f"the keypoint detector needs MediaPipe ({error}): {INSTALL}", source="keypoints") from None
    return Pose


class MediaPipeKeypoints:
    """2D joints of RGB footage by MediaPipe Pose: ``self[t]`` is ``(pixels C×J×2, confidences C×J)``
    of frame t of ``images`` (indexable by frame, each item the C RGB views, H×W×3 uint8); a view
    where no person is found has confidence 0."""

    def __init__(self, images):
        self.images, self._pose_type, self._pose = images, _pose_class(), None

    def __len__(self):
        return len(self.images)

    def __getitem__(self, t):
        if self._pose is None:
            self._pose = self._pose_type(static_image_mode=True, model_complexity=1)  # the model inside the wheel
        pixels, confidences = [], []
        for image in self.images[t]:
            image = np.ascontiguousarray(image, dtype=np.uint8)
            found = self._pose.process(image).pose_landmarks
            if found is None:
                pixels.append(np.zeros((len(JOINTS), 2)))
                confidences.append(np.zeros(len(JOINTS)))
                continue
            landmarks = [(p.x, p.y, p.z, p.visibility) for p in found.landmark]
            p, c = joints_from_landmarks(landmarks, image.shape[1], image.shape[0])
            pixels.append(p)
            confidences.append(c)
        return np.stack(pixels), np.stack(confidences)


class KeypointPartDetector:
    """The detector of the detector-driven presets from 2D keypoints: ``images[t]`` gives frame t's
    ``(pixels C×J×2, confidences C×J)`` in :data:`JOINTS` order (e.g. :class:`MediaPipeKeypoints`);
    :meth:`detect` returns the triangulated end-effector joints as candidates, their inlier view
    counts as sizes."""

    parts = tuple(PARTS)

    def __init__(self, rig, images, min_confidence=MIN_CONFIDENCE, max_error=MAX_ERROR):
        self.rig, self.images, self.min_confidence, self.max_error = rig, images, min_confidence, max_error

    @property
    def settings(self):
        """What makes two detectors give different candidates (for checkpoint fingerprints)."""
        return (type(self).__name__, type(self.images).__name__, self.parts, self.min_confidence, self.max_error)

    def joints(self, t):
        """Frame t's 3D joints (J×3, NaN where unknown), inlier mask (C×J) and the swaps undone."""
        pixels, confidences = self.images[t]
        source = f"keypoints of frame {t}"
        pixels, confidences, swaps = fix_swaps(pixels, confidences, self.rig, self.min_confidence, self.max_error,
                                               source)
        points, inliers, _ = triangulate(pixels, confidences, self.rig, self.min_confidence, self.max_error, source)
        return points, inliers, swaps

    def detect(self, t, silhouettes, joint_positions, skeleton, bone_lengths):
        """:class:`Detections` of frame t (the silhouettes and previous pose are not needed)."""
        points, inliers, swaps = self.joints(t)
        index = np.array([JOINT_INDEX[j] for j in PARTS.values()])
        found = np.isfinite(points[index]).all(axis=1)
        rejected = {"too few agreeing views": int(np.sum(~found)), "limbs with left/right swapped": len(swaps)}
        return Detections(points[index][found], inliers[:, index][:, found].sum(axis=0), rejected)


def keypoint_part_detector(rig, footage=None, sources=None):
    """MediaPipe keypoints of the rig's RGB footage as the detector of the detector-driven presets:
    ``sources`` (one folder, video or image list per camera) or, from a ``footage`` folder, per camera
    ``<footage>/<camera>`` or a video ``<footage>/<camera>.*``."""
    from .detection import FootageFrames
    from .observations import camera_footage

    _pose_class()
    if sources is None:
        sources = [camera_footage(footage, name) for name in rig.names]
    return KeypointPartDetector(rig, MediaPipeKeypoints(FootageFrames(sources, rig)))


@dataclass(frozen=True)
class KeypointNoise:
    """How simulated keypoints fail, as a learned 2D detector does (MediaPipe Pose measured on the
    model-mismatch clips of issue 23: left/right swaps in 0–9 % of frames per view, outliers where a
    view's detection fails).

    ``pixel_noise``: σ per axis as a share of the image diagonal; ``joint_bias``: σ (metres) of a
    fixed 3D offset per joint (the detector's joint is not the body model's); ``swap_rate``: each
    view's share of frames with left and right labels swapped is drawn from [0, swap_rate];
    ``view_miss``: a view finds no one in a frame (every confidence 0); ``joint_miss``: one joint
    is not found (confidence 0); ``outlier_rate``: a joint lands 5–25 % of the diagonal away at a
    normal confidence; ``confidence``: the range confident joints are drawn from; ``low_share``
    of the joints get a low confidence (0.1–0.5) and twice the pixel noise."""

    pixel_noise: float = 0.006
    joint_bias: float = 0.015
    swap_rate: float = 0.09
    view_miss: float = 0.03
    joint_miss: float = 0.03
    outlier_rate: float = 0.02
    confidence: tuple = (0.6, 1.0)
    low_share: float = 0.05


@dataclass
class SimulatedKeypoints:
    """Simulated keypoints (pixels T×C×K×2, confidences T×C×K) and what was done to them: the
    swapped views (T×C), the missed joints (T×C×K, a whole missed view included) and outliers (T×C×K)."""

    pixels: np.ndarray
    confidences: np.ndarray
    swapped: np.ndarray
    missed: np.ndarray
    outliers: np.ndarray
    swap_rates: np.ndarray


def simulate_keypoints(points, rig, noise=KeypointNoise(), seed=0):
    """2D keypoints of 3D :data:`JOINTS` (T×K×3, metres) seen through ``rig``, failing as
    :class:`KeypointNoise` says; a :class:`SimulatedKeypoints`.  Deterministic given ``seed``."""
    points = np.asarray(points, float)
    if points.ndim != 3 or points.shape[1:] != (len(JOINTS), 3):
        raise InputError(f"expected T×{len(JOINTS)}×3 joints, got shape {points.shape}", source="simulated keypoints")
    rng = np.random.default_rng(seed)
    T, C, K = len(points), len(rig), len(JOINTS)
    diagonal = np.array([np.hypot(c.width, c.height) for c in rig])[None, :, None, None]
    pixels = np.moveaxis(rig.project(points + rng.normal(0.0, noise.joint_bias, (1, K, 3))), 0, 1)  # T×C×K×2
    low = rng.random((T, C, K)) < noise.low_share
    sigma = noise.pixel_noise * diagonal * np.where(low, 2.0, 1.0)[..., None]
    pixels = pixels + rng.normal(0.0, 1.0, pixels.shape) * sigma
    confidences = np.where(low, rng.uniform(0.1, 0.5, (T, C, K)), rng.uniform(*noise.confidence, (T, C, K)))
    outliers = rng.random((T, C, K)) < noise.outlier_rate
    angle = rng.uniform(0, 2 * np.pi, (T, C, K))
    jump = rng.uniform(0.05, 0.25, (T, C, K))[..., None] * diagonal
    pixels = np.where(outliers[..., None], pixels + jump * np.stack([np.cos(angle), np.sin(angle)], -1), pixels)
    rates = rng.uniform(0.0, noise.swap_rate, C)
    swapped = rng.random((T, C)) < rates
    pixels = np.where(swapped[..., None, None], pixels[:, :, MIRROR], pixels)
    confidences = np.where(swapped[..., None], confidences[:, :, MIRROR], confidences)
    outliers = np.where(swapped[..., None], outliers[:, :, MIRROR], outliers)
    missed = (rng.random((T, C, K)) < noise.joint_miss) | (rng.random((T, C)) < noise.view_miss)[..., None]
    _, depth = zip(*(camera.project_with_depth(points) for camera in rig))
    sizes = np.array([[c.width, c.height] for c in rig])[None, :, None]
    outside = np.any((pixels < 0) | (pixels >= sizes), axis=-1) | (np.stack(depth, axis=1) <= 0)
    missed |= outside
    confidences = np.where(missed, 0.0, confidences)
    return SimulatedKeypoints(pixels, confidences, swapped, missed, outliers & ~missed, rates)


def write_simulated_keypoints(take, path, noise=KeypointNoise(), seed=0):
    """Simulated keypoints of a synthetic take folder's ground truth (its true cameras) written as a
    keypoint file (:func:`addon.tracking.keypoint_io.save_keypoints`); returns the
    :class:`SimulatedKeypoints`."""
    from ..body.calibration_io import read_calibration
    from ..body.skeleton import default_skeleton
    from .keypoint_io import save_keypoints
    from .synth import read_ground_truth, read_take_rig

    take = Path(take)
    truth = read_ground_truth(take)
    exact = take / "calibration_true.yml"
    rig = read_calibration(exact) if exact.exists() else read_take_rig(take)
    skeleton = default_skeleton()
    if list(truth.joint_names) != list(skeleton.joint_names):
        raise InputError("the take's joints are not the default skeleton's", source=take / "ground_truth.npz")
    simulated = simulate_keypoints(skeleton_keypoints(skeleton, truth.joint_positions), rig, noise, seed)
    detector = f"simulated {noise} seed {seed}"
    save_keypoints(path, simulated.pixels, simulated.confidences, rig.names, [[c.width, c.height] for c in rig],
                   detector=detector)
    return simulated
