"""Tracking in the scene: the run's inputs taken from the scene (:func:`scene_run`, :class:`TrackJob`),
and the results on the user's armature: keyframes, per-joint spread, bone colours, review flags,
side files (thesis §3.7).

:func:`scene_run` gathers the cameras, the footage attached to them, the armature's body model and
pose, and builds the :class:`addon.tracking.run.TrackingRun` with the builders the runner's
``track`` uses; only where the inputs come from differs.

The pose sequence is baked in bulk (:func:`addon.blender.armature.bake_poses`); the per-joint
posterior spread (mm) is keyframed on the pose bones as the custom property
``articula_spread_mm`` (end sites: on their parent bone as ``articula_spread_mm_<joint>``), and
written with the joint positions as CSV/JSON beside the .blend.  Each bone shows the spread of its
tail joint (the end its rotation places) as a keyframed custom bone colour on a heat scale
(:func:`colour_uncertainty`), so the colours follow the current frame without the add-on.  The
frames flagged for review (:mod:`addon.tracking.review`) are stored on the armature object as
lists of scene frames (``articula_track_<reason>_frames``), saved with the .blend.
"""

import bpy
import numpy as np
from bpy_extras import anim_utils

from ..body.errors import InputError
from ..tracking.likelihood import KEYPOINT_WEIGHT
from ..tracking.review import REASONS, heat_colours, track_flags
from ..tracking.track import write_outputs
from .armature import bake_poses, body_model_from_armature
from .footage import show_fit

SPREAD_PROP = "articula_spread_mm"
REVIEW_PROP = "articula_track_{}_frames"
RANGE_PROP = "articula_uncertainty_range_mm"
DEFAULT_RANGE_MM = (10.0, 100.0)
COLOUR_SETS = (("normal", 0.0), ("select", 0.35), ("active", 0.6))  # colour set, share of white mixed in


def spread_properties(skeleton):
    """(bone name, property name) per joint: a bone's own property, or its parent bone's for end sites."""
    out = []
    for j, name in enumerate(skeleton.joint_names):
        if j in skeleton.bone_of_joint:
            out.append((name, SPREAD_PROP))
        else:
            out.append((skeleton.joint_names[skeleton.parents[j]], f"{SPREAD_PROP}_{name}"))
    return out


def _channelbag(obj):
    data = obj.animation_data
    if data is None or data.action is None or data.action_slot is None:
        return None
    return anim_utils.action_get_channelbag_for_slot(data.action, data.action_slot)


def bake_track(obj, result, frame_start=1, action_name=None, uncertainty_range=DEFAULT_RANGE_MM):
    """Bake a :class:`~addon.tracking.track.TrackResult` on armature ``obj``; returns the action.

    Only the frames done are baked; the spread is keyed per frame on the pose-bone properties,
    the bones coloured by it (``uncertainty_range`` mm: blue to red; ``None``: no colours) and the
    review flags stored on the object.
    """
    skeleton, _ = body_model_from_armature(obj)
    if result.poses.shape[1] != skeleton.n_dofs:
        raise InputError(f"the track has {result.poses.shape[1]} DOFs, the armature's body model {skeleton.n_dofs}",
                         source=obj.name)
    done = result.frames
    action = bake_poses(obj, result.poses[:done], frame_start=frame_start,
                        action_name=action_name or f"{obj.name} track", bone_lengths=result.bone_lengths)
    channelbag = anim_utils.action_ensure_channelbag_for_slot(action, obj.animation_data.action_slot)
    frames = frame_start + np.arange(done, dtype=float)
    for j, (bone, prop) in enumerate(spread_properties(skeleton)):
        obj.pose.bones[bone][prop] = float(result.spread_mm[:done, j].mean())
        fcurve = channelbag.fcurves.new(f'pose.bones["{bone}"]["{prop}"]', group_name=bone)
        fcurve.keyframe_points.add(done)
        fcurve.keyframe_points.foreach_set("co", np.column_stack([frames, result.spread_mm[:done, j]]).ravel())
        fcurve.update()
    flags = track_flags(result)
    for reason, indices in flags.items():
        obj[REVIEW_PROP.format(reason)] = [int(frame_start + t) for t in indices]
    if uncertainty_range is not None:
        colour_uncertainty(obj, *uncertainty_range)
    return action


