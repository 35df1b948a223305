"""Camera footage in: videos or image folders per camera, streamed, checked against the calibration.

A :class:`Footage` is one camera's frames — a video file (anything OpenCV decodes: mp4, mov, avi,
mkv …) or a folder of images in name order — probed without decoding the clip, and read one
frame at a time (``frames(start, count)`` seeks before decoding). :func:`match_footage` pairs the
files of a folder with the calibration's camera names; :func:`check_footage` compares every
camera's frame size, rate and count with the calibration and the requested range before any long
work, and applies a size policy; :func:`estimate_plate` makes a background plate from the footage
itself (thesis §3.6.1 needs one; a temporal median over frames spread across the clip).
"""

import json
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from ..body.cameras import Camera, CameraRig
from ..body.errors import InputError
from .observations import IMAGE_SUFFIXES, clean, resolved_method, stack_views, subtractor

VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg", ".wmv")
PLATE_NAMES = ("background", "plate")  # image stems that are plates, never frames
SIZE_POLICIES = ("stop", "scale", "crop")


@dataclass(frozen=True)
class Footage:
    """One camera's footage: a video file or an image folder, probed (size, frame count, rate)."""

    path: Path
    width: int
    height: int
    frame_count: int
    fps: float | None  # None for image folders: their rate is the calibration's business
    files: tuple = ()  # the frame images of a folder, in name order

    @classmethod
    def open(cls, path):
        """Probe ``path`` (a video or an image folder); unreadable footage raises :class:`InputError`."""
        path = Path(path)
        if path.is_dir():
            files = tuple(sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES
                                 and p.stem.lower() not in PLATE_NAMES))
            if not files:
                raise InputError("no frame images in the folder (png, jpg, bmp, tif)", source=path)
            first = _read_image(files[0])
            return cls(path, first.shape[1], first.shape[0], len(files), None, files)
        if not path.is_file():
            raise InputError("file not found", source=path)
        capture = cv2.VideoCapture(str(path))
        try:
            ok, image = capture.read() if capture.isOpened() else (False, None)
            if not ok or image is None:
                raise InputError("cannot decode the video (not a video, or a codec OpenCV lacks)", source=path)
            count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
            fps = float(capture.get(cv2.CAP_PROP_FPS)) or None
        finally:
            capture.release()
        if count <= 0:
            raise InputError("the video reports no frame count", source=path)
        return cls(path, image.shape[1], image.shape[0], count, fps)

    @property
    def size(self):
        return self.width, self.height

    def frames(self, start=0, count=None, step=1):
        """RGB frames (H×W×3 uint8) ``start``, ``start+step`` … (``count`` of them; None: to the end)."""
        stop = self.frame_count if count is None else min(self.frame_count, start + count * step)
        if self.files:
            for index in range(start, stop, step):
                yield read_rgb(self.files[index])
            return
        capture = cv2.VideoCapture(str(self.path))
        try:
            if start:
                capture.set(cv2.CAP_PROP_POS_FRAMES, start)
            index = start
            while index < stop:
                ok, image = capture.read()
                if not ok:
                    raise InputError(f"the video ends or cannot be decoded at frame {index} "
                                     f"(it reports {self.frame_count} frames)", source=self.path)
                if (index - start) % step == 0:
                    yield cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
                index += 1
        finally:
            capture.release()


def _read_image(path):
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise InputError("unreadable image", source=path)
    return image


