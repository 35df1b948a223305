"""Blender side of action recognition: features from an armature's action, results as timeline
markers and NLA strips, training intervals read back from markers or strips.

Frames: interval index 0 is the scene frame ``frame_start`` (the first analysed frame).
"""

import bpy
import numpy as np

from ..body.errors import InputError
from ..recognition import pipeline
from ..recognition.features import FeatureSpec
from ..recognition.models import load_recogniser, save_recogniser
from ..recognition.timeline import recognise
from .armature import body_model_from_armature, read_pose
from .commands import scene_fps
from .timeline import read_markers, read_nla_strips, write_markers, write_nla_strips

MARKER_PREFIX = "action:"
TRACK_NAME = "Articula actions"


def armature_poses(obj, scene, frame_start=None, frame_end=None, progress=None):
    """Pose vectors (T×D) of an Articula armature over scene frames [frame_start, frame_end]."""
    if obj is None or obj.type != "ARMATURE":
        raise InputError("select an Articula armature", source=getattr(obj, "name", "selection"))
    first = scene.frame_start if frame_start is None else frame_start
    last = scene.frame_end if frame_end is None else frame_end
    if last < first:
        raise InputError(f"empty frame range {first}–{last}", source=scene.name)
    current = scene.frame_current
    poses = []
    try:
        for frame in range(first, last + 1):
            scene.frame_set(frame)
            poses.append(read_pose(obj))
            if progress is not None:
                progress((frame - first + 1) / (last - first + 1))
    finally:
        scene.frame_set(current)
    return np.array(poses)


def armature_features(obj, scene, spec=FeatureSpec(), frame_start=None, frame_end=None, progress=None):
    """(values T×Ξ, names, groups) of the armature's motion over the frame range."""
    skeleton, lengths = body_model_from_armature(obj)
    poses = armature_poses(obj, scene, frame_start, frame_end, progress)
    return pipeline.poses_features(poses, skeleton, spec, lengths)


def training_intervals(scene, obj, source="markers", prefix=MARKER_PREFIX, track_name=TRACK_NAME):
    """Labelled intervals drawn in Blender: markers ``prefix<label>`` (each to the next) or NLA strips."""
    if source == "markers":
        return read_markers(scene, prefix=prefix)
    if source == "strips":
        return read_nla_strips(obj, track_name, frame_start=scene.frame_start)
    raise InputError(f"source must be 'markers' or 'strips' (got {source!r})", source="training intervals")


def train_from_timeline(scene, obj, model_path, method="forest", spec=FeatureSpec(), source="markers",
                        progress=None, augment=0, seed=0, noise=None, **options):
    """Train a recogniser from the armature's motion and its labelled intervals; writes ``model_path``.

    ``augment``: also train on that many copies of the motion with tracker-like noise
    (:func:`~addon.recognition.pipeline.tracker_like_copies`; ``noise``: their
    :class:`~addon.recognition.datasets.TrackerNoise`, default its defaults), so that the model labels tracked motion.
    """
    skeleton, lengths = body_model_from_armature(obj)
    poses = armature_poses(obj, scene, progress=progress)
    labels = np.full(len(poses), "", dtype=object)
    for iv in training_intervals(scene, obj, source):
        labels[max(iv.start, 0):min(iv.end, len(poses))] = iv.label
    fps = scene_fps(scene)
    takes, names, groups = [], None, None
    for take, take_labels in pipeline.tracker_like_copies(poses, labels.astype(str), fps, augment, seed,
                                                                    noise):
        values, names, groups = pipeline.poses_features(take, skeleton, spec, lengths)
        takes.append((values, take_labels))
    take_names = [f"{obj.name} in {scene.name}"] + [f"{obj.name} in {scene.name}, noisy copy {c}"
                                                     for c in range(1, len(takes))]
    segments, segment_labels, sources = pipeline.training_segments(takes, names=take_names)
    classifier, settings = pipeline.train(segments, segment_labels, names, groups, method, spec, fps,
                                          sources=sources, seed=seed, **options)
    save_recogniser(model_path, classifier, settings)
    return classifier, settings


