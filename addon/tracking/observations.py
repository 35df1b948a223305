"""Silhouettes from footage: background subtraction, clean-up, and silhouette files (thesis §3.6.1).

The thesis' model is the running Gaussian average per pixel in RGB [WADP97] with shadow
suppression [XLP05]: a pixel is foreground when its colour is far from the background mean in
units of the per-pixel standard deviation, unless it is a *shadow* — darker than the background
by a bounded factor with nearly the same chromaticity.  OpenCV's MOG2 and KNN subtractors are
alternatives.  Silhouettes can also be read directly from image folders or videos.
"""

from pathlib import Path

import cv2
import numpy as np

from ..body.errors import InputError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")
METHODS = ("auto", "gaussian", "mog2", "knn", "person")  # person: learned masks (the keypoints extra)


def resolved_method(method):
    """``auto`` is learned person masks (``person``) where the optional keypoints extra is installed,
    else the running Gaussian (``gaussian``); other methods are themselves."""
    if method != "auto":
        return method
    import importlib.util

    return "person" if importlib.util.find_spec("mediapipe") is not None else "gaussian"


class RunningGaussianBackground:
    """Per-pixel running Gaussian in RGB: μ ← (1−ρ)μ + ρx, σ² ← (1−ρ)σ² + ρ(x−μ)² on background.

    ``threshold`` is in standard deviations (the root mean square over the three channels of
    (x−μ)/σ); shadows are pixels whose brightness ratio to the background lies in
    ``shadow_range`` with chromaticity within ``shadow_chroma`` (they stay background and are not
    learnt). Whole-image steps run in OpenCV; the shadow test only on the foreground candidates.
    """

    _CHANNEL_SUM = np.ones((1, 3), dtype=np.float32)

    def __init__(self, background, learning_rate=0.02, threshold=3.0, min_sigma=6.0,
                 shadow_range=(0.45, 0.95), shadow_chroma=0.04):
        background = np.asarray(background, dtype=np.float32)
        if background.ndim != 3 or background.shape[2] != 3:
            raise InputError(f"a background plate must be H×W×3 colour, got shape {background.shape}",
                             source="background")
        self.mean = np.ascontiguousarray(background)
        self.var = np.full(background.shape, min_sigma ** 2, dtype=np.float32)
        self.learning_rate, self.threshold, self.min_sigma = learning_rate, threshold, min_sigma
        self.shadow_range, self.shadow_chroma = shadow_range, shadow_chroma

    def apply(self, frame):
        """Foreground mask (H×W bool) of an H×W×3 frame; the model learns the background pixels."""
        frame = np.ascontiguousarray(frame, dtype=np.float32)
        if frame.shape != self.mean.shape:
            raise InputError(f"frame of shape {frame.shape} does not match the background {self.mean.shape}",
                             source="footage")
        squared = cv2.multiply(*(cv2.subtract(frame, self.mean),) * 2)
        normalised = cv2.divide(squared, cv2.max(self.var, float(self.min_sigma ** 2)))
        foreground = cv2.transform(normalised, self._CHANNEL_SUM) > 3.0 * self.threshold ** 2
        candidates = np.flatnonzero(foreground)
        shadow = self.shadows(frame.reshape(-1, 3)[candidates], self.mean.reshape(-1, 3)[candidates])
        foreground.flat[candidates[shadow]] = False
        learn = ~foreground
        learn.flat[candidates[shadow]] = False
        learn = learn.view(np.uint8)
        cv2.accumulateWeighted(frame, self.mean, self.learning_rate, mask=learn)
        cv2.accumulateWeighted(squared, self.var, self.learning_rate, mask=learn)
        return foreground

    def shadows(self, colours, background):
        """Which N×3 colours are darker than their background by a bounded ratio, chromaticity unchanged [XLP05]."""
        brightness = colours.sum(axis=1) + 1e-3
        reference = background.sum(axis=1) + 1e-3
        ratio = brightness / reference
        chroma = np.abs(colours / brightness[:, None] - background / reference[:, None]).max(axis=1)
        return (ratio >= self.shadow_range[0]) & (ratio <= self.shadow_range[1]) & (chroma <= self.shadow_chroma)


