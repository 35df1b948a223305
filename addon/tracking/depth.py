"""Range data: depth images and their foreground (thesis App. B.1).

The depth-SSD likelihood of pose particles against them (eq. 3.28, 3.33) is
:class:`addon.tracking.likelihood.DepthLikelihood`; the model's depth,
:class:`addon.tracking.render.MeshDepthRenderer`.

Depth images on disk: 16-bit PNG in millimetres (0 = no reading; what ``synthesise_depth`` and
Kinect-style sensors write) or ``.npy`` arrays in millimetres or metres.  Units are detected from
the median reading (a range sensor sees 0.3–10 m: medians below 20 are metres, from 300 up
millimetres, anything between is rejected as ambiguous); ``units`` forces them.
"""

from pathlib import Path

import cv2
import numpy as np

from ..body.errors import InputError
from .observations import clean

DEPTH_SUFFIXES = (".png", ".npy")
UNITS = ("auto", "mm", "m")


def depth_units(values, source, units="auto"):
    """Metres per stored unit (1e-3 or 1) of depth readings ``values`` (positive, finite), or an InputError."""
    if units not in UNITS:
        raise InputError(f"units must be one of {UNITS}, got {units!r}", source=source)
    if units != "auto":
        return 1e-3 if units == "mm" else 1.0
    if values.size == 0:
        return 1e-3
    median = float(np.median(values))
    if median < 20.0:
        return 1.0
    if median >= 300.0:
        return 1e-3
    raise InputError(f"cannot tell the depth units: the median reading is {median:.0f}, neither metres "
                     "(0.3–10) nor millimetres (300–10000); give the units", source=source)


def read_depth(path, camera=None, units="auto"):
    """A depth image (H×W float32, metres, NaN where there is no reading) from a 16-bit PNG or a .npy.

    With ``camera``, an image of another size with the same aspect ratio is resized (nearest
    neighbour, readings are not blended); another aspect ratio is an InputError.
    """
    path = Path(path)
    if path.suffix.lower() == ".npy":
        try:
            raw = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InputError(f"not a readable .npy array ({exc})", source=path) from None
    else:
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise InputError("unreadable image", source=path)
        if raw.dtype != np.uint16:
            raise InputError(f"depth PNGs must be 16-bit (millimetres), this one is {raw.dtype} with "
                             f"{1 if raw.ndim == 2 else raw.shape[2]} channel(s)", source=path)
    if raw.ndim != 2 or not np.issubdtype(raw.dtype, np.number):
        raise InputError(f"a depth image is one channel of numbers, got shape {raw.shape} of {raw.dtype}", source=path)
    raw = raw.astype(np.float64)
    readings = np.isfinite(raw) & (raw > 0)
    scale = depth_units(raw[readings], path, units)
    if path.suffix.lower() == ".png" and scale == 1.0 and units == "auto":
        raise InputError("a 16-bit depth PNG holds millimetres, but the readings look like metres "
                         f"(median {np.median(raw[readings]):.1f}); write millimetres", source=path)
    depth = np.where(readings, raw * scale, np.nan).astype(np.float32)
    if camera is not None:
        depth = fit_to_camera(depth, camera, path)
    return depth


def fit_to_camera(depth, camera, source):
    """``depth`` at the camera's size: unchanged, resized (same aspect, nearest) or an InputError."""
    h, w = depth.shape
    if (w, h) == (camera.width, camera.height):
        return depth
    if abs(w / h - camera.width / camera.height) > 0.01:
        raise InputError(f"depth image is {w}×{h}, the camera {camera.name!r} is calibrated at "
                         f"{camera.width}×{camera.height} (another aspect ratio)", source=source)
    return cv2.resize(depth, (camera.width, camera.height), interpolation=cv2.INTER_NEAREST)


def depth_files(folder):
    """Sorted depth image paths (.png, .npy) of a folder; an InputError when there are none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("not a folder of depth images", source=folder)
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in DEPTH_SUFFIXES)
    if not files:
        raise InputError(f"no depth images ({', '.join(DEPTH_SUFFIXES)}) in the folder", source=folder)
    return files


def depth_foreground(depth, background=None, max_depth=None, min_depth=0.3, margin=0.1, min_area=30):
    """The subject's pixels (H×W bool) of a depth image (metres, NaN = no reading).

    A reading is foreground when it lies in [``min_depth``, ``max_depth``] and, with a
    ``background`` plate (the scene's depth without the subject, NaN/inf where unknown), at least
    ``margin`` metres nearer than the plate.  Blobs smaller than ``min_area`` pixels are dropped.
    """
    depth = np.asarray(depth, dtype=np.float32)
    with np.errstate(invalid="ignore"):
        mask = np.isfinite(depth) & (depth >= min_depth)
        if max_depth is not None:
            mask &= depth <= max_depth
        if background is not None:
            background = np.asarray(background, dtype=np.float32)
            if background.shape != depth.shape:
                raise InputError(f"background plate is {background.shape[1]}×{background.shape[0]}, the depth "
                                 f"{depth.shape[1]}×{depth.shape[0]}", source="background depth")
            mask &= ~(np.isfinite(background) & (depth > background - margin))
    return clean(mask, open_px=0, close_px=0, min_area=min_area) if min_area else mask