def match_footage(folder, names):
    """``{camera name: path}``: per camera a video named after it (``cam01.mp4``) or a folder (``cam01/``).

    A name also matches a file or folder that starts with it followed by a separator
    (``cam01_front.mov``). Every camera needs footage and every video a camera.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("not a folder of footage (one video or image folder per camera)", source=folder)
    entries = [p for p in sorted(folder.iterdir()) if p.is_dir() or p.suffix.lower() in VIDEO_SUFFIXES]
    found, used = {}, set()
    for name in names:
        candidates = [p for p in entries if _stem(p) == name] or \
                     [p for p in entries if _stem(p).startswith(name) and _stem(p)[len(name):][:1] in "_-. "]
        if len(candidates) > 1:
            raise InputError(f"camera {name}: several footage candidates ({', '.join(p.name for p in candidates)})",
                             source=folder)
        if candidates:
            found[name] = candidates[0]
            used.add(candidates[0])
    missing = [name for name in names if name not in found]
    orphans = [p.name for p in entries if p.suffix.lower() in VIDEO_SUFFIXES and p not in used]
    if missing or orphans:
        parts = ([f"no footage for camera(s) {', '.join(missing)}"] if missing else []) + \
                ([f"footage without a calibrated camera: {', '.join(orphans)}"] if orphans else [])
        raise InputError("; ".join(parts) + f" (calibrated cameras: {', '.join(names)})", source=folder)
    return found


def _stem(path):
    return path.name if path.is_dir() else path.stem


def check_footage(footage, rig, start=0, count=None, size_policy="stop"):
    """Check every camera's footage against the calibration before any work; returns ``(rig, count)``.

    ``footage``: camera name → :class:`Footage`. The frame range ``start … start+count`` must
    exist in every camera (``count`` None: the frames all cameras have). Frame rates must agree.
    A frame size other than the calibrated one stops, naming each camera and both sizes, unless
    ``size_policy`` is ``scale`` (the same aspect ratio: the camera is rescaled to the frames) or
    ``crop`` (the frames are a centred crop or pad of the calibrated image: the camera takes the
    frames' size and its principal point moves by half the difference). Returns the rig the
    footage is seen through and the number of frames.
    """
    if size_policy not in SIZE_POLICIES:
        raise InputError(f"unknown size policy {size_policy!r}; choose from {', '.join(SIZE_POLICIES)}",
                         source="footage")
    rates = {name: f.fps for name, f in footage.items() if f.fps}
    if rates and max(rates.values()) - min(rates.values()) > 0.01 * max(rates.values()):
        raise InputError("frame rates differ across cameras: " + ", ".join(f"{n}: {r:g} fps" for n, r in rates.items())
                         + " (resample the videos to one rate)", source="footage")
    available = {name: f.frame_count - start for name, f in footage.items()}
    short = {name: n for name, n in available.items() if n <= 0 or (count is not None and n < count)}
    if short:
        wanted = f"frames {start}…{start + count - 1}" if count is not None else f"frame {start} on"
        raise InputError(f"{wanted} requested, but " + ", ".join(
            f"{name} has {footage[name].frame_count} frames ({footage[name].path.name})" for name in short),
            source="footage")
    counts = {footage[name].frame_count for name in footage}
    if count is None and len(counts) > 1:
        raise InputError("frame counts differ across cameras: " + ", ".join(
            f"{name}: {f.frame_count} ({f.path.name})" for name, f in footage.items()) +
            "; give --frames to use the frames all cameras have", source="footage")
    cameras = []
    for camera in rig:
        f = footage[camera.name]
        cameras.append(camera if f.size == (camera.width, camera.height)
                       else _fit_camera(camera, f, size_policy))
    return CameraRig(cameras), count if count is not None else min(available.values())


def _fit_camera(camera, footage, policy):
    """The camera seen through frames of another size, by ``policy`` (see :func:`check_footage`)."""
    message = (f"camera {camera.name}: frames are {footage.width}×{footage.height}, the calibration "
               f"says {camera.width}×{camera.height}")
    if policy == "stop":
        raise InputError(message + "; choose --size-policy scale (resized frames) or crop (cropped or padded "
                         "frames, principal point moved)", source=footage.path)
    if policy == "scale":
        if abs(footage.width / footage.height - camera.width / camera.height) > 0.01:
            raise InputError(message + ": the aspect ratios differ, so the frames are not a resized image; "
                             "use --size-policy crop", source=footage.path)
        return camera.scaled(footage.width, footage.height)
    K = camera.K.copy()
    K[0, 2] -= (camera.width - footage.width) / 2
    K[1, 2] -= (camera.height - footage.height) / 2
    return Camera(camera.name, footage.width, footage.height, K, camera.dist.copy(), camera.R.copy(),
                  camera.t.copy())


def estimate_plate(footage, start=0, count=None, samples=31, size=None, gap=10, still=12.0, tolerance=10.0,
                   work_width=544):
    """A background plate (H×W×3 uint8, at ``size`` (width, height) or the footage's) from the footage itself.

    ``samples`` frames spread evenly over the clip, each paired with the frame ``gap`` later: a
    pixel is *still* in a sample when nothing within a few pixels of it changes by more than
    ``still`` levels over the gap. Per pixel, the plate is the mean of the largest cluster of still
    samples that agree within ``tolerance`` levels (a tolerance mode); where fewer than three are
    still, the temporal median of all samples. The background is still and keeps its colour, while
    a moving person is rarely still and changes colour as limbs pass: where he stands over a pixel
    for more than half the clip but moves there, the median keeps him (a *ghost*: his silhouette
    goes missing there) and the mode does not. Limits: someone who stands truly still stays in the
    plate either way, and lighting that drifts is averaged. A plate shot without the subject is
    always better (``--backgrounds``). Worked at ``work_width`` at most, then resized.
    """
    stop = footage.frame_count if count is None else min(footage.frame_count, start + count)
    gap = max(1, min(gap, stop - start - 1)) if stop - start > 1 else 0
    indices = np.unique(np.linspace(start, stop - 1 - gap, min(samples, stop - start - gap)).round().astype(int))
    wanted = set(indices.tolist()) | set((indices + gap).tolist())
    size = footage.size if size is None else tuple(size)
    work = size if size[0] <= work_width else (work_width, max(1, round(size[1] * work_width / size[0])))
    if footage.files:
        frames = {i: _resized(next(footage.frames(i, 1)), work) for i in sorted(wanted)}
    else:
        frames = {}
        for offset, frame in enumerate(footage.frames(indices[0], indices[-1] + gap - indices[0] + 1)):
            if indices[0] + offset in wanted:
                frames[indices[0] + offset] = _resized(frame, work)
    stack = np.stack([frames[i] for i in indices]).astype(np.int16)
    median = np.median(stack, axis=0)
    if gap:
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * max(1, round(work[0] / 60)) + 1,) * 2)
        motion = [np.abs(stack[n] - frames[i + gap]).max(axis=2).clip(0, 255).astype(np.uint8)
                  for n, i in enumerate(indices)]
        calm = np.stack([cv2.dilate(m, disc) for m in motion]) < still
        support = np.stack([np.where(calm[n], ((np.abs(stack - stack[n]).max(axis=3) <= tolerance) & calm).sum(0), 0)
                            for n in range(len(stack))])
        best = np.take_along_axis(stack, support.argmax(axis=0)[None, ..., None], axis=0)[0]
        members = ((np.abs(stack - best).max(axis=3) <= tolerance) & calm)[..., None]
        mode = (stack * members).sum(axis=0) / np.maximum(members.sum(axis=0), 1)
        median = np.where((support.max(axis=0) >= 3)[..., None], mode, median)
    return _resized(np.clip(np.rint(median), 0, 255).astype(np.uint8), size, cv2.INTER_LINEAR)


class Silhouettes(NamedTuple):
    """Silhouettes of footage: masks T×C×H×W, foreground ratios T×C, the plates used (camera → RGB)
    and, for learned person masks, the target's keypoints (see :func:`person_silhouettes`; else None)."""

    masks: np.ndarray
    ratios: np.ndarray
    plates: dict
    keypoints: dict | None


def footage_silhouettes(footage, rig, plates=None, method="gaussian", start=0, count=None, cleanup=True,
                        progress=None, should_stop=None):
    """Silhouettes T×C×H×W (bool) of every camera's footage at that camera's size in ``rig``.

    ``rig`` is the rig the silhouettes are for (from :func:`check_footage`, then scaled to the
    tracking width): each frame is resized to its camera's size *before* background subtraction
    (thesis §3.6.1; the running Gaussian with shadow suppression by default), so masks, cameras
    and renders share one size. ``plates``: camera name → H×W×3 RGB plate at the footage's size;
    cameras without one get :func:`estimate_plate` over the whole clip (people move more over a
    longer span than the frames subtracted). ``progress(camera, done, total)`` is called
    every few frames; ``should_stop()`` returning true stops with :class:`InterruptedError`.
    ``method`` ``person`` needs no plate: learned masks of one target person
    (:func:`addon.tracking.person_views.person_silhouettes`, the optional extra), which also gives
    the target's 2D joints; ``auto`` is ``person`` where that extra is installed, else ``gaussian``.
    Returns :class:`Silhouettes`.
    """
    method = resolved_method(method)
    if method == "person":
        from .person_views import person_silhouettes

        silhouettes, ratios, keypoints = person_silhouettes(footage, rig, start, count, cleanup, progress=progress,
                                                            should_stop=should_stop, plates=plates)
        return Silhouettes(silhouettes, ratios, {}, keypoints)
    plates = dict(plates or {})
    views = []
    for camera in rig:
        source = footage[camera.name]
        total = count if count is not None else source.frame_count - start
        size = (camera.width, camera.height)
        if camera.name not in plates and method == "gaussian":  # over the whole clip: the more motion, the better
            plates[camera.name] = estimate_plate(source, size=size)
        plate = plates.get(camera.name)
        model = subtractor(method, None if plate is None else _resized(plate, size))
        masks = []
        for index, frame in enumerate(source.frames(start, total)):
            mask = model.apply(_resized(frame, size))
            masks.append(clean(mask) if cleanup else mask)
            if should_stop is not None and should_stop():
                raise InterruptedError(f"stopped while subtracting {camera.name} at frame {start + index}")
            if progress is not None and (index + 1 == total or (index + 1) % 25 == 0):
                progress(camera.name, index + 1, total)
        views.append(np.stack(masks))
    silhouettes = stack_views(views, rig.names)
    ratios = np.stack([v.reshape(len(v), -1).mean(axis=1) for v in views], axis=1)
    return Silhouettes(silhouettes, ratios, plates, None)


def _resized(image, size, interpolation=cv2.INTER_AREA):
    if (image.shape[1], image.shape[0]) == tuple(size):
        return image
    return cv2.resize(image, tuple(size), interpolation=interpolation)


def unusable_views(ratios, names, low=0.0005, high=0.6):
    """``{camera: reason}`` for views that are all background or mostly foreground in most frames.

    Such a view (a wrong plate, a camera knocked during the take, footage of another scene) says
    nothing about the body; it is flagged and left out rather than tracked as it is.
    """
    ratios = np.asarray(ratios, dtype=float)
    flags = {}
    for c, name in enumerate(names):
        empty, full = np.mean(ratios[:, c] < low), np.mean(ratios[:, c] > high)
        if empty > 0.5:
            flags[name] = f"no foreground in {empty:.0%} of the frames"
        elif full > 0.5:
            flags[name] = f"over {high:.0%} of the image is foreground in {full:.0%} of the frames"
    return flags


def read_rgb(path):
    """An image file as H×W×3 RGB; an unreadable one raises :class:`InputError` naming it."""
    return cv2.cvtColor(_read_image(path), cv2.COLOR_BGR2RGB)


def read_plates(folder, names):
    """``{camera: RGB plate}`` from ``folder/<camera>.png`` (or .jpg); every camera needs one."""
    folder = Path(folder)
    plates = {}
    for name in names:
        candidates = [folder / f"{name}{suffix}" for suffix in (".png", ".jpg", ".jpeg", ".bmp", ".tif")]
        path = next((p for p in candidates if p.is_file()), None)
        if path is None:
            raise InputError(f"no background plate for camera {name} ({name}.png); leave out --backgrounds to "
                             "estimate plates from the footage", source=folder)
        plates[name] = read_rgb(path)
    return plates


def open_footage(folder, rig, start=0, count=None, size_policy="stop", width=None):
    """Match, probe and check a footage folder against ``rig``: ``(footage by camera, rig, frame count)``.

    The returned rig is seen through the footage (size policy applied) and scaled to ``width``
    when given: silhouettes, cameras and renders then share one size per camera.
    """
    from .run import scaled_rig

    footage = {name: Footage.open(path) for name, path in match_footage(folder, rig.names).items()}
    seen, count = check_footage(footage, rig, start, count, size_policy)
    return footage, scaled_rig(seen, width), count


def prepare_silhouettes(rig, folder, out, backgrounds=None, method="gaussian", width=None, start=0, count=None,
                        size_policy="stop", sheet_every=10, progress=None, should_stop=None):
    """Footage folder → silhouette folders, plates, calibration and contact sheet in ``out``.

    The layout is the one ``track --silhouettes`` reads (see headless_runner/commands/silhouettes.py).
    Everything is checked before the first frame is decoded; files are written through a
    temporary file and a rename. Returns the summary written to ``out/silhouettes.json``.
    """
    from ..body.calibration_io import write_calibration
    from ..body.fileio import atomic_path, write_text_atomic
    from ..reports.plots import overlay_sheet

    footage, seen, count = open_footage(folder, rig, start, count, size_policy, width)
    plates = read_plates(backgrounds, rig.names) if backgrounds else {}
    for name, plate in plates.items():
        if (plate.shape[1], plate.shape[0]) != footage[name].size:
            raise InputError(f"the plate of camera {name} is {plate.shape[1]}×{plate.shape[0]}, its footage "
                             f"{footage[name].width}×{footage[name].height}", source=backgrounds)
    given = set(plates)
    silhouettes, ratios, plates, keypoints = footage_silhouettes(footage, seen, plates, method, start, count,
                                                                 progress=progress, should_stop=should_stop)
    out = Path(out)
    if keypoints is not None:
        save_person_keypoints(out / "keypoints.npz", keypoints)

    def write_png(path, image):
        with atomic_path(path) as tmp:
            if not cv2.imwrite(str(tmp), image):
                raise InputError("cannot write the image (disk full or read-only folder?)", source=path)

    for c, camera in enumerate(seen):
        for t in range(len(silhouettes)):
            write_png(out / camera.name / "silhouette" / f"{start + t:06d}.png",
                      silhouettes[t, c].astype(np.uint8) * 255)
        if camera.name in plates:
            write_png(out / camera.name / "background.png",  # as subtracted: at the silhouettes' size
                      cv2.cvtColor(_resized(plates[camera.name], (camera.width, camera.height)), cv2.COLOR_RGB2BGR))
    write_calibration(out / "calibration.toml", seen, "pose2sim")
    rows = list(range(0, len(silhouettes), sheet_every))
    images = {name: [next(footage[name].frames(start + t, 1)) for t in rows] for name in seen.names}
    sheet = overlay_sheet([[(images[name][i], silhouettes[t, c]) for c, name in enumerate(seen.names)]
                           for i, t in enumerate(rows)], [f"frame {start + t}" for t in rows], seen.names)
    write_png(out / "contact_sheet.png", sheet)
    flags = unusable_views(ratios, seen.names)
    summary = {
        "footage": str(folder), "start": start, "frames": len(silhouettes), "method": resolved_method(method),
        "contact_sheet": str(out / "contact_sheet.png"), "calibration": str(out / "calibration.toml"),
        **({"keypoints": str(out / "keypoints.npz")} if keypoints is not None else {}),
        "cameras": {name: {
            "footage": str(footage[name].path), "footage_size": list(footage[name].size),
            "silhouette_size": [seen[name].width, seen[name].height],
            "plate": "given" if name in given else ("estimated (temporal median)" if name in plates else
                                                     "none (learned person masks)" if keypoints is not None else "none"),
            **({"target_found": float(keypoints["agreed"][:, c].mean()),
                "filled_from_other_views": float(keypoints["filled"][:, c].mean())} if keypoints is not None else {}),
            "foreground_mean": float(ratios[:, c].mean()), "foreground_min": float(ratios[:, c].min()),
            "foreground_max": float(ratios[:, c].max()), "foreground_per_frame": ratios[:, c].round(5).tolist(),
            **({"flag": flags[name]} if name in flags else {}),
        } for c, name in enumerate(seen.names)},
    }
    write_text_atomic(out / "silhouettes.json", json.dumps(summary, indent=1))
    return summary


def save_person_keypoints(path, keypoints):
    """Write the target's keypoints of :func:`footage_silhouettes` (method ``person``) as a keypoint file."""
    from .keypoint_io import save_keypoints

    return save_keypoints(path, keypoints["pixels"], keypoints["confidences"], keypoints["cameras"],
                          keypoints["image_sizes"], detector=keypoints["detector"])