def write_recognition(scene, obj, intervals, prefix=MARKER_PREFIX, track_name=TRACK_NAME):
    """Intervals as markers ``prefix<label>`` and as strips of an NLA track named by action."""
    markers = write_markers(scene, intervals, frame_start=scene.frame_start, prefix=prefix)
    strips = []
    if obj.animation_data is not None and obj.animation_data.action is not None:
        strips = write_nla_strips(obj, intervals, track_name, frame_start=scene.frame_start)
    return markers, strips


class RecogniseJob:
    """Recognition of an armature's motion split where Blender allows: :meth:`__init__` reads the model
    and the motion's features (main thread), :meth:`run` labels them (any thread; no bpy; ``None`` once
    ``should_stop()`` is True), :meth:`finish` writes the intervals as markers and strips (main thread).
    A stopped run leaves the scene as it was."""

    def __init__(self, scene, obj, model_path, min_seconds=0.5, progress=None):
        self.scene, self.obj = scene, obj
        self.classifier, self.settings = load_recogniser(model_path)
        settings = self.settings
        spec = FeatureSpec.from_dict(settings["spec"]) if settings.get("spec") else FeatureSpec()
        values, names, _ = armature_features(obj, scene, spec, progress=progress)
        self.fps = scene_fps(scene)
        self.values = pipeline.resample(pipeline.select(values, names, settings, obj.name), self.fps, settings["fps"])
        self.min_frames = min_seconds * settings["fps"]

    def run(self, progress=None, should_stop=None):
        """The recognised intervals in scene frames, or ``None`` when stopped."""
        stop = should_stop or (lambda: False)
        if stop():
            return None
        intervals, _ = recognise(self.classifier, self.values, window=self.settings.get("window"),
                                 min_frames=self.min_frames)
        if progress is not None:
            progress(1.0)
        if stop():
            return None
        scale = self.fps / self.settings["fps"]
        return [type(iv)(iv.label, int(round(iv.start * scale)), int(round(iv.end * scale)), iv.confidence)
                for iv in intervals if round(iv.end * scale) > round(iv.start * scale)]

    def finish(self, intervals):
        """Write the intervals on the timeline (undone if that fails); returns them."""
        from .commands import rollback

        with rollback():
            write_recognition(self.scene, self.obj, intervals)
        return intervals


def recognise_armature(scene, obj, model_path, min_seconds=0.5, progress=None):
    """Label the armature's motion with a saved recogniser; writes markers and strips, returns intervals."""
    job = RecogniseJob(scene, obj, model_path, min_seconds, progress)
    return job.finish(job.run())


def import_and_label(motion_path, intervals, blend_path, skeleton_path=None, fps=None):
    """Import a motion on a new armature (``.npz`` poses or BVH/AMC), label it, save a .blend."""
    from pathlib import Path

    from ..body.skeleton import default_skeleton
    from . import commands
    from .armature import bake_poses, create_armature

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    if Path(motion_path).suffix.lower() == ".npz":
        with np.load(motion_path, allow_pickle=False) as data:
            if "poses" not in data:
                raise InputError("only pose archives can be shown on an armature", source=motion_path)
            poses = data["poses"]
            lengths = data["bone_lengths"] if "bone_lengths" in data else None
        obj = create_armature(default_skeleton(), lengths, name=Path(motion_path).stem, collection=scene.collection)
        bake_poses(obj, poses, frame_start=1)
        scene.frame_start, scene.frame_end = 1, len(poses)
    else:
        obj, _, _ = commands.import_motion(motion_path, skeleton_path=skeleton_path, fps=fps, with_mesh=False,
                                           scene=scene)
    write_recognition(scene, obj, intervals)
    return commands.save_blend(blend_path)