def subtractor(method, background=None, **options):
    """A background model with ``apply(frame) → H×W bool``: ``gaussian`` (needs a plate), ``mog2``, ``knn``."""
    if method == "gaussian":
        if background is None:
            raise InputError("the running Gaussian average needs a background plate", source="background")
        return RunningGaussianBackground(background, **options)
    if method in ("mog2", "knn"):
        model = (cv2.createBackgroundSubtractorMOG2(detectShadows=True) if method == "mog2"
                 else cv2.createBackgroundSubtractorKNN(detectShadows=True))
        rate = options.get("learning_rate", -1 if background is None else 0.002)
        if background is not None:  # the plate seeds every mixture component
            for _ in range(30):
                model.apply(np.asarray(background, dtype=np.uint8), learningRate=-1)

        class _OpenCV:
            def apply(self, frame):
                return model.apply(np.asarray(frame, dtype=np.uint8), learningRate=rate) == 255

        return _OpenCV()
    if method == "person":
        raise InputError("learned person masks need the footage of every camera at once: give it as --footage "
                         "(track, silhouettes)", source="background")
    raise InputError(f"unknown background method {method!r}; known: {', '.join(METHODS)}", source="background")


def clean(mask, open_px=None, close_px=None, min_area=None):
    """Morphological opening then closing, and removal of blobs smaller than ``min_area`` pixels.

    By default all three follow the image size, so a silhouette cleans alike at any tracking
    width: the opening radius is one pixel per 480 of width, rounded (1 at 640; none below 240,
    where an arm is two pixels wide), the closing radius one per 320 (2 at 640; a gap between arm
    and torso survives at 160), the smallest blob 1/6000 of the image (50 px at 640×480).
    """
    mask = np.asarray(mask, dtype=np.uint8)
    open_px = round(mask.shape[1] / 480) if open_px is None else open_px
    close_px = max(1, round(mask.shape[1] / 320)) if close_px is None else close_px
    min_area = max(4, round(mask.size / 6000)) if min_area is None else min_area
    if open_px:
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE,
                                                                                (2 * open_px + 1,) * 2))
    if close_px:
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE,
                                                                                 (2 * close_px + 1,) * 2))
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    keep = np.zeros(count, dtype=bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_area
    return keep[labels]


def foreground_ratio(silhouettes):
    """Foreground fraction per view and frame (T×C) of T×C×H×W silhouettes — the per-view report."""
    s = np.asarray(silhouettes, dtype=bool)
    return s.reshape(s.shape[0], s.shape[1], -1).mean(axis=2)


def read_frames(path):
    """Frames (list of H×W×3 uint8 RGB) of a video file or a folder of images in name order."""
    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise InputError("no images in the folder", source=path)
        frames = []
        for file in files:
            image = cv2.imread(str(file), cv2.IMREAD_COLOR)
            if image is None:
                raise InputError("unreadable image", source=file)
            frames.append(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
        return frames
    capture = cv2.VideoCapture(str(path))
    frames = []
    while capture.isOpened():
        ok, image = capture.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
    capture.release()
    if not frames:
        raise InputError("not a readable video or image folder", source=path)
    return frames


def read_silhouettes(path, size=None):
    """Silhouettes (T×H×W bool) from a folder of mask images or a mask video (foreground > 127).

    ``size`` (width, height) checks the calibrated image size; masks of another size are resized
    when their aspect ratio matches, otherwise rejected.
    """
    frames = read_frames(path)
    masks = []
    for i, frame in enumerate(frames):
        gray = frame.max(axis=2)
        if size is not None and (gray.shape[1], gray.shape[0]) != tuple(size):
            w, h = size
            if abs(gray.shape[1] / gray.shape[0] - w / h) > 0.01:
                raise InputError(f"mask is {gray.shape[1]}×{gray.shape[0]}, the camera is calibrated at {w}×{h}",
                                 source=path, where=f"frame {i}")
            gray = cv2.resize(gray, (w, h), interpolation=cv2.INTER_NEAREST)
        masks.append(gray > 127)
    return np.stack(masks)


def silhouettes_from_footage(frames, background=None, method="gaussian", cleanup=True, **options):
    """Silhouettes (T×H×W bool) of a list of RGB frames by background subtraction and clean-up."""
    model = subtractor(method, background, **options)
    masks = [model.apply(frame) for frame in frames]
    return np.stack([clean(m) if cleanup else m for m in masks])


def stack_views(per_view, names):
    """Silhouettes T×C×H×W from per-camera T×h_c×w_c arrays; frame counts must agree.

    Views of cameras calibrated at other sizes share one canvas, the largest height × the largest
    width, each in its top-left corner (what the renderers draw: view c's box is ``[:h_c, :w_c]``).
    """
    counts = {name: len(v) for name, v in zip(names, per_view)}
    if len(set(counts.values())) != 1:
        raise InputError("frame counts differ across cameras: " + ", ".join(f"{n}: {c}" for n, c in counts.items()),
                         source="silhouettes")
    canvas = (max(v.shape[1] for v in per_view), max(v.shape[2] for v in per_view))
    if all(v.shape[1:] == canvas for v in per_view):
        return np.stack(per_view, axis=1)
    stacked = np.zeros((len(per_view[0]), len(per_view), *canvas), dtype=per_view[0].dtype)
    for c, view in enumerate(per_view):
        stacked[:, c, :view.shape[1], :view.shape[2]] = view
    return stacked


def scaled_views(silhouettes, rig, scaled):
    """Silhouettes T×C×H×W of ``rig``'s cameras resized (nearest) to the cameras of ``scaled`` (the
    same cameras at a tracking width: :func:`addon.tracking.run.scaled_rig`)."""
    if all((a.width, a.height) == (b.width, b.height) for a, b in zip(rig, scaled)):
        return silhouettes
    views = [np.stack([cv2.resize(frame[:a.height, :a.width].astype(np.uint8), (b.width, b.height),
                                  interpolation=cv2.INTER_NEAREST) > 0 for frame in silhouettes[:, c]])
             for c, (a, b) in enumerate(zip(rig, scaled))]
    return stack_views(views, scaled.names)


def load_views(folders, rig, background_plates=None, method="gaussian"):
    """Silhouettes T×C×H×W for a rig from one path per camera (``folders``: camera name → path).

    A path holds masks, or footage when ``background_plates`` (camera name → image path) is given
    (or the method needs no plate).  Every calibrated camera needs a path and vice versa.
    """
    missing = [c for c in rig.names if c not in folders]
    extra = [c for c in folders if c not in rig.names]
    if missing or extra:
        raise InputError(("cameras without silhouettes/footage: " + ", ".join(missing) if missing else "") +
                         ("; " if missing and extra else "") +
                         ("paths for cameras without calibration: " + ", ".join(extra) if extra else ""),
                         source="views")
    views = []
    for camera in rig:
        path = folders[camera.name]
        if background_plates is None and method == "gaussian":
            views.append(read_silhouettes(path, size=(camera.width, camera.height)))
            continue
        plate = None
        if background_plates is not None:
            image = cv2.imread(str(background_plates[camera.name]), cv2.IMREAD_COLOR)
            if image is None:
                raise InputError("unreadable background plate", source=background_plates[camera.name])
            plate = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
        views.append(silhouettes_from_footage(read_frames(path), plate, method))
    return stack_views(views, rig.names)


def camera_silhouettes(root, camera):
    """A camera's silhouettes: ``<root>/<camera>/silhouette`` (a synthetic take), else ``<root>/<camera>``."""
    folder = Path(root) / camera
    return folder / "silhouette" if (folder / "silhouette").is_dir() else folder


def camera_footage(root, camera):
    """A camera's footage under ``root``: the folder ``<root>/<camera>``, or else a video ``<root>/<camera>.*``."""
    root = Path(root)
    videos = sorted(root.glob(f"{camera}.*"))
    return root / camera if (root / camera).is_dir() or not videos else videos[0]


def silhouette_views(root, rig):
    """Silhouettes T×C×H×W from one silhouette folder per camera under ``root``
    (:func:`camera_silhouettes`); a folder of a camera the rig lacks is an error."""
    root = Path(root)
    names = set(rig.names) | ({p.name for p in root.iterdir() if p.is_dir()} if root.is_dir() else set())
    return load_views({name: camera_silhouettes(root, name) for name in names}, rig)


def footage_views(root, rig, backgrounds=None, method="gaussian", count=None, size_policy="stop", width=None,
                  progress=None, should_stop=None, keypoints_path=None):
    """Silhouettes T×C×H×W of the footage of each camera under ``root`` and the rig they are seen through.

    Footage is matched to the cameras and checked against the calibration before any decoding
    (:func:`addon.tracking.footage.open_footage`: sizes with ``size_policy``, rates, counts; the
    first ``count`` frames), the rig scaled to ``width``, and every frame resized to its camera
    before subtraction. Plates: ``<backgrounds>/<camera>.png``, else a ``background.png`` in a
    camera's image folder, else estimated from the footage (temporal median). A view with no
    foreground, or mostly foreground, in most frames (:func:`~addon.tracking.footage.unusable_views`)
    is emptied — the likelihood leaves empty views out — rather than tracked as it is. With learned
    person masks (``method`` ``person``) the target's keypoints are written to ``keypoints_path``
    when given (a keypoint file, :mod:`addon.tracking.keypoint_io`). Returns
    ``(silhouettes, rig, {camera: why it was left out})``.
    """
    from .footage import (
        footage_silhouettes,
        open_footage,
        read_plates,
        read_rgb,
        save_person_keypoints,
        unusable_views,
    )

    footage, seen, count = open_footage(root, rig, 0, count, size_policy, width)
    if backgrounds:
        plates = read_plates(backgrounds, rig.names)
    else:
        plates = {name: read_rgb(f.path / "background.png")
                  for name, f in footage.items() if f.files and (f.path / "background.png").is_file()}
    silhouettes, ratios, _, keypoints = footage_silhouettes(footage, seen, plates, method, 0, count,
                                                            progress=progress, should_stop=should_stop)
    if keypoints is not None and keypoints_path is not None:
        save_person_keypoints(keypoints_path, keypoints)
    flags = unusable_views(ratios, seen.names)
    for c, name in enumerate(seen.names):
        if name in flags:
            silhouettes[:, c] = False
    return silhouettes, seen, flags


def attached_footage_views(footage, rig):
    """Silhouettes T×C×H×W of the footage attached to each camera (``footage``: camera name → folder):
    a ``silhouette`` folder holds masks, else the ``silhouette`` folder beside it does; otherwise the
    footage is background-subtracted against ``background.png`` beside it (running Gaussian), or by
    MOG2 when a camera has no plate."""
    folders, plates = {}, {}
    for name in rig.names:
        folder = Path(footage[name])
        beside = folder.parent / "silhouette"
        folders[name] = folder if folder.name == "silhouette" else beside if beside.is_dir() else folder
        plates[name] = folder.parent / "background.png"
    if all(f.name == "silhouette" for f in folders.values()):
        return load_views(folders, rig)
    if all(p.exists() for p in plates.values()):
        return load_views(folders, rig, plates, "gaussian")
    return load_views(folders, rig, None, "mog2")


def attached_rgb_footage(footage, rig, needed_by="the part detector"):
    """Per camera of ``rig`` its RGB footage (``footage``: camera name → attached folder): the folder
    itself, or for a ``silhouette`` folder the ``composite`` folder beside it (a synthetic take)."""
    sources = []
    for name in rig.names:
        folder = Path(footage[name])
        if folder.name == "silhouette":
            if not (folder.parent / "composite").is_dir():
                raise InputError(f"{needed_by} needs RGB footage, the camera {name!r} shows silhouettes only "
                                 "(attach its RGB footage, or choose an RGB folder)", source=folder)
            folder = folder.parent / "composite"
        sources.append(folder)
    return sources
