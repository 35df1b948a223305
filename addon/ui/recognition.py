"""The "Recognise" sub-panel: train an action recogniser from the timeline, label a motion with one.

Training reads the active armature's motion over the scene range and the intervals drawn as
markers ``action:<label>`` (each runs to the next) or as strips of the "Articula actions" NLA
track; recognition writes its result back the same way, as a cancellable job (:mod:`addon.ui.jobs`:
Esc stops it and leaves the scene as it was).  Progress shows on the window's progress indicator.  Errors are reported, never raised (headless: the ``bpy.ops`` call raises).
"""

import bpy
from bpy.props import EnumProperty, FloatProperty, IntProperty, StringProperty

from ..blender import recognition as blender_recognition
from ..body.errors import InputError
from ..recognition.methods import METHODS
from .jobs import JobOperator
from .panels import SidebarSubPanel

_METHOD_ITEMS = tuple((method.name, method.label, method.description) for method in METHODS.values())
_SOURCE_ITEMS = (("markers", "Markers", "Markers named action:<label>, each until the next"),
                 ("strips", "NLA Strips", "Strips of the 'Articula actions' NLA track"))


class _progress:
    """The window manager's progress indicator over a ``with`` block; yields a 0–1 callback."""

    def __init__(self, context):
        self.wm = context.window_manager

    def __enter__(self):
        self.wm.progress_begin(0, 100)
        return lambda fraction: self.wm.progress_update(int(100 * fraction))

    def __exit__(self, *exc):
        self.wm.progress_end()
        return False


def _armature(context, operator):
    obj = context.active_object
    if obj is None or obj.type != "ARMATURE":
        operator.report({"ERROR"}, "Select an Articula armature with a motion")
        return None
    return obj


class ARTICULA_OT_train_actions(bpy.types.Operator):
    """Train an action recogniser from the active armature's motion and the labelled timeline"""

    bl_idname = "articula.train_actions"
    bl_label = "Train Actions"
    bl_options = {"REGISTER"}

    filepath: StringProperty(name="Model File", description="Where to save the recogniser (.npz)",
                             default="//actions.npz", subtype="FILE_PATH")
    method: EnumProperty(name="Method", items=_METHOD_ITEMS, default="forest")
    source: EnumProperty(name="Labels From", items=_SOURCE_ITEMS, default="markers")
    patch_length: IntProperty(name="Patch Frames", description="Forest patch length L", default=15, min=2)
    trees: IntProperty(name="Trees", default=10, min=1, max=100)

    def execute(self, context):
        obj = _armature(context, self)
        if obj is None:
            return {"CANCELLED"}
        try:
            with _progress(context) as progress:
                classifier, _ = blender_recognition.train_from_timeline(
                    context.scene, obj, bpy.path.abspath(self.filepath), self.method, source=self.source,
                    progress=progress, patch_length=self.patch_length, trees=self.trees)
        except (InputError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        context.scene["articula_action_model"] = self.filepath
        self.report({"INFO"}, f"Trained {len(classifier.classes_)} actions: "
                              f"{', '.join(map(str, classifier.classes_))}")
        return {"FINISHED"}


class ARTICULA_OT_recognise_actions(JobOperator, bpy.types.Operator):
    """Label the active armature's motion with a trained recogniser (markers and NLA strips); Esc stops and \
leaves the scene as it was"""

    bl_idname = "articula.recognise_actions"
    bl_label = "Recognise Actions"
    bl_options = {"REGISTER", "UNDO"}
    job_name = "recognising"

    filepath: StringProperty(name="Model File", description="A recogniser trained by Articula (.npz)",
                             default="//actions.npz", subtype="FILE_PATH")
    min_seconds: FloatProperty(name="Shortest Action", description="Shorter intervals merge into neighbours",
                               default=0.5, min=0.0, unit="TIME_ABSOLUTE")

    def execute(self, context):
        obj = _armature(context, self)
        if obj is None:
            return {"CANCELLED"}
        try:
            with _progress(context) as progress:
                job = blender_recognition.RecogniseJob(context.scene, obj, bpy.path.abspath(self.filepath),
                                                       self.min_seconds, progress)
        except (InputError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        return self.start(context, job)

    def done(self, context, intervals):
        self.report({"INFO"}, f"{len(intervals)} intervals: {', '.join(iv.label for iv in intervals)}")
        return {"FINISHED"}


class ARTICULA_PT_recognise(SidebarSubPanel, bpy.types.Panel):
    """Action recognition in phase space (thesis ch. 4)."""

    bl_idname = "ARTICULA_PT_recognise"
    bl_label = "Recognise"

    def draw(self, context):
        layout = self.layout
        col = layout.column(align=True)
        col.label(text="Label actions with markers 'action:<name>'")
        col.operator(ARTICULA_OT_train_actions.bl_idname, icon="EXPERIMENTAL")
        col.operator(ARTICULA_OT_recognise_actions.bl_idname, icon="SEQ_SEQUENCER")
        model = context.scene.get("articula_action_model")
        if model:
            col.label(text=f"Model: {model}", icon="FILE")


classes = (ARTICULA_OT_train_actions, ARTICULA_OT_recognise_actions, ARTICULA_PT_recognise)
