"""The tracked body drawn over the footage: contact sheets and one overlay video per camera.

The track's poses are rendered through a renderer of :mod:`addon.tracking` (limb capsules or the
body mesh, :func:`addon.tracking.run.open_renderer`) and their joints projected with
:meth:`addon.body.cameras.Camera.project`.  Each view shows the footage (or the silhouettes), the
outline of the rendered silhouette, the skeleton with its joints, the frame's mean joint error
where ground truth exists, and a red border with the reasons on frames flagged for review
(:mod:`addon.tracking.review`).
"""

from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..body.cameras import CameraRig
from ..body.errors import InputError
from ..body.fileio import atomic_path
from ..tracking.review import REASONS, saved_track_flags
from .plots import FONT, sheet

OUTLINE = (0, 215, 255)  # BGR: gold
BONE = (255, 255, 255)
JOINT = (255, 0, 255)  # magenta
REVIEW = (40, 40, 220)
FOOTAGE_KINDS = ("composite", "rgb", "silhouette")  # per-camera subfolders of a synth or silhouettes folder


@dataclass
class TrackOverlay:
    """A track ready to draw: the skeleton, poses (T×D), bone lengths, the rig the footage is seen
    through, per-frame mean joint errors (mm, or None) and the review reasons per flagged frame."""

    skeleton: object
    poses: np.ndarray
    bone_lengths: np.ndarray
    rig: CameraRig
    errors_mm: np.ndarray | None = None
    flagged: dict | None = None

    @property
    def frames(self):
        return len(self.poses)

    def joint_pixels(self, frames):
        """Projected joints (F×C×J×2, pixels) of the given frames."""
        joints = self.skeleton.joint_positions(self.poses[frames], self.bone_lengths)
        return np.moveaxis(self.rig.project(joints), 0, 1)

    def caption(self, frame, with_frame=True):
        """The frame's label: its number and the mean joint error where ground truth exists."""
        parts = [f"frame {frame}"] if with_frame else []
        if self.errors_mm is not None and frame < len(self.errors_mm):
            parts.append(f"error {self.errors_mm[frame]:.0f} mm")
        return "  ".join(parts)

    def reasons(self, frame):
        return (self.flagged or {}).get(frame, [])


def track_overlay(track, rig, skeleton, truth_joints=None):
    """A :class:`TrackOverlay` of a loaded track (:func:`addon.reports.html.load_track`) seen through ``rig``."""
    frames, flagged = len(track["spread_mm"]), {}
    for reason, found in saved_track_flags(track).items():
        for frame in found:
            flagged.setdefault(frame, []).append(reason)
    errors = None
    if truth_joints is not None:
        errors = 1000 * np.linalg.norm(track["joint_positions"][:frames] - truth_joints[:frames], axis=-1).mean(1)
    return TrackOverlay(skeleton, track["poses"][:frames], track["bone_lengths"], rig, errors, flagged)