def review_list(obj):
    """The frames flagged for review on a tracked armature: sorted ``[(scene frame, [reasons])]``."""
    flagged = {}
    for reason in REASONS:
        for frame in obj.get(REVIEW_PROP.format(reason), ()) if obj is not None else ():
            flagged.setdefault(int(frame), []).append(reason)
    return sorted(flagged.items())


def is_tracked(obj):
    """Whether ``obj`` is an armature with a baked track (spread keyframes in its active action)."""
    if obj is None or obj.type != "ARMATURE":
        return False
    channelbag = _channelbag(obj)
    return channelbag is not None and any(f'"]["{SPREAD_PROP}' in c.data_path for c in channelbag.fcurves)


def _colour_paths(bone):
    return [f'pose.bones["{bone}"].color.custom.{name}' for name, _ in COLOUR_SETS]


def clear_uncertainty_colours(obj):
    """Remove the spread colours of a tracked armature: colour keyframes gone, bones back to the default colours."""
    skeleton, _ = body_model_from_armature(obj)
    channelbag = _channelbag(obj)
    for name in skeleton.bone_names:
        obj.pose.bones[name].color.palette = "DEFAULT"
        if channelbag is not None:
            for path in _colour_paths(name):
                for index in range(3):
                    fcurve = channelbag.fcurves.find(path, index=index)
                    if fcurve is not None:
                        channelbag.fcurves.remove(fcurve)
    if RANGE_PROP in obj:
        del obj[RANGE_PROP]


def colour_uncertainty(obj, low_mm=DEFAULT_RANGE_MM[0], high_mm=DEFAULT_RANGE_MM[1]):
    """Key every bone's custom colour (normal, select, active) per frame from the spread keyframes of
    its tail joint on the heat scale of :func:`addon.tracking.review.heat_colours` (``low_mm`` blue,
    ``high_mm`` red); replaces earlier colour keys.  Returns the number of frames coloured."""
    if high_mm <= low_mm:
        raise InputError(f"the uncertainty range needs low < high (got {low_mm:g}–{high_mm:g} mm)", source=obj.name)
    if not is_tracked(obj):
        raise InputError("the armature has no tracked spread to colour (track it first)", source=obj.name)
    clear_uncertainty_colours(obj)
    skeleton, _ = body_model_from_armature(obj)
    channelbag = _channelbag(obj)
    spread_curves = {joint: channelbag.fcurves.find(f'pose.bones["{bone}"]["{prop}"]')
                     for joint, (bone, prop) in zip(skeleton.joint_names, spread_properties(skeleton))}
    linear = _interpolation("LINEAR")
    frames = 0
    for j in skeleton.bone_joints:
        name, tail = skeleton.joint_names[j], skeleton.joint_names[skeleton.children[j][0]]
        source = spread_curves[tail]
        if source is None:
            continue
        keys = np.empty(2 * len(source.keyframe_points))
        source.keyframe_points.foreach_get("co", keys)
        keys = keys.reshape(-1, 2)
        colours = heat_colours(keys[:, 1], low_mm, high_mm)
        for (_, white), path in zip(COLOUR_SETS, _colour_paths(name)):
            mixed = colours + white * (1.0 - colours)
            for index in range(3):
                fcurve = channelbag.fcurves.new(path, index=index, group_name=name)
                fcurve.keyframe_points.add(len(keys))
                fcurve.keyframe_points.foreach_set("co", np.column_stack([keys[:, 0], mixed[:, index]]).ravel())
                fcurve.keyframe_points.foreach_set("interpolation", np.full(len(keys), linear, dtype=np.int32))
                fcurve.update()
        obj.pose.bones[name].color.palette = "CUSTOM"
        frames = max(frames, len(keys))
    obj.data.show_bone_colors = True
    obj[RANGE_PROP] = [float(low_mm), float(high_mm)]
    return frames


