"""Body model ⇄ Blender armature: build it, pose it, read poses back, bake keyframes in bulk.

Armature space is the world frame of the body model, except that the armature's rest pose
stands on the floor: edit bones sit at the model's rest positions shifted up by
:func:`standing_offset`.  A pose vector's translation is the pelvis' world position, as on the
pure side.  For bone ``b`` with rest matrix ``L_b`` (``bone.matrix_local``), model transform
``G_b`` (from FK) and skin matrix ``S_b = G_b · T(−h)``, the pose-bone basis is
``L_b⁻¹ · S_parent⁻¹ · S_b · L_b`` — computed in numpy for every frame at once.
"""

import json

import bpy
import numpy as np
from bpy_extras import anim_utils
from mathutils import Matrix
from scipy.spatial.transform import Rotation

from ..body.errors import InputError
from ..body.skeleton import Skeleton, default_skeleton

SKELETON_PROP = "articula_skeleton"


def standing_offset(skeleton, bone_lengths=None):
    """Shift h (3,) that puts the rest T-pose's lowest joint on the floor (z = 0)."""
    rest = skeleton.rest_positions(bone_lengths)
    return np.array([0.0, 0.0, -rest[:, 2].min()])


def create_armature(skeleton=None, bone_lengths=None, name="Articula Body", collection=None):
    """A new armature object built from the body model, linked to ``collection``.

    The skeleton description travels with the object (a JSON custom property) so the pure
    side can be rebuilt from any saved .blend; bone lengths are read back from the bones.
    """
    skeleton = skeleton or default_skeleton()
    rest = skeleton.rest_positions(bone_lengths) + standing_offset(skeleton, bone_lengths)
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    (collection or bpy.context.scene.collection).objects.link(obj)
    obj[SKELETON_PROP] = json.dumps(skeleton.to_dict())
    build_bones(obj, skeleton, rest)
    return obj


def build_bones(obj, skeleton, joints):
    """The skeleton's bones in armature ``obj``, from joint ``j`` to its first child at ``joints``
    (J×3, armature space), parented and connected as the tree says; quaternion rotation mode."""
    with _edit_mode(obj):
        edit = {}
        for j in skeleton.bone_joints:
            bone = obj.data.edit_bones.new(skeleton.joint_names[j])
            bone.head = joints[j]
            bone.tail = joints[skeleton.children[j][0]]
            bone.roll = 0.0
            edit[j] = bone
        for j, bone in edit.items():
            parent = skeleton.parents[j]
            if parent >= 0:
                bone.parent = edit[parent]
                bone.use_connect = bool(np.allclose(joints[j], joints[skeleton.children[parent][0]]))
    for pose_bone in obj.pose.bones:
        pose_bone.rotation_mode = "QUATERNION"


class _edit_mode:
    """Enter edit mode on an armature for the duration of a ``with`` block."""

    def __init__(self, obj):
        self.obj = obj

    def __enter__(self):
        view_layer = bpy.context.view_layer
        view_layer.update()  # newly linked objects reach the layer's object list on update
        if self.obj.name not in view_layer.objects:
            raise InputError("the armature is not in the active view layer", source=self.obj.name)
        self.previous = view_layer.objects.active
        if bpy.context.object and bpy.context.object.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        view_layer.objects.active = self.obj
        bpy.ops.object.mode_set(mode="EDIT")
        return self

    def __exit__(self, *exc):
        bpy.ops.object.mode_set(mode="OBJECT")
        bpy.context.view_layer.objects.active = self.previous
        return False


def body_model_from_armature(obj):
    """The skeleton and bone lengths (J,) of an armature made by :func:`create_armature`.

    Bone lengths come from the rest bones, so an armature whose proportions the user edited
    gives that subject's anthropometry.  Armatures without the skeleton property are read
    as the default skeleton if their bone names match it.
    """
    if obj is None or obj.type != "ARMATURE":
        raise InputError("expected an armature object", source=getattr(obj, "name", obj))
    skeleton = Skeleton.from_dict(json.loads(obj[SKELETON_PROP]), source=obj.name) if SKELETON_PROP in obj \
        else default_skeleton()
    bones = obj.data.bones
    missing = [n for n in skeleton.bone_names if n not in bones]
    if missing:
        raise InputError(f"armature lacks bones of the body model: {', '.join(missing)}", source=obj.name)
    heads = np.zeros((skeleton.n_joints, 3))
    for j in range(skeleton.n_joints):
        name = skeleton.joint_names[j]
        if name in bones:
            heads[j] = bones[name].head_local
        else:  # an end site: the tail of its parent's bone
            heads[j] = bones[skeleton.joint_names[skeleton.parents[j]]].tail_local
    lengths = np.zeros(skeleton.n_joints)
    lengths[1:] = np.linalg.norm(heads[1:] - heads[skeleton.parents[1:]], axis=1)
    return skeleton, lengths


def rest_matrices(obj, skeleton):
    """Rest bone matrices L_b (B×4×4, armature space) in the skeleton's bone order."""
    return np.array([np.array(obj.data.bones[n].matrix_local) for n in skeleton.bone_names])


def _skin_matrices(skeleton, bone_transforms, h):
    S = np.array(bone_transforms, dtype=float)
    shift = np.eye(4)
    shift[:3, 3] = -h
    return S @ shift