def draw_overlay(image, silhouette, joints, skeleton, caption=None, reasons=()):
    """One view (BGR, the size of ``image``): ``image`` (RGB H×W×3, or a H×W mask shown grey), the
    outline of the model ``silhouette`` (H×W bool), bones and joints at ``joints`` (J×2 pixels,
    drawn to the nearest pixel), the caption, and a red border naming ``reasons`` for review."""
    image = np.asarray(image)
    if image.ndim == 2:
        out = cv2.cvtColor(np.where(image > 0, 170, 40).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    else:
        out = cv2.cvtColor(image.astype(np.uint8), cv2.COLOR_RGB2BGR)
    contours, _ = cv2.findContours(np.asarray(silhouette, np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, contours, -1, OUTLINE, 2, cv2.LINE_AA)
    points = np.rint(np.nan_to_num(joints, nan=-1e4).clip(-1e4, 1e4)).astype(int)
    for joint, parent in enumerate(skeleton.parents):
        if parent >= 0:
            cv2.line(out, tuple(points[parent]), tuple(points[joint]), BONE, 1, cv2.LINE_AA)
    radius = max(2, round(out.shape[1] / 160))
    for x, y in points:
        cv2.circle(out, (x, y), radius, JOINT, -1, cv2.LINE_8)
    scale = max(0.4, out.shape[1] / 800)
    if caption:
        _label(out, caption, (5, round(28 * scale)), scale, (255, 255, 255))
    if reasons:
        h, w = out.shape[:2]
        cv2.rectangle(out, (0, 0), (w - 1, h - 1), REVIEW, max(2, round(4 * scale)))
        _label(out, "review: " + ", ".join(REASONS[r] for r in reasons), (5, h - round(12 * scale)), scale, REVIEW)
    return out


def _label(image, text, origin, scale, colour):
    """Text with a dark halo, readable on any footage."""
    cv2.putText(image, text, origin, FONT, scale, (0, 0, 0), 2, cv2.LINE_AA)
    cv2.putText(image, text, origin, FONT, scale, colour, 1, cv2.LINE_AA)


def _scaled_pixels(pixels, sx, sy):
    """Pixel coordinates after resizing the image by ``sx``, ``sy`` (pixel-centre convention)."""
    return (pixels + 0.5) * np.array([sx, sy]) - 0.5


def contact_sheet(overlay, renderer, images, frames, cell_width=240):
    """Rows of ``frames`` × columns of cameras (BGR): each cell the view of :func:`draw_overlay` at
    ``cell_width``.  ``images[c][i]`` is camera c's picture of ``frames[i]``; ``renderer`` draws the
    model silhouettes (P×C×H×W) of poses at the rig's size."""
    frames = list(frames)
    silhouettes = renderer(overlay.poses[frames], overlay.bone_lengths)
    joints = overlay.joint_pixels(frames)
    cells = []
    for i, frame in enumerate(frames):
        row = []
        for c, camera in enumerate(overlay.rig):
            height = max(1, round(cell_width * camera.height / camera.width))
            sx, sy = cell_width / camera.width, height / camera.height
            picture = cv2.resize(np.asarray(images[c][i], np.uint8), (cell_width, height), interpolation=cv2.INTER_AREA)
            mask = cv2.resize(silhouettes[i, c, :camera.height, :camera.width].astype(np.uint8), (cell_width, height),
                              interpolation=cv2.INTER_NEAREST)
            row.append(draw_overlay(picture, mask, _scaled_pixels(joints[i, c], sx, sy), overlay.skeleton,
                                    overlay.caption(frame, with_frame=False), overlay.reasons(frame)))
        cells.append(row)
    return sheet(cells, [f"frame {f}" for f in frames], overlay.rig.names)


def write_overlay_videos(overlay, renderer, footage, out_dir, fps=30.0, progress=None):
    """One overlay video per camera (``<out_dir>/<camera>.mp4``, every frame of the track, drawn at
    the footage's size); ``footage`` maps a camera name to its :class:`~addon.tracking.footage.Footage`.
    Returns the paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {name: out_dir / f"{name}.mp4" for name in overlay.rig.names}
    with _writers(paths, overlay.rig, fps) as writers:
        streams = {name: footage[name].frames(0, overlay.frames) for name in overlay.rig.names}
        for frame in range(overlay.frames):
            silhouettes = renderer(overlay.poses[frame:frame + 1], overlay.bone_lengths)[0]
            joints = overlay.joint_pixels([frame])[0]
            for c, camera in enumerate(overlay.rig):
                picture = next(streams[camera.name], None)
                if picture is None:
                    raise InputError(f"the footage of camera {camera.name} ends before frame {frame}",
                                     source=footage[camera.name].path)
                writers[camera.name].write(draw_overlay(
                    picture, silhouettes[c, :camera.height, :camera.width], joints[c], overlay.skeleton,
                    overlay.caption(frame), overlay.reasons(frame)))
            if progress is not None:
                progress(frame + 1, overlay.frames)
    return paths


@contextmanager
def _writers(paths, rig, fps):
    """OpenCV video writers (mp4v) into temporary files, renamed when the ``with`` block succeeds."""
    with ExitStack() as stack:
        writers = {}
        for camera in rig:
            tmp = stack.enter_context(atomic_path(paths[camera.name]))
            writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (camera.width, camera.height))
            stack.callback(writer.release)
            if not writer.isOpened():
                raise InputError("OpenCV cannot write an mp4v video here", source=paths[camera.name])
            writers[camera.name] = writer
        yield writers


def footage_sources(folder, names):
    """Per camera the pictures to draw over: ``<folder>/<camera>/{composite,rgb,silhouette}`` (a synth or
    silhouettes folder), else the camera's video or image folder (:func:`addon.tracking.footage.match_footage`)."""
    from ..tracking.footage import Footage, match_footage

    folder = Path(folder)
    found = {}
    for name in names:
        kind = next((folder / name / k for k in FOOTAGE_KINDS if (folder / name / k).is_dir()), None)
        if kind is not None:
            found[name] = kind
    if len(found) < len(names):
        found = match_footage(folder, names) | found
    return {name: Footage.open(found[name]) for name in names}


def seen_rig(rig, footage):
    """``rig`` with each camera scaled to its footage's frame size."""
    return CameraRig([camera.scaled(*footage[camera.name].size) for camera in rig])


def sheet_frames(frames, every):
    """Every ``every``-th frame and the last one."""
    return sorted(set(range(0, frames, max(1, every))) | {frames - 1})


def footage_pictures(footage, names, frames):
    """``pictures[c][i]``: camera c's RGB frame ``frames[i]``."""
    return [[next(footage[name].frames(frame, 1)) for frame in frames] for name in names]


def track_skeleton(track):
    """The default skeleton, checked against the DOFs a track was written with."""
    from ..body.skeleton import default_skeleton

    skeleton = default_skeleton()
    dofs = [str(d) for d in track.get("dof_names", skeleton.dof_names)]
    if dofs != list(skeleton.dof_names):
        raise InputError("overlays draw tracks of the default skeleton; this track has other DOFs", source="track")
    return skeleton


def track_overlays(track, footage_dir, rig, truth=None, renderer="capsule", every=10, videos_dir=None, fps=30.0,
                   progress=None):
    """The contact sheet (BGR) of a loaded track over the pictures of ``footage_dir`` seen through
    ``rig`` (every ``every``-th frame × every camera) and, with ``videos_dir``, one overlay video per
    camera there (with ``contact_sheet.png``).  ``renderer``: ``"capsule"`` or ``"fast"`` (the body
    mesh).  Returns ``(sheet, {camera: video path})``."""
    from ..tracking.run import open_renderer

    skeleton = track_skeleton(track)
    footage = footage_sources(footage_dir, rig.names)
    frames = len(track["spread_mm"])
    short = [name for name, clip in footage.items() if clip.frame_count < frames]
    if short:
        raise InputError(f"the footage of camera(s) {', '.join(short)} has fewer than the track's {frames} frames",
                         source=footage_dir)
    seen = seen_rig(rig, footage)
    overlay = track_overlay(track, seen, skeleton, None if truth is None else truth.joint_positions)
    draw, _, release = open_renderer(renderer, skeleton, seen, overlay.bone_lengths)
    try:
        rows = sheet_frames(frames, every)
        image = contact_sheet(overlay, draw, footage_pictures(footage, seen.names, rows), rows)
        videos = {}
        if videos_dir is not None:
            videos = write_overlay_videos(overlay, draw, footage, videos_dir, fps, progress)
            with atomic_path(Path(videos_dir) / "contact_sheet.png") as tmp:
                cv2.imwrite(str(tmp), image)
    finally:
        release()
    return image, videos
