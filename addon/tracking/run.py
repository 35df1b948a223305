"""One tracking run: everything :func:`addon.tracking.track.track` needs, built once from plain inputs.

A :class:`TrackingRun` holds the rig, the views (silhouettes T×C×H×W), the renderer, the part
detector, the body (:class:`Body`: skeleton, bone lengths, the mesh the renderer draws), the first
pose and the settings (:class:`RunSettings`).  :func:`build_run` makes it from plain inputs; the
runner's ``track`` (files) and :class:`addon.blender.tracking.TrackJob` (the scene: the Track
operator, the demo) gather those inputs and call it, so only the adapters differ.  The helpers
below turn files into those inputs: :func:`read_rig` (a calibration or a synthetic take, scaled),
:func:`filter_config` (a preset or a TOML file), :func:`part_detector` (the skin or keypoint
detector of the detector-driven presets) and :func:`read_keypoints` (a keypoint file, issue 23: the
keypoint term, the keypoint detector, the first pose and recovery); the views come from
:mod:`addon.tracking.observations` and the first pose from :mod:`addon.body.pose_files`.
"""

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..body.errors import InputError

RENDERERS = ("capsule", "fast")
TRACKING_PIXELS = 640 * 480  # by default, larger images are tracked scaled down to this many pixels
DETECTORS = ("skin", "keypoints")  # part detectors of the detector-driven presets


@dataclass(frozen=True)
class MeshBackend:
    """A body-mesh render backend an adapter opened (Blender's Workbench): how to free it, and whether
    box renders are cropped from whole views (``crop_here`` of :class:`addon.tracking.likelihood.MeshRenderer`)."""

    backend: Any
    release: Callable[[], None]
    crop_here: bool = False


@dataclass
class Body:
    """The tracked body: skeleton, bone lengths (J,) and the mesh the renderer draws (``None`` for capsules)."""

    skeleton: Any
    bone_lengths: np.ndarray
    mesh: Any = None


@dataclass
class RunSettings:
    """The filter and how to run it: seed, first-frame length estimation, checkpoint folder, floor, recovery."""

    config: Any
    seed: int = 0
    estimate_lengths: bool = False
    estimate_shape: bool = False  # the widths (and with estimate_lengths the lengths) over the first frames
    out_dir: Path | None = None
    checkpoint_every: int = 10
    floor: float | None = 0.0  # the world's z = 0 (calibrations put the floor there); None: no floor term
    recovery: Any = None  # an addon.tracking.recovery.Recovery: re-initialise from the visual hull when lost
    keypoints: Any = None  # 2D keypoints per frame (read_keypoints): recovery from them, the keypoint term
    keypoint_weight: float = 0.0  # the keypoint term's weight (0: off; likelihood.KEYPOINT_WEIGHT is the default)


