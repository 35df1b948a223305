"""Blender UI of Articula: sidebar panels, operators and add-on preferences.

``operators`` holds the operators (and the File > Import / Export entries), ``panels`` the
sub-panels of the root panel defined here.

Only this package (and ``addon.blender``) import bpy.  :func:`register` /
:func:`unregister` are called by the add-on root's ``register()``.  To add a class, append
it to ``_classes()`` (order matters: parents before children).
"""

import os
import tomllib

import bpy

from . import operators, panels, preferences, recognition, retarget, segmentation, tracking

_ADDON_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_MANIFEST = "blender_manifest.toml"


def addon_version() -> str:
    """Version from the extension manifest (installed: beside the add-on root; dev: repo root)."""
    for folder in (_ADDON_DIR, os.path.dirname(_ADDON_DIR)):
        path = os.path.join(folder, _MANIFEST)
        try:
            with open(path, "rb") as fh:
                return str(tomllib.load(fh)["version"])
        except (OSError, KeyError, tomllib.TOMLDecodeError):
            continue
    return "unknown"


class ARTICULA_PT_motion_analysis(bpy.types.Panel):
    """Root panel of the Articula sidebar tab."""

    bl_idname = "ARTICULA_PT_motion_analysis"
    bl_label = "Motion Analysis"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Articula"

    def draw(self, context):
        layout = self.layout
        col = layout.column(align=True)
        col.label(text=f"Articula {addon_version()}", icon="ARMATURE_DATA")
        col.label(text="About: human motion analysis with articulated models")
        prefs = preferences.get_preferences(context)
        if prefs is not None:
            col.separator()
            col.label(text=f"Render backend: {prefs.default_render_backend}")
            col.label(text=f"Workers: {prefs.worker_processes}")


def _classes():
    """Preferences, operators, the root panel, then its sub-panels in sidebar order."""
    return (*preferences.classes, *operators.classes, ARTICULA_PT_motion_analysis, *panels.classes,
            *tracking.classes, *recognition.classes, *segmentation.classes, *retarget.classes)


def register():
    for cls in _classes():
        bpy.utils.register_class(cls)
    tracking.register_properties()
    operators.register_menus()


def unregister():
    operators.unregister_menus()
    tracking.unregister_properties()
    for cls in reversed(_classes()):
        if getattr(cls, "is_registered", False):
            bpy.utils.unregister_class(cls)
