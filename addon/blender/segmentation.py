"""Behaviour segmentation in Blender: features from an armature's action, behaviours on the timeline.

Timeline markers and NLA strips carry no colour in Blender 5.0's Python API, so behaviours are
colour-coded as muted colour strips in the Video Sequencer (one channel, one strip per
interval, ``color`` and ``color_tag`` per behaviour); muted strips never replace the 3D render.
Markers (``<prefix><behaviour>``) and an NLA track on the armature carry the same intervals.
"""

import bpy
import numpy as np
from bpy_extras import anim_utils
from scipy.spatial.transform import Rotation

from ..body.errors import InputError, Stopped
from ..segmentation.motion import BodyMotion
from ..segmentation.pipeline import segment_motion
from . import armature, timeline
from .commands import scene_fps

MARKER_PREFIX = "Behaviour "
NLA_TRACK = "Articula behaviours"
SEQUENCER_CHANNEL = 32
PALETTE = ((0.90, 0.30, 0.24), (0.20, 0.60, 0.86), (0.18, 0.80, 0.44), (0.95, 0.77, 0.06), (0.61, 0.35, 0.71),
           (0.90, 0.49, 0.13), (0.10, 0.74, 0.61), (0.93, 0.44, 0.63), (0.52, 0.55, 0.55))
COLOR_TAGS = tuple(f"COLOR_0{i}" for i in range(1, 10))


def behaviour_colour(index):
    """RGB colour and sequencer colour tag of behaviour ``index`` (0-based; the palette cycles)."""
    return PALETTE[index % len(PALETTE)], COLOR_TAGS[index % len(COLOR_TAGS)]


def _channel_values(fcurves, data_path, count, frames, default):
    values = np.tile(np.asarray(default, dtype=float), (len(frames), 1))
    for index in range(count):
        fcurve = fcurves.find(data_path, index=index)
        if fcurve is not None:
            values[:, index] = [fcurve.evaluate(f) for f in frames]
    return values


def action_body_motion(obj, fps, action=None, frame_range=None):
    """The armature's poses over ``frame_range`` (first, last) of its action as a :class:`BodyMotion`
    at ``fps``, and the first frame: the same body model a file is retargeted onto."""
    skeleton, lengths = armature.body_model_from_armature(obj)
    data = obj.animation_data
    action = action or (data.action if data else None)
    if action is None:
        raise InputError("the armature has no action to segment", source=obj.name, where="animation")
    slot = data.action_slot if data and data.action == action and data.action_slot else action.slots[0]
    channelbag = anim_utils.action_get_channelbag_for_slot(action, slot)
    if channelbag is None:
        raise InputError("the action has no animation for this armature", source=action.name, where="slot")
    first, last = frame_range or (int(action.frame_range[0]), int(action.frame_range[1]))
    frames = np.arange(first, last + 1, dtype=float)
    basis = np.broadcast_to(np.eye(4), (len(frames), len(skeleton.bone_names), 4, 4)).copy()
    for b, name in enumerate(skeleton.bone_names):
        path = f'pose.bones["{name}"]'
        quat = _channel_values(channelbag.fcurves, f"{path}.rotation_quaternion", 4, frames, (1, 0, 0, 0))
        basis[:, b, :3, :3] = Rotation.from_quat(quat[:, [1, 2, 3, 0]]).as_matrix()
        basis[:, b, :3, 3] = _channel_values(channelbag.fcurves, f"{path}.location", 3, frames, (0, 0, 0))
    G = armature._model_transforms(skeleton, armature.rest_matrices(obj, skeleton), basis,
                                   armature.standing_offset(skeleton, lengths))
    world = np.broadcast_to(np.eye(3), (len(frames), skeleton.n_joints, 3, 3)).copy()
    world[:, skeleton.bone_joints] = G[:, :, :3, :3]
    poses = skeleton.pose_from_world_rotations(G[:, 0, :3, 3], world)
    return BodyMotion(skeleton, poses, lengths, fps, obj.name), first


