"""Sub-panels of the Articula sidebar tab (children of ``ARTICULA_PT_motion_analysis``)."""

import json

import bpy

from ..blender.armature import SKELETON_PROP
from ..body.errors import InputError
from ..body.skeleton import Skeleton
from . import operators

_dof_cache = {}


def skeleton_dofs(description):
    """DOF count of a stored skeleton description (cached by its JSON text); ``None`` if unreadable."""
    if description not in _dof_cache:
        try:
            _dof_cache[description] = Skeleton.from_dict(json.loads(description)).n_dofs
        except (InputError, ValueError, TypeError, KeyError):
            _dof_cache[description] = None
        if len(_dof_cache) > 64:
            _dof_cache.pop(next(iter(_dof_cache)))
    return _dof_cache[description]


def armature_summary(obj):
    """``"<name>: N DOFs, M bones"`` for an Articula armature, else ``None``."""
    if obj is None or obj.type != "ARMATURE" or SKELETON_PROP not in obj:
        return None
    dofs = skeleton_dofs(str(obj[SKELETON_PROP]))
    bones = len(obj.data.bones)
    return f"{obj.name}: {'?' if dofs is None else dofs} DOFs, {bones} bones"


class SidebarSubPanel:
    """Where every Articula sub-panel sits: under Motion Analysis in the 3D Viewport's sidebar."""

    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Articula"
    bl_parent_id = "ARTICULA_PT_motion_analysis"


class ARTICULA_PT_setup(SidebarSubPanel, bpy.types.Panel):
    """Body model, motion and calibration set-up."""

    bl_idname = "ARTICULA_PT_setup"
    bl_label = "Setup"

    def draw(self, context):
        layout = self.layout
        col = layout.column(align=True)
        col.label(text="Body")
        col.operator(operators.ARTICULA_OT_add_default_body.bl_idname, icon="ARMATURE_DATA")
        col.operator(operators.ARTICULA_OT_rig_selected_mesh.bl_idname, icon="MOD_ARMATURE")
        summary = armature_summary(context.active_object)
        if summary is not None:
            col.label(text=summary, icon="BONE_DATA")
        col = layout.column(align=True)
        col.label(text="Motion")
        col.operator(operators.ARTICULA_OT_import_motion.bl_idname, icon="IMPORT")
        col = layout.column(align=True)
        col.label(text="Calibration")
        col.operator(operators.ARTICULA_OT_import_calibration.bl_idname, icon="IMPORT")
        col.operator(operators.ARTICULA_OT_export_calibration.bl_idname, icon="EXPORT")
        col = layout.column(align=True)
        col.label(text="Footage")
        col.operator(operators.ARTICULA_OT_attach_footage.bl_idname, icon="CLIP")
        col.operator(operators.ARTICULA_OT_add_synthetic_take.bl_idname, icon="SCENE_DATA")


classes = (ARTICULA_PT_setup,)
