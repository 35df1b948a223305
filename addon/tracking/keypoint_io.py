"""Keypoint files: 2D joints per frame and view, detected once and tracked with many times (issue 23).

A keypoint file is an ``.npz`` holding

- ``pixels``: T×C×J×2 float, pixel centres of the joints (x right, y down) in each view's image;
- ``confidences``: T×C×J float in [0, 1] (0: not seen; NaN pixels count as not seen);
- ``cameras``: the C camera names; ``joints``: the J joint names (:data:`addon.tracking.keypoints.JOINTS`
  or a subset in any order); ``image_sizes``: C×2 (width, height) of the images the pixels refer to;
- ``detector``: one string naming what made them (e.g. ``"mediapipe-pose 0.10.14 complexity 1"``).

:func:`load_keypoints` matches the file to a rig: cameras by name (the file may hold more), pixels
scaled to the rig's image sizes, joints reordered to :data:`JOINTS` (missing ones get confidence 0).
The result, :class:`KeypointFrames`, is what :class:`addon.tracking.keypoints.KeypointPartDetector`
takes: ``frames[t]`` is ``(pixels C×J×2, confidences C×J)``.
"""

from pathlib import Path

import numpy as np

from ..body.errors import InputError
from ..body.fileio import atomic_path, load_npz
from .keypoints import JOINT_INDEX, JOINTS

REQUIRED = ("pixels", "confidences", "cameras", "joints", "image_sizes")


class KeypointFrames:
    """2D keypoints matched to a rig: ``self[t]`` is ``(pixels C×J×2, confidences C×J)`` in the
    rig's camera order and :data:`JOINTS` order, at the rig's image sizes."""

    def __init__(self, pixels, confidences, detector="", source="keypoints"):
        self.pixels, self.confidences, self.detector, self.source = pixels, confidences, detector, source

    def __len__(self):
        return len(self.pixels)

    def __getitem__(self, t):
        if not 0 <= t < len(self.pixels):
            raise InputError(f"frame {t} is beyond its {len(self.pixels)} frames", source=self.source)
        return self.pixels[t], self.confidences[t]

    def window(self, start, count=None):
        """The frames from ``start`` (``count`` of them, or all that follow)."""
        stop = len(self) if count is None else min(len(self), start + count)
        if not 0 <= start < stop:
            raise InputError(f"frames {start}..{stop - 1} are beyond its {len(self)} frames", source=self.source)
        return KeypointFrames(self.pixels[start:stop], self.confidences[start:stop], self.detector, self.source)


def save_keypoints(path, pixels, confidences, cameras, image_sizes, joints=JOINTS, detector=""):
    """Write a keypoint file (written to a temporary file and renamed)."""
    pixels, confidences = np.asarray(pixels, np.float32), np.asarray(confidences, np.float32)
    cameras, joints = np.array([str(c) for c in cameras]), np.array([str(j) for j in joints])
    image_sizes = np.asarray(image_sizes, np.int64)
    _check_shapes(pixels, confidences, cameras, joints, image_sizes, path)
    with atomic_path(Path(path)) as tmp, open(tmp, "wb") as handle:
        np.savez_compressed(handle, pixels=pixels, confidences=confidences, cameras=cameras, joints=joints,
                            image_sizes=image_sizes, detector=np.array(str(detector)))
    return Path(path)


def _check_shapes(pixels, confidences, cameras, joints, image_sizes, source):
    if pixels.ndim != 4 or pixels.shape[3] != 2:
        raise InputError(f"pixels must be frames × cameras × joints × 2, got shape {pixels.shape}", source=source,
                         where="pixels")
    if len(pixels) == 0:
        raise InputError("holds no frames", source=source, where="pixels")
    if confidences.shape != pixels.shape[:3]:
        raise InputError(f"confidences must have shape {pixels.shape[:3]}, got {confidences.shape}", source=source,
                         where="confidences")
    if cameras.shape != (pixels.shape[1],) or len(set(cameras.tolist())) != len(cameras):
        raise InputError(f"needs {pixels.shape[1]} distinct camera names, got {cameras.tolist()[:8]}", source=source,
                         where="cameras")
    if joints.shape != (pixels.shape[2],) or len(set(joints.tolist())) != len(joints):
        raise InputError(f"needs {pixels.shape[2]} distinct joint names", source=source, where="joints")
    if image_sizes.shape != (pixels.shape[1], 2) or np.any(image_sizes <= 0):
        raise InputError(f"image_sizes must be {pixels.shape[1]}×2 positive (width, height), got shape "
                         f"{image_sizes.shape}", source=source, where="image_sizes")


def load_keypoints(path, rig):
    """The keypoint file ``path`` matched to ``rig`` (:class:`KeypointFrames`), with clear errors for
    a file that is not one, a camera of the rig it lacks, unknown joints or confidences out of [0, 1]."""
    data = load_npz(path)
    missing = [name for name in REQUIRED if name not in data]
    if missing:
        raise InputError(f"not a keypoint file: no {', '.join(missing)} (expected {', '.join(REQUIRED)})",
                         source=path)
    pixels, confidences = data["pixels"], data["confidences"]
    cameras, joints, image_sizes = data["cameras"], data["joints"], data["image_sizes"]
    for name, array, kinds in (("pixels", pixels, "fiu"), ("confidences", confidences, "fiu"),
                               ("image_sizes", image_sizes, "iu"), ("cameras", cameras, "U"), ("joints", joints, "U")):
        if array.dtype.kind not in kinds:
            raise InputError(f"unexpected type {array.dtype}", source=path, where=name)
    pixels, confidences = pixels.astype(float), confidences.astype(float)
    _check_shapes(pixels, confidences, cameras, joints, image_sizes, path)
    if np.any(confidences[np.isfinite(confidences)] < 0) or np.any(confidences[np.isfinite(confidences)] > 1):
        raise InputError("confidences must lie in [0, 1]", source=path, where="confidences")
    unknown = [j for j in joints.tolist() if j not in JOINT_INDEX]
    if unknown:
        raise InputError(f"unknown joints {unknown[:5]} (known: {', '.join(JOINTS)})", source=path, where="joints")
    names = cameras.tolist()
    absent = [name for name in rig.names if name not in names]
    if absent:
        raise InputError(f"no keypoints for camera(s) {', '.join(absent)} (it holds {', '.join(names)})",
                         source=path, where="cameras")
    views = [names.index(name) for name in rig.names]
    columns = [JOINT_INDEX[j] for j in joints.tolist()]
    frames = len(pixels)
    out_pixels = np.zeros((frames, len(rig), len(JOINTS), 2))
    out_confidences = np.zeros((frames, len(rig), len(JOINTS)))
    for c, (camera, v) in enumerate(zip(rig, views)):
        scale = np.array([camera.width, camera.height], float) / image_sizes[v]
        seen = np.isfinite(pixels[:, v]).all(axis=2) & np.isfinite(confidences[:, v])
        out_pixels[:, c, columns] = np.where(seen[..., None], (pixels[:, v] + 0.5) * scale - 0.5, 0.0)
        out_confidences[:, c, columns] = np.where(seen, confidences[:, v], 0.0)
    detector = str(data["detector"]) if "detector" in data else ""
    return KeypointFrames(out_pixels, out_confidences, detector, source=str(path))
