"""Add-on preferences (Edit > Preferences > Add-ons > Articula).

``bl_idname`` of an :class:`bpy.types.AddonPreferences` must equal the *root* package name
of the add-on as Blender imported it.  Installed as an extension that is e.g.
``bl_ext.user_default.articula``; imported as a legacy add-on or from the repository it is
``addon``.  It is therefore derived from this module's package, never hard-coded.
"""

import os

import bpy
from bpy.props import EnumProperty, IntProperty, StringProperty


def _root_package(package: str) -> str:
    """``"bl_ext.user_default.articula.ui"`` -> ``"bl_ext.user_default.articula"``."""
    if package.endswith(".ui"):
        return package[: -len(".ui")]
    return package.rpartition(".")[0] or package


ADDON_PACKAGE = _root_package(__package__ or "")

RENDER_BACKENDS = (
    ("fast", "Fast", "Built-in numpy rasteriser: quick previews and batch analysis"),
    ("blender", "Blender", "Render through Blender's own engine (slower, full shading)"),
)


class ArticulaPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_PACKAGE

    default_render_backend: EnumProperty(
        name="Default Render Backend",
        description="Renderer used by default for synthetic views and overlays",
        items=RENDER_BACKENDS,
        default="fast",
    )
    worker_processes: IntProperty(
        name="Worker Processes",
        description="Number of background processes used for batch analysis",
        default=1,
        min=1,
        soft_max=max(1, os.cpu_count() or 1),
    )
    output_folder: StringProperty(
        name="Output Folder",
        description="Folder where analysis results are written (empty: next to the input)",
        default="",
        subtype="DIR_PATH",
    )

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(self, "default_render_backend")
        layout.prop(self, "worker_processes")
        layout.prop(self, "output_folder")


def get_preferences(context=None):
    """The add-on's preferences, or ``None`` when the add-on is not enabled."""
    context = context or bpy.context
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return addon.preferences if addon is not None else None


classes = (ArticulaPreferences,)