def write_colour_strips(scene, intervals, frame_start=1, channel=SEQUENCER_CHANNEL):
    """Muted, colour-coded sequencer strips (one per interval) on ``channel``, replacing its strips."""
    editor = scene.sequence_editor or scene.sequence_editor_create()
    for strip in [s for s in editor.strips if s.channel == channel]:
        editor.strips.remove(strip)
    names = list(dict.fromkeys(iv.label for iv in intervals))
    strips = []
    for iv in intervals:
        colour, tag = behaviour_colour(names.index(iv.label))
        strip = editor.strips.new_effect(name=iv.label, type="COLOR", channel=channel,
                                         frame_start=frame_start + iv.start, length=iv.end - iv.start)
        strip.color = colour
        strip.color_tag = tag
        strip.mute = True
        strips.append(strip)
    editor.channels[channel].name = "Behaviours"
    return strips


def show_behaviours(scene, obj, intervals, frame_start=1, action=None):
    """Behaviours as markers, an NLA track on ``obj`` and colour strips; returns what was made."""
    markers = timeline.write_markers(scene, intervals, frame_start=frame_start, prefix=MARKER_PREFIX)
    strips = timeline.write_nla_strips(obj, intervals, NLA_TRACK, frame_start=frame_start, action=action)
    colours = write_colour_strips(scene, intervals, frame_start=frame_start)
    return {"markers": markers, "nla_strips": strips, "colour_strips": colours}


class SegmentJob:
    """Segmentation of an armature's motion split where Blender allows: :meth:`__init__` reads the
    motion (main thread: ``source``, the motion baked on ``obj`` from frame 1, or else the action read
    back as poses), :meth:`run` clusters it (any thread; no bpy; ``None`` once ``should_stop()`` is
    True, checked between the HDP runs), :meth:`finish` puts the behaviours on the timeline (main
    thread).  A stopped run leaves the scene as it was."""

    def __init__(self, obj, metric=None, settings=None, scene=None, frame_range=None, source=None):
        self.obj, self.metric, self.settings = obj, metric, settings
        self.scene = scene or bpy.context.scene
        self.action = obj.animation_data.action if obj.animation_data else None
        self.first = 1
        if source is None:
            source, self.first = action_body_motion(obj, scene_fps(self.scene),
                                                    self.action, frame_range)
        self.source = source

    def run(self, progress=None, should_stop=None):
        """``(per_frame_labels, intervals, segmentation)``, or ``None`` when stopped; ``progress(fraction,
        message)`` between the stages."""
        report = progress or (lambda fraction, message: None)
        report(0.3, "clustering")
        try:
            return segment_motion(self.source, metric=self.metric, settings=self.settings, source_name=self.obj.name,
                                  should_stop=should_stop)
        except Stopped:
            return None

    def finish(self, segmented):
        """Show the behaviours (markers, NLA track, colour strips; undone if that fails); returns ``segmented``."""
        from .commands import rollback

        with rollback():
            show_behaviours(self.scene, self.obj, segmented[1], frame_start=self.first, action=self.action)
        return segmented


def segment_armature(obj, metric=None, settings=None, scene=None, frame_range=None, progress=None, source=None):
    """Segment a motion into behaviours and put them on the armature's timeline.

    The motion is ``source`` (the :class:`BodyMotion` or retargeted motion baked on ``obj`` from
    frame 1, exact where the action's float keys are not) or else the armature's action, read
    back as poses; either way the
    features come from :func:`segment_motion`'s one feature path.  Returns ``(per_frame_labels,
    intervals, segmentation)``; ``progress(fraction, message)`` is called between the stages.
    """
    report = progress or (lambda fraction, message: None)
    report(0.0, "reading the action")
    job = SegmentJob(obj, metric, settings, scene, frame_range, source)
    segmented = job.run(progress=report)
    report(0.9, f"{segmented[2].n_behaviours} behaviours: writing markers and strips")
    job.finish(segmented)
    report(1.0, "done")
    return segmented