def _interpolation(name):
    return bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items[name].value


def export_track(obj, result, out_dir, fps=30.0):
    """Side files of a track (joints CSV/JSON, spread CSV, summary, arrays) for armature ``obj``."""
    skeleton, _ = body_model_from_armature(obj)
    return write_outputs(result, skeleton, out_dir, fps=fps)


def save_track_blend(path, result, skeleton, armature=None, frame_start=1, fps=None, name="Articula Track"):
    """Bake ``result`` on ``armature`` (or on a new armature ``name`` of the result's bone lengths) and
    save the open file as ``path``; ``fps`` also sets the scene's frame range.  Returns (armature, path)."""
    from . import commands
    from .armature import create_armature

    obj = armature or create_armature(skeleton, result.bone_lengths, name=name)
    bake_track(obj, result, frame_start=frame_start)
    if fps is not None:
        commands.set_frame_range(bpy.context.scene, result.frames, fps)
    return obj, commands.save_blend(path)


def attached_footage(scene, rig, needed_by="tracking", kind="footage"):
    """Camera name → the footage folder attached to each camera of ``rig`` (``articula_footage``, set
    by :func:`addon.blender.footage.attach_footage`); InputError naming a camera without one."""
    from pathlib import Path

    from .footage import FOOTAGE_PROPERTY

    folders = {}
    for camera in rig:
        obj = scene.objects.get(camera.name)
        if obj is None or FOOTAGE_PROPERTY not in obj:
            raise InputError(f"{needed_by} needs {kind}: the camera has none attached (attach it, or choose a "
                             f"folder of {kind})", source=camera.name)
        folders[camera.name] = Path(obj[FOOTAGE_PROPERTY])
    return folders


def scene_views(scene, rig):
    """Silhouettes T×C×H×W of the footage attached to the scene's cameras
    (:func:`addon.tracking.observations.attached_footage_views`), read at the cameras' calibrated
    size and resized to ``rig``'s (the same cameras, perhaps at a tracking width)."""
    from ..tracking.observations import attached_footage_views, scaled_views
    from .cameras import rig_from_blender

    scene_rig = rig_from_blender(scene)
    in_scene = dict(zip(scene_rig.names, scene_rig))
    calibrated = type(rig)([in_scene.get(camera.name, camera) for camera in rig])  # absent: named by attached_footage
    return scaled_views(attached_footage_views(attached_footage(scene, calibrated), calibrated), calibrated, rig)


def synthetic_take_of_cameras(scene):
    """The synthetic take folder (with ``ground_truth.json``) whose footage the scene's cameras show, or None."""
    from pathlib import Path

    from .footage import FOOTAGE_PROPERTY

    for obj in scene.objects:
        if obj.type == "CAMERA" and FOOTAGE_PROPERTY in obj:
            take = Path(obj[FOOTAGE_PROPERTY]).parent.parent
            if (take / "ground_truth.json").is_file():
                return take
    return None