@dataclass
class TrackingRun:
    """Everything one tracking run needs; :meth:`track` runs the filter (no bpy), :meth:`close` frees
    the renderer.  The checkpoint ``<out_dir>/checkpoint.npz`` resumes a stopped run."""

    rig: Any
    silhouettes: Any
    renderer: Any
    detector: Any
    body: Body
    initial_pose: np.ndarray
    settings: RunSettings
    release: Callable[[], None] = field(default=lambda: None, repr=False)

    @property
    def frames(self):
        return len(self.silhouettes)

    @property
    def checkpoint(self):
        out_dir = self.settings.out_dir
        return None if out_dir is None else Path(out_dir) / "checkpoint.npz"

    def track(self, progress=None, should_stop=None):
        """Track every frame (``progress(done, total, result)``, ``should_stop()``: see
        :func:`addon.tracking.track.track`); returns the :class:`~addon.tracking.track.TrackResult`."""
        from .track import track

        settings = self.settings
        return track(self.silhouettes, self.body.skeleton, self.rig, self.renderer, self.initial_pose,
                     settings.config, bone_lengths=self.body.bone_lengths, seed=settings.seed,
                     estimate_lengths=settings.estimate_lengths, estimate_shape=settings.estimate_shape,
                     checkpoint=self.checkpoint,
                     checkpoint_every=settings.checkpoint_every, progress=progress, should_stop=should_stop,
                     detector=self.detector, recovery=settings.recovery,
                     likelihood_options=None if settings.floor is None else {"floor": settings.floor},
                     keypoints=settings.keypoints, keypoint_weight=settings.keypoint_weight)

    def write_fitted_body(self, result):
        """Write ``<out_dir>/body.npz``, the body a run with a fitted surface tracked with (the mesh baked
        at the result's lengths and widths, its surface moved): ``track --body``'s input for the
        subject's other takes.  Returns its path; None when no surface was fitted (or no out_dir)."""
        from ..body.tracker_body import save_body
        from .surface_fit import surface_mesh

        if result.surface is None or self.body.mesh is None or self.settings.out_dir is None:
            return None
        skeleton = self.body.skeleton
        mesh = surface_mesh(self.body.mesh, skeleton, result.bone_lengths, result.surface, result.widths)
        return save_body(Path(self.settings.out_dir) / "body.npz", skeleton, result.bone_lengths, mesh)

    def close(self):
        """Free the renderer (idempotent)."""
        release, self.release = self.release, (lambda: None)
        release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def read_rig(calibration=None, synth=None, width=None, units=None):
    """The cameras of a calibration file (its translations in ``units``, None: the format's) or of a
    synthetic take folder, scaled to image ``width``."""
    from ..body.calibration_io import read_calibration
    from .synth import read_take_rig

    rig = read_take_rig(synth) if synth else read_calibration(calibration, units=units)
    return scaled_rig(rig, width)


def default_tracking_width(rig, pixels=TRACKING_PIXELS):
    """The width to track ``rig``'s images at when the user gives none: their own while no camera has
    more than ``pixels`` (640×480's count: the thesis' resolution, where the benchmarks track best —
    below 320×240 tracking degrades), else scaled down to that count, aspect kept (1088×1920 portrait
    video → 417×736). Every camera is scaled to the one width (:func:`scaled_rig`), so in a rig of
    several sizes it is the largest width at which no camera has more than ``pixels``. None: no scaling."""
    width = int(min(np.sqrt(pixels * camera.width / camera.height) for camera in rig))
    if width >= max(camera.width for camera in rig):
        return None
    return max(16, width)


def scaled_rig(rig, width=None):
    """``rig`` with every camera scaled to image ``width`` (aspect kept); unchanged without one."""
    if not width:
        return rig
    return type(rig)([c.scaled(width, round(c.height * width / c.width)) for c in rig])


def filter_config(skeleton, preset_name="HPF+LocalOpt", evaluations=None, mirror_share=0.0, config_file=None,
                  velocity_share=0.0, widen_ratio=0.0, turn_share=0.0):
    """The :class:`~addon.tracking.filter.FilterConfig` of a TOML ``config_file``, else of a preset
    (``evaluations`` per frame, default the preset's) with the motion model, the widened search and
    the facing hypotheses of :func:`addon.tracking.presets.with_motion`."""
    from .presets import EVALUATIONS, load_config, preset, with_motion

    if config_file:
        return load_config(config_file, skeleton)
    return with_motion(preset(preset_name, skeleton, evaluations or EVALUATIONS, mirror_share), velocity_share,
                       widen_ratio, turn_share)


def read_keypoints(path, rig, frames=None):
    """A keypoint file (:mod:`addon.tracking.keypoint_io`) matched to ``rig``; with ``frames``, its first
    ``frames`` frames (an InputError naming the file when it holds fewer)."""
    from .keypoint_io import load_keypoints

    keypoints = load_keypoints(path, rig)
    if frames is not None and len(keypoints) < frames:
        raise InputError(f"holds {len(keypoints)} frames of keypoints for {frames} frames to track", source=path)
    return keypoints if frames is None else keypoints.window(0, frames)


