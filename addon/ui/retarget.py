"""Retarget sub-panel: bake tracked or imported motion onto the armature the user already has.

The operator is a thin wrapper over :mod:`addon.blender.bake_armature`: the active armature is the
target; the motion is a file (``track.npz``, ``.bvh``, ``.amc``) or an Articula armature's action.
:class:`InputError` is reported as an ERROR and the scene is left as it was.
"""

import bpy
from bpy.props import BoolProperty, EnumProperty, StringProperty

from ..blender import bake_armature
from ..blender.armature import SKELETON_PROP
from ..body.errors import InputError
from ..body.rig_retarget import RetargetSettings, joint_error
from .panels import SidebarSubPanel


def _is_target(obj):
    return obj is not None and obj.type == "ARMATURE" and SKELETON_PROP not in obj


def _source_armature(context, name):
    if name:
        source = context.scene.objects.get(name)
        if source is None or source.type != "ARMATURE" or SKELETON_PROP not in source:
            raise InputError(f"no Articula armature {name!r} in the scene", source=context.scene.name,
                             where="Motion Armature")
        return source
    for obj in context.scene.objects:
        if obj.type == "ARMATURE" and SKELETON_PROP in obj and obj.animation_data and obj.animation_data.action:
            return obj
    raise InputError("no motion: give a motion file, or add an animated Articula armature (Import Motion, Track)",
                     source=context.scene.name)


class ARTICULA_OT_bake_to_armature(bpy.types.Operator):
    """Bake a motion (a file, or an Articula armature's action) onto the active armature through its \
bone names (Rigify, Mixamo, MakeHuman, CMU, or the map saved with the scene)"""

    bl_idname = "articula.bake_to_armature"
    bl_label = "Bake onto Armature"
    bl_options = {"REGISTER", "UNDO"}

    motion_path: StringProperty(name="Motion File", subtype="FILE_PATH",
                                description="track.npz, .bvh or .amc; empty: the Motion Armature's action")
    source_name: StringProperty(name="Motion Armature",
                                description="Articula armature whose action is baked; empty: the first animated one")
    map_path: StringProperty(name="Bone Map", subtype="FILE_PATH",
                             description=f"JSON bone map; empty: the text block {bake_armature.MAP_TEXT!r} "
                                         "or the armature's property, if any, over the built-in maps")
    foot_lock: BoolProperty(name="Foot Lock", default=True, description="Hold the feet where the source's rest")
    arm_ik: BoolProperty(name="Hands on Target", default=True,
                         description="Put the wrists where the scaled source's are (arms bend to reach); "
                                     "off: the arms point where the source's do")

    rigify_target: EnumProperty(
        name="Rigify Target", default="AUTO",
        items=[("AUTO", "Automatic", "A generated Rigify rig's controls; the deform bones of any other rig"),
               ("CONTROLS", "Controls", ("Key Rigify's FK controls (limbs switched to FK); the deform bones "
                                         "follow through Rigify's constraints")),
               ("DEF", "Deform Bones", "Key Rigify's DEF bones and mute the constraints that would override them")])

    @classmethod
    def poll(cls, context):
        return _is_target(context.active_object)

    def execute(self, context):
        obj = context.active_object
        settings = RetargetSettings(foot_lock=self.foot_lock, arm_ik=self.arm_ik)
        target = None if self.rigify_target == "AUTO" else self.rigify_target.lower()
        try:
            bone_map = bake_armature.bone_map_of(obj, bpy.path.abspath(self.map_path) if self.map_path else None)
            if self.motion_path:
                _, motion, _, muted = bake_armature.bake_file(obj, bpy.path.abspath(self.motion_path), bone_map,
                                                              settings=settings, scene=context.scene,
                                                              rigify_target=target)
            else:
                source = _source_armature(context, self.source_name)
                _, motion, _, muted = bake_armature.bake_from_armature(source, obj, context.scene, bone_map, settings,
                                                                       rigify_target=target)
        except (InputError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        worst = max(joint_error(motion).values()) / motion.scale
        self.report({"INFO"}, f"{len(motion.basis)} frames through the {bone_map.name} map; scale {motion.scale:.3f}; "
                              f"worst joint {1000 * worst:.0f} mm from the scaled source"
                              + (f"; {len(muted)} constraints muted" if muted else "")
                              + (f"; {len(motion.driven)} Rigify controls keyed (FK)" if motion.driven else ""))
        return {"FINISHED"}


class ARTICULA_OT_save_bone_map(bpy.types.Operator):
    """Write the active armature's matched bone map into the text block the bake reads, to edit it"""

    bl_idname = "articula.save_bone_map"
    bl_label = "Edit Bone Map"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return _is_target(context.active_object)

    def execute(self, context):
        try:
            bone_map = bake_armature.bone_map_of(context.active_object)
        except InputError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        text = bake_armature.save_bone_map(context.active_object, bone_map)
        self.report({"INFO"}, f"the {bone_map.name} map is in the text block {text.name!r}")
        return {"FINISHED"}


class ARTICULA_PT_retarget(SidebarSubPanel, bpy.types.Panel):
    """Bake motion onto the user's own armature."""

    bl_idname = "ARTICULA_PT_retarget"
    bl_label = "Retarget"

    def draw(self, context):
        col = self.layout.column(align=True)
        col.operator(ARTICULA_OT_bake_to_armature.bl_idname, icon="ARMATURE_DATA")
        col.operator(ARTICULA_OT_save_bone_map.bl_idname, icon="TEXT")
        if not _is_target(context.active_object):
            col.label(text="Select the character's armature", icon="INFO")


classes = (ARTICULA_OT_bake_to_armature, ARTICULA_OT_save_bone_map, ARTICULA_PT_retarget)