def scene_run(scene, armature, out_dir, silhouettes_dir=None, renderer="capsule", preset_name="HPF+LocalOpt",
              evaluations=3500, seed=0, estimate_lengths=False, skin_model=None, rgb_dir=None, keypoints_file=None,
              keypoint_weight=KEYPOINT_WEIGHT, estimate_shape=False):
    """The :class:`~addon.tracking.run.TrackingRun` of a scene, through the builders the runner's
    ``track`` uses: the scene's cameras (at the default tracking width of images over 640×480's
    pixel count, :func:`addon.tracking.run.default_tracking_width`); the silhouettes of ``silhouettes_dir``/<camera>/ or of the
    cameras' footage; the body model and first pose of ``armature``; for a detector-driven preset the
    skin colour model ``skin_model`` on the RGB footage ``rgb_dir``/<camera> or the cameras' own; with
    ``keypoints_file`` (a keypoint file, as ``track --keypoints``) the keypoint term at ``keypoint_weight``
    and recovery from the keypoints; ``estimate_shape`` fits the body to the subject first (as ``track
    --estimate-shape``)."""
    from ..tracking.observations import attached_rgb_footage, silhouette_views
    from ..tracking.recovery import Recovery
    from ..tracking.run import (
        RunSettings,
        build_run,
        default_tracking_width,
        filter_config,
        part_detector,
        read_keypoints,
        scaled_rig,
    )
    from .armature import read_pose
    from .cameras import rig_from_blender

    skeleton, lengths = body_model_from_armature(armature)
    calibrated = rig_from_blender(scene)
    rig = scaled_rig(calibrated, default_tracking_width(calibrated))  # as the runner's track without --width
    silhouettes = silhouette_views(silhouettes_dir, rig) if silhouettes_dir else scene_views(scene, rig)
    config = filter_config(skeleton, preset_name, evaluations)
    detector = None
    if config.detector_driven:
        if not skin_model:
            raise InputError(f"{preset_name} is detector-driven and needs a skin colour model (.npz): train one with "
                             "Train Skin Colour (or the train-skin command) and choose it", source="track")
        sources = None
        if not rgb_dir:
            sources = attached_rgb_footage(attached_footage(scene, rig, preset_name, "RGB footage"), rig, preset_name)
        detector = part_detector(config, rig, skin_model, rgb_dir, sources, len(silhouettes), preset_name)
    keypoints = read_keypoints(keypoints_file, rig, len(silhouettes)) if keypoints_file else None
    settings = RunSettings(config, seed=seed, estimate_lengths=estimate_lengths, estimate_shape=estimate_shape,
                           out_dir=out_dir,
                           recovery=Recovery() if len(rig) >= 3 else None,  # as the runner's track
                           keypoints=keypoints, keypoint_weight=keypoint_weight if keypoints is not None else 0.0)
    return build_run(rig, silhouettes, skeleton, read_pose(armature), settings, bone_lengths=lengths,
                     renderer=renderer, detector=detector)


class TrackJob:
    """One tracking run of a scene, split where Blender allows: :meth:`__init__` builds the
    :class:`~addon.tracking.run.TrackingRun` from the scene (main thread, :func:`scene_run`),
    :meth:`run` is the pure filter (any thread; no bpy), and :meth:`finish` applies a complete result
    to the armature (shown in front of the cameras' footage) and writes the side files (main thread).

    A stopped run (``should_stop``) changes nothing in the scene: its frames stay in the
    checkpoint ``<out_dir>/checkpoint.npz``, and the next job with the same inputs resumes there.
    ``inputs`` are the keywords of :func:`scene_run`.
    """

    def __init__(self, scene, armature, out_dir, **inputs):
        from pathlib import Path

        from .commands import scene_fps

        self.armature, self.frame_start = armature, scene.frame_start
        self.fps = scene_fps(scene)
        self.out_dir = Path(out_dir)
        self.tracking = scene_run(scene, armature, self.out_dir, **inputs)
        self.frames = self.tracking.frames

    def run(self, progress=None, should_stop=None):
        """Track every frame (``progress(done, total, result)`` after each; ``should_stop()`` True
        stops after the current one); returns the :class:`~addon.tracking.track.TrackResult`."""
        with self.tracking:
            return self.tracking.track(progress=progress, should_stop=should_stop)

    def release(self):
        """Free the renderer (idempotent)."""
        self.tracking.close()

    def finish(self, result, uncertainty_range=DEFAULT_RANGE_MM):
        """Bake a complete result on the armature and write the side files; returns the action, or
        ``None`` for a stopped (incomplete) result, which leaves the scene untouched."""
        if not result.complete:
            return None
        action = bake_track(self.armature, result, frame_start=self.frame_start, uncertainty_range=uncertainty_range)
        export_track(self.armature, result, self.out_dir, fps=self.fps)
        self.tracking.write_fitted_body(result)  # as track --estimate-shape with a mesh: for the subject's other takes
        show_fit(self.armature)
        return action