def basis_matrices(skeleton, rest, bone_transforms, h):
    """Pose-bone ``matrix_basis`` (T×B×4×4) for model bone transforms (T×B×4×4)."""
    S = _skin_matrices(skeleton, bone_transforms, h)
    parent_bone = [skeleton.bone_of_joint.get(int(skeleton.parents[j]), -1) for j in skeleton.bone_joints]
    S_parent = np.where(np.array(parent_bone)[None, :, None, None] >= 0, S[:, parent_bone], np.eye(4))
    relative = np.linalg.solve(S_parent, S)
    return np.linalg.solve(rest, relative @ rest)


def _model_transforms(skeleton, rest, basis, h):
    """Inverse of :func:`basis_matrices`: model bone transforms G (T×B×4×4) from bases."""
    S = np.empty_like(basis)
    local = rest @ basis @ np.linalg.inv(rest)
    for b, j in enumerate(skeleton.bone_joints):
        parent = skeleton.bone_of_joint.get(int(skeleton.parents[j]), -1)
        S[:, b] = local[:, b] if parent < 0 else S[:, parent] @ local[:, b]
    unshift = np.eye(4)
    unshift[:3, 3] = h
    return S @ unshift


def set_pose(obj, pose, skeleton=None, bone_lengths=None):
    """Pose the armature from one pose vector (the current frame; no keyframes)."""
    model_skeleton, lengths = body_model_from_armature(obj)
    skeleton = skeleton or model_skeleton
    lengths = lengths if bone_lengths is None else bone_lengths
    fk = skeleton.forward_kinematics(pose, lengths)
    basis = basis_matrices(skeleton, rest_matrices(obj, skeleton), fk.bone_transforms,
                           standing_offset(skeleton, lengths))[0]
    for b, name in enumerate(skeleton.bone_names):
        obj.pose.bones[name].matrix_basis = Matrix(basis[b].tolist())


def read_pose(obj):
    """The pose vector (D,) of the armature's current pose-bone transforms."""
    skeleton, lengths = body_model_from_armature(obj)
    rest = rest_matrices(obj, skeleton)
    basis = np.array([[np.array(obj.pose.bones[n].matrix_basis) for n in skeleton.bone_names]])
    G = _model_transforms(skeleton, rest, basis, standing_offset(skeleton, lengths))
    world = np.broadcast_to(np.eye(3), (1, skeleton.n_joints, 3, 3)).copy()
    world[:, skeleton.bone_joints] = G[:, :, :3, :3]
    root = G[:, 0, :3, 3]  # the pelvis sits at the model origin at rest
    return skeleton.pose_from_world_rotations(root, world)[0]


def bake_poses(obj, poses, frame_start=1, action_name=None, bone_lengths=None):
    """Bake a pose sequence (T×D) as keyframes on a new action, in bulk.

    Uses the Blender 5.0 layered-action API (slot + channelbag) and ``keyframe_points.add``
    + ``foreach_set``: one F-curve per bone channel, T keys each, linear interpolation.
    Returns the new action, assigned to the armature.
    """
    skeleton, lengths = body_model_from_armature(obj)
    lengths = lengths if bone_lengths is None else bone_lengths
    poses = skeleton.validate_poses(poses, source=action_name or "poses")
    fk = skeleton.forward_kinematics(poses, lengths)
    basis = basis_matrices(skeleton, rest_matrices(obj, skeleton), fk.bone_transforms,
                           standing_offset(skeleton, lengths))
    T, B = basis.shape[:2]
    quats = Rotation.from_matrix(basis[..., :3, :3].reshape(-1, 3, 3)).as_quat().reshape(T, B, 4)[..., [3, 0, 1, 2]]
    flips = np.cumsum(np.sum(quats[1:] * quats[:-1], axis=-1) < 0, axis=0) % 2  # keep quaternions continuous
    quats[1:] *= np.where(flips[..., None] == 1, -1.0, 1.0)
    locations = basis[..., :3, 3]
    frames = frame_start + np.arange(T, dtype=float)

    action, channelbag = new_action(obj, action_name or f"{obj.name} motion")
    for b, name in enumerate(skeleton.bone_names):
        obj.pose.bones[name].rotation_mode = "QUATERNION"
        channels = [("rotation_quaternion", i, quats[:, b, i]) for i in range(4)]
        if b == 0 or np.abs(locations[:, b]).max() > 1e-9:
            channels += [("location", i, locations[:, b, i]) for i in range(3)]
        for prop, index, values in channels:
            key_linear(channelbag, name, prop, index, frames, values)
    return action


def new_action(obj, name):
    """A new action assigned to ``obj`` (its slot made if needed) and its channelbag, for bulk keys."""
    action = bpy.data.actions.new(name)
    if obj.animation_data is None:
        obj.animation_data_create()
    obj.animation_data.action = action
    slot = obj.animation_data.action_slot or action.slots.new(id_type="OBJECT", name=obj.name)
    obj.animation_data.action_slot = slot
    return action, anim_utils.action_ensure_channelbag_for_slot(action, slot)


def key_linear(channelbag, bone, prop, index, frames, values):
    """One F-curve of pose bone ``bone`` keyed in bulk at ``frames`` with ``values``, linear between keys."""
    linear = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value
    fcurve = channelbag.fcurves.new(f'pose.bones["{bone}"].{prop}', index=index, group_name=bone)
    fcurve.keyframe_points.add(len(frames))
    fcurve.keyframe_points.foreach_set("co", np.column_stack([frames, values]).ravel())
    fcurve.keyframe_points.foreach_set("interpolation", np.full(len(frames), linear, dtype=np.int32))
    fcurve.update()
