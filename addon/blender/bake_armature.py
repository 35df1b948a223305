"""Bake body-model motion onto an armature the user already has (its own bones, rest and rolls).

The rig's rest is read into a :class:`~addon.body.rig_retarget.TargetRig`, its bones matched to a
map (:func:`addon.body.bone_maps.match_bone_map`; a user map from a file, the armature's
``articula_bone_map`` custom property or the text block ``Articula Bone Map`` laid over it), the
motion retargeted in numpy, and the keys written in bulk (one new action, channelbag F-curves,
``keyframe_points.add`` + ``foreach_set``), each bone in its own rotation mode.

On a generated Rigify rig (its FK controls present) the keys go on the controls by default: the
limbs switched to FK (``IK_FK`` 1.0, keyed), torso, chest, neck, head, shoulders and the FK limb
controls solved against Blender's own evaluation of the rig
(:func:`addon.body.rig_retarget.solve_controls`) so that the deform bones, through Rigify's
constraints, land where the retarget puts them; no constraint is muted. Otherwise (``rigify_target``
``"def"``, or any other rig) the mapped bones are keyed, and those whose constraints would override
the keys (Rigify's deform bones copy its controls) have the constraints muted.

The armature's previous action is kept (with a fake user, so a save keeps it). Everything that can
fail runs before the scene is touched; a failure while writing restores the previous action,
rotation modes, poses, IK/FK switches and constraints and removes what was added.
"""

from pathlib import Path

import bpy
import numpy as np
from mathutils import Matrix
from scipy.spatial.transform import Rotation

from ..body.bone_maps import match_bone_map, parse_user_map, rigify_controls
from ..body.errors import InputError, reading
from ..body.motion_io import find_asf
from ..body.rig_retarget import (
    RetargetSettings,
    TargetRig,
    retarget_to_rig,
    solve_controls,
)
from ..segmentation.motion import read_body_motion
from .armature import key_linear, new_action
from .commands import rollback, scene_fps, set_frame_range
from .segmentation import action_body_motion

MAP_PROP = "articula_bone_map"
MAP_TEXT = "Articula Bone Map"
RIGIFY_TARGETS = ("controls", "def")
FK = 1.0
"""Rigify's ``IK_FK`` value for FK."""


def target_rig(obj):
    """The armature object's rest as a :class:`TargetRig` (armature space; up is world +Z)."""
    if obj is None or obj.type != "ARMATURE":
        raise InputError("expected an armature object", source=getattr(obj, "name", obj))
    bones = obj.data.bones
    if not len(bones):
        raise InputError("the armature has no bones", source=obj.name)
    names = [b.name for b in bones]
    index = {n: i for i, n in enumerate(names)}
    parents = [index[b.parent.name] if b.parent else -1 for b in bones]
    rest = np.array([np.array(b.matrix_local) for b in bones])
    tails = np.array([np.array(b.tail_local) for b in bones])
    up = np.array(obj.matrix_world.to_3x3().inverted_safe()) @ np.array([0.0, 0.0, 1.0])
    return TargetRig(names, parents, rest, tails, [b.use_connect for b in bones], up)


def scene_user_map(obj):
    """The user map saved with the scene: the armature's custom property, else the text block."""
    if MAP_PROP in obj:
        return str(obj[MAP_PROP]), f"{obj.name}[{MAP_PROP!r}]"
    text = bpy.data.texts.get(MAP_TEXT)
    if text is not None:
        return text.as_string(), f"text block {MAP_TEXT!r}"
    return None, None


def bone_map_of(obj, map_path=None):
    """The armature's bone map: built-in match, with a user map (``map_path``, else the scene's) over it."""
    names = [b.name for b in obj.data.bones]
    if map_path:
        with reading(map_path):
            text, source = Path(map_path).read_text(encoding="utf-8"), str(map_path)
    else:
        text, source = scene_user_map(obj)
    user = parse_user_map(text, names, source=source) if text is not None else None
    return match_bone_map(names, user, source=obj.name)


def save_bone_map(obj, bone_map):
    """Write ``bone_map`` into the text block the user edits (and the bake then reads)."""
    text = bpy.data.texts.get(MAP_TEXT) or bpy.data.texts.new(MAP_TEXT)
    text.from_string(bone_map.to_json())
    return text


def _rotation_channels(mode, R):
    """(property, values T×k) of rotations R (T×3×3) in a pose bone's rotation mode."""
    rotation = Rotation.from_matrix(R)
    if mode in ("QUATERNION", "AXIS_ANGLE"):
        q = rotation.as_quat()[:, [3, 0, 1, 2]]
        flips = np.cumsum(np.sum(q[1:] * q[:-1], axis=-1) < 0) % 2  # keep quaternions continuous
        q[1:] *= np.where(flips[:, None] == 1, -1.0, 1.0)
        return "rotation_quaternion", q
    angles = rotation.as_euler(mode.lower())  # extrinsic, in the mode's order; Blender keeps them by axis
    return "rotation_euler", np.unwrap(angles[:, [mode.index(axis) for axis in "XYZ"]], axis=0)