def part_detector(config, rig, skin_model, footage=None, sources=None, frames=None, name="the preset", kind="skin",
                  keypoints=None):
    """The multi-view part detector of a detector-driven ``config`` (``None`` for the others) on the RGB
    ``footage`` folder (one folder or video per camera) or the per-camera ``sources``: ``kind`` "skin",
    the skin colour model ``skin_model`` (.npz path or model), or "keypoints", the given ``keypoints``
    (:func:`read_keypoints`) or else MediaPipe Pose on the footage (:mod:`addon.tracking.keypoints`,
    the optional extra); ``frames``: the silhouette frames it must cover."""
    from .detection import skin_part_detector
    from .keypoints import KeypointPartDetector, keypoint_part_detector

    if not config.detector_driven:
        return None
    if kind not in DETECTORS:
        raise InputError(f"unknown part detector {kind!r}; known: {', '.join(DETECTORS)}", source="track")
    if kind == "keypoints" and keypoints is not None:
        if frames is not None and len(keypoints) < frames:
            raise InputError(f"{len(keypoints)} keypoint frames for {frames} silhouette frames",
                             source=getattr(keypoints, "source", "keypoints"))
        return KeypointPartDetector(rig, keypoints)
    if kind == "skin" and skin_model is None:
        raise InputError(f"{name} is detector-driven and needs a skin colour model (.npz)", source="track")
    if footage is None and sources is None:
        raise InputError(f"{name} is detector-driven and needs RGB footage", source="track")
    if kind == "keypoints":
        detector = keypoint_part_detector(rig, footage, sources)
    else:
        detector = skin_part_detector(rig, skin_model, footage, sources)
    if frames is not None and len(detector.images) < frames:
        raise InputError(f"{len(detector.images)} RGB frames for {frames} silhouette frames",
                         source=footage or "the cameras' footage")
    return detector


def open_renderer(renderer, skeleton, rig, bone_lengths, workers=0, body_mesh=None):
    """``(renderer, mesh, release)``: limb capsules (``"capsule"``), the tracking body mesh at
    ``bone_lengths`` (or ``body_mesh``, a rigged character's) through the fast OpenGL backend
    (``"fast"``, ``workers`` extra processes), or through an adapter's :class:`MeshBackend`."""
    from ..body.body_mesh import tracking_body_mesh
    from .render import CapsuleRenderer, mesh_renderer

    if renderer == "capsule":
        return CapsuleRenderer(skeleton, rig), None, (lambda: None)
    if renderer == "fast":
        from .render import FastRenderer

        backend = FastRenderer(workers=workers)
        renderer = MeshBackend(backend, backend.release)
    if not isinstance(renderer, MeshBackend):
        raise InputError(f"unknown renderer {renderer!r} (one of: {', '.join(RENDERERS)})", source="track")
    mesh = tracking_body_mesh(skeleton, bone_lengths) if body_mesh is None else body_mesh
    return mesh_renderer(mesh, skeleton, rig, renderer.backend, crop_here=renderer.crop_here), mesh, renderer.release


def build_run(rig, silhouettes, skeleton, initial_pose, settings, bone_lengths=None, renderer="capsule", workers=0,
              detector=None, body_mesh=None):
    """A :class:`TrackingRun` from plain inputs: the rig and its silhouettes, the skeleton at
    ``bone_lengths`` (default: its own), the first pose, the :class:`RunSettings`, a renderer
    (:func:`open_renderer`) and an optional part detector (:func:`part_detector`)."""
    from .track import validate_initial_pose

    lengths = skeleton.default_lengths if bone_lengths is None else np.asarray(bone_lengths, dtype=float)
    initial_pose = validate_initial_pose(skeleton, initial_pose)
    if settings.out_dir is not None:
        Path(settings.out_dir).mkdir(parents=True, exist_ok=True)
    draw, mesh, release = open_renderer(renderer, skeleton, rig, lengths, workers, body_mesh)
    return TrackingRun(rig, silhouettes, draw, detector, Body(skeleton, lengths, mesh), initial_pose, settings,
                       release)
