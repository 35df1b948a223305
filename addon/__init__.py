"""Articula: human motion analysis with articulated models, inside Blender.

The analysis floors (``body``, ``tracking``, ``recognition``, ``segmentation``) are pure
numpy/scipy code and never import bpy; ``blender`` is the one bpy adapter and ``ui`` holds
operators and panels.  Blender imports this package as an extension and calls
:func:`register`; plain Python imports it without touching bpy.
"""


def register():
    from . import ui

    ui.register()


def unregister():
    from . import ui

    ui.unregister()
