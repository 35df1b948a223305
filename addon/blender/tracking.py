"""Tracking results on the user's armature: keyframes, per-joint spread, side files (thesis §3.7).

The pose sequence is baked in bulk (:func:`addon.blender.armature.bake_poses`); the per-joint
posterior spread (mm) is keyframed on the pose bones as the custom property
``articula_spread_mm`` (end sites: on their parent bone as ``articula_spread_mm_<joint>``), and
written with the joint positions as CSV/JSON beside the .blend.
"""

import numpy as np
from bpy_extras import anim_utils

from ..body.errors import InputError
from ..tracking.track import write_outputs
from .armature import bake_poses, body_model_from_armature

SPREAD_PROP = "articula_spread_mm"


def spread_properties(skeleton):
    """(bone name, property name) per joint: a bone's own property, or its parent bone's for end sites."""
    out = []
    for j, name in enumerate(skeleton.joint_names):
        if j in skeleton.bone_of_joint:
            out.append((name, SPREAD_PROP))
        else:
            out.append((skeleton.joint_names[skeleton.parents[j]], f"{SPREAD_PROP}_{name}"))
    return out


def bake_track(obj, result, frame_start=1, action_name=None):
    """Bake a :class:`~addon.tracking.track.TrackResult` on armature ``obj``; returns the action.

    Only the frames done are baked; the spread is keyed per frame on the pose-bone properties.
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
    obj["articula_track_unobserved_frames"] = [int(frame_start + t) for t in np.flatnonzero(~result.observed[:done])]
    obj["articula_track_bimodal_frames"] = [int(frame_start + t) for t in np.flatnonzero(result.bimodal[:done])]
    return action


def export_track(obj, result, out_dir, fps=30.0):
    """Side files of a track (joints CSV/JSON, spread CSV, summary, arrays) for armature ``obj``."""
    skeleton, _ = body_model_from_armature(obj)
    return write_outputs(result, skeleton, out_dir, fps=fps)


def blend_views(scene, rig):
    """Silhouettes T×C×H×W from the footage folders stored on the scene's cameras.

    A camera's folder (``articula_footage``, set by :func:`addon.blender.footage.attach_footage`)
    named ``silhouette`` holds masks; any other (composite, RGB footage) is background-subtracted
    against ``background.png`` beside it (the running Gaussian average), or by MOG2 without a plate.
    """
    from pathlib import Path

    from ..tracking.observations import load_views
    from .footage import FOOTAGE_PROPERTY

    folders, plates = {}, {}
    for camera in rig:
        obj = scene.objects.get(camera.name)
        if obj is None or FOOTAGE_PROPERTY not in obj:
            raise InputError("the camera has no footage (attach it, or give --silhouettes/--footage)",
                             source=camera.name)
        folder = Path(obj[FOOTAGE_PROPERTY])
        silhouettes = folder.parent / "silhouette"
        folders[camera.name] = folder if folder.name == "silhouette" else silhouettes if silhouettes.is_dir() else folder
        plates[camera.name] = folder.parent / "background.png"
    if all(f.name == "silhouette" for f in folders.values()):
        return load_views(folders, rig)
    if all(p.exists() for p in plates.values()):
        return load_views(folders, rig, plates, "gaussian")
    return load_views(folders, rig, None, "mog2")


def scene_inputs(scene, armature, silhouettes_dir=None, renderer="capsule"):
    """Everything :func:`addon.tracking.track.track` needs from a scene: silhouettes (from
    ``silhouettes_dir``/<camera>/ or the cameras' footage), the body model and first pose of
    ``armature``, the cameras, and a renderer with its release function."""
    from pathlib import Path

    from ..body.body_mesh import default_body_mesh
    from ..tracking.likelihood import CapsuleRenderer, mesh_renderer
    from ..tracking.observations import load_views
    from .armature import read_pose
    from .cameras import rig_from_blender

    skeleton, lengths = body_model_from_armature(armature)
    rig = rig_from_blender(scene)
    if silhouettes_dir:
        root = Path(silhouettes_dir)
        folders = {n: root / n / "silhouette" if (root / n / "silhouette").is_dir() else root / n for n in rig.names}
        silhouettes = load_views(folders, rig)
    else:
        silhouettes = blend_views(scene, rig)
    if renderer == "capsule":
        draw, release = CapsuleRenderer(skeleton, rig), (lambda: None)
    else:
        from ..tracking.render import FastRenderer

        backend = FastRenderer()
        draw, release = mesh_renderer(default_body_mesh(skeleton, lengths), skeleton, rig, backend), backend.release
    return {"silhouettes": silhouettes, "skeleton": skeleton, "rig": rig, "renderer": draw,
            "initial_pose": read_pose(armature), "bone_lengths": lengths}, release