class _restore_on_failure:
    """Undo what a bake changed on the armature (action, slot, rotation modes, poses, constraint
    mutes, the IK/FK switches)."""

    def __init__(self, obj, bones, switches=()):
        self.obj = obj
        data = obj.animation_data
        self.action = data.action if data else None
        self.slot = data.action_slot if data else None
        self.fake_user = self.action.use_fake_user if self.action else None
        self.modes = {b: obj.pose.bones[b].rotation_mode for b in bones}
        self.bases = {b: obj.pose.bones[b].matrix_basis.copy() for b in bones}
        self.mutes = {(b, c.name): c.mute for b in bones for c in obj.pose.bones[b].constraints}
        self.switches = {b: obj.pose.bones[b].get("IK_FK") for b in switches}
        self.rollback = rollback()

    def __enter__(self):
        self.rollback.__enter__()
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            bones = self.obj.pose.bones
            for b, mode in self.modes.items():
                bones[b].rotation_mode = mode
                bones[b].matrix_basis = self.bases[b]
            for b, value in self.switches.items():
                if value is not None:
                    bones[b]["IK_FK"] = value
            for (b, c), mute in self.mutes.items():
                bones[b].constraints[c].mute = mute
            if self.action is not None:
                self.action.use_fake_user = self.fake_user
            if self.obj.animation_data is not None:
                self.obj.animation_data.action = self.action
                if self.action is not None and self.slot is not None:
                    self.obj.animation_data.action_slot = self.slot
        return self.rollback.__exit__(exc_type, exc, tb)


def rigify_target_of(obj, bone_map, rigify_target=None):
    """``"controls"`` or ``"def"``: where a bake keys a rig. Controls by default on a generated Rigify
    rig whose FK controls are all there; ``"controls"`` asked of any other rig is an InputError."""
    if rigify_target not in (None, *RIGIFY_TARGETS):
        raise InputError(f"unknown Rigify target {rigify_target!r}; expected one of {', '.join(RIGIFY_TARGETS)}",
                         source=obj.name)
    if rigify_target == "def":
        return "def"
    missing = rigify_controls([b.name for b in obj.data.bones])[2]
    if bone_map.name.startswith("rigify metarig") or missing:
        if rigify_target == "controls":
            lacks = "its bones are a Rigify metarig's" if not missing else \
                f"it has no {', '.join(missing[:4])}{' …' if len(missing) > 4 else ''}"
            raise InputError(f"cannot key Rigify controls: {lacks}; bake onto its deform bones (def) instead",
                             source=obj.name, where="Rigify target")
        return "def"
    return "controls" if bone_map.name.startswith("rigify") else "def"


def _key_rotation_and_location(channelbag, obj, name, basis, frames, size):
    """Key one pose bone's bases (T×4×4) in its rotation mode; location where it moves."""
    pose_bone = obj.pose.bones[name]
    if pose_bone.rotation_mode == "AXIS_ANGLE":
        pose_bone.rotation_mode = "QUATERNION"
    prop, values = _rotation_channels(pose_bone.rotation_mode, basis[:, :3, :3])
    channels = [(prop, i, values[:, i]) for i in range(values.shape[1])]
    if np.abs(basis[:, :3, 3]).max() > 1e-6 * size:
        channels += [("location", i, basis[:, i, 3]) for i in range(3)]
    for prop, i, column in channels:
        key_linear(channelbag, name, prop, i, frames, column)
    pose_bone.matrix_basis = Matrix(basis[0].tolist())


def _evaluate_poses(obj, view_layer):
    """The ``evaluate`` of :func:`solve_controls`: bases set frame by frame, the rig evaluated."""
    pose_bones = obj.pose.bones

    def evaluate(bases, bones, frames):
        out = np.empty((len(frames), len(bones), 4, 4))
        for k, t in enumerate(frames):
            for name, basis in bases.items():
                pose_bones[name].matrix_basis = Matrix(basis[t].tolist())
            view_layer.update()
            out[k] = [np.array(pose_bones[b].matrix) for b in bones]
        return out
    return evaluate


def bake_motion(obj, skeleton, bone_lengths, poses, fps, bone_map=None, settings=None, frame_start=1,
                action_name=None, rigify_target=None):
    """Retarget body-model poses (T×D) onto the armature ``obj`` and key them on a new action.

    ``rigify_target`` (``"controls"``, ``"def"``, None for the default of :func:`rigify_target_of`)
    says whether a Rigify rig's controls or its deform bones are keyed. Returns ``(action,
    rig_motion, bone_map, muted)``: ``muted`` names the constraints switched off so the keys drive
    the bones (none on controls); on controls, ``rig_motion.driven`` gives per control the deform
    bone it places and that bone's worst distance (rig units) from the retarget's pose.
    """
    rig = target_rig(obj)
    bone_map = bone_map or bone_map_of(obj)
    target = rigify_target_of(obj, bone_map, rigify_target)
    motion = retarget_to_rig(skeleton, bone_lengths, poses, fps, rig, bone_map, settings or RetargetSettings())
    frames = frame_start + np.arange(len(poses), dtype=float)
    size = np.linalg.norm(rig.heads.max(axis=0) - rig.heads.min(axis=0))
    if target == "controls":
        controls, switches, _ = rigify_controls(rig.names)
        names = [c for c, _, _ in controls]
        with _restore_on_failure(obj, names, switches):
            action, channelbag = _new_bake_action(obj, action_name)
            for switch in switches:
                obj.pose.bones[switch]["IK_FK"] = FK
                fcurve = channelbag.fcurves.new(f'pose.bones["{switch}"]["IK_FK"]', group_name=switch)
                fcurve.keyframe_points.insert(frames[0], FK)
            for name in names:
                if obj.pose.bones[name].rotation_mode == "AXIS_ANGLE":
                    obj.pose.bones[name].rotation_mode = "QUATERNION"
            bases, residual, _ = solve_controls(rig, controls, motion.pose, _evaluate_poses(obj, bpy.context.view_layer),
                                                tolerance=1e-5 * motion.scale)
            for name in names:
                _key_rotation_and_location(channelbag, obj, name, bases[name], frames, size)
        motion.driven = {c: (f, float(residual[f].max())) for c, f, _ in controls}
        return action, motion, bone_map, []
    keyed = [int(b) for b in np.flatnonzero(motion.keyed)]
    names = [rig.names[b] for b in keyed]
    muted = []
    with _restore_on_failure(obj, names):
        action, channelbag = _new_bake_action(obj, action_name)
        for b, name in zip(keyed, names):
            _key_rotation_and_location(channelbag, obj, name, motion.basis[:, b], frames, size)
            for constraint in obj.pose.bones[name].constraints:
                if not constraint.mute:
                    constraint.mute = True
                    muted.append(f"{name}: {constraint.name}")
    return action, motion, bone_map, muted


def _new_bake_action(obj, action_name):
    if obj.animation_data is not None and obj.animation_data.action is not None:
        obj.animation_data.action.use_fake_user = True  # the user's own action outlives a save
    return new_action(obj, action_name or f"{obj.name} retarget")


def evaluated_heads(obj, scene, bones, frame_start, frames):
    """Posed heads (T×len(bones)×3, armature space) of bones as Blender evaluates them, frame by frame."""
    current = scene.frame_current
    out = np.empty((frames, len(bones), 3))
    try:
        for t in range(frames):
            scene.frame_set(frame_start + t)
            out[t] = [np.array(obj.pose.bones[b].head) for b in bones]
    finally:
        scene.frame_set(current)
    return out


def bake_file(obj, path, bone_map=None, skeleton_path=None, fps=None, settings=None, scene=None, frames=None,
              rigify_target=None):
    """Read a motion (``.bvh``, ``.amc`` with its ASF, a ``track.npz``), retarget it onto the body
    model where it is a capture, and bake it onto ``obj`` (the first ``frames`` frames if given);
    the scene's frame range and rate follow.  Returns what :func:`bake_motion` returns."""
    bone_map = bone_map or bone_map_of(obj)  # a rig no map fits is refused before the motion is read
    rigify_target = rigify_target_of(obj, bone_map, rigify_target)
    if skeleton_path is None and Path(path).suffix.lower() == ".amc":
        skeleton_path = find_asf(path)
    motion = read_body_motion(path, skeleton_path=skeleton_path, fps=fps)
    poses = motion.poses[:frames] if frames else motion.poses
    baked = bake_motion(obj, motion.skeleton, motion.bone_lengths, poses, motion.fps, bone_map, settings,
                        action_name=f"{Path(path).stem} on {obj.name}", rigify_target=rigify_target)
    set_frame_range(scene or bpy.context.scene, len(poses), motion.fps)
    return baked


def bake_from_armature(source, obj, scene, bone_map=None, settings=None, rigify_target=None):
    """Bake an Articula armature's action (``source``) onto the armature ``obj``, frame for frame."""
    if source == obj:
        raise InputError("the motion's armature and the target are the same object", source=obj.name)
    bone_map = bone_map or bone_map_of(obj)
    rigify_target = rigify_target_of(obj, bone_map, rigify_target)
    motion, first = action_body_motion(source, scene_fps(scene))
    return bake_motion(obj, motion.skeleton, motion.bone_lengths, motion.poses, motion.fps, bone_map, settings,
                       frame_start=first, action_name=f"{source.name} on {obj.name}", rigify_target=rigify_target)
