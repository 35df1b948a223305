"""Track sub-panel: markerless tracking of the scene's cameras onto the active armature (thesis §3.4–3.7).

The operator gathers the inputs (:func:`addon.blender.tracking.scene_inputs`), runs
:func:`addon.tracking.track.track` in a worker thread (pure numpy: no bpy there), shows the
frames done on the window manager's progress indicator and stops on Esc — the checkpoint in the
output folder keeps the frames done, and running again resumes.  The result is baked on the
armature with the per-joint spread, and the side files are written to the output folder.
"""

import threading

import bpy
from bpy.props import BoolProperty, EnumProperty, IntProperty, StringProperty

from ..blender.tracking import bake_track, export_track, scene_inputs
from ..body.errors import InputError
from ..tracking.presets import preset, preset_names
from ..tracking.track import track
from .panels import SidebarSubPanel


class ARTICULA_OT_track(bpy.types.Operator):
    """Track the subject seen by the scene's cameras onto the active armature (its pose is the first frame's); Esc stops"""

    bl_idname = "articula.track"
    bl_label = "Track"
    bl_options = {"REGISTER"}

    silhouettes: StringProperty(name="Silhouettes", subtype="DIR_PATH",
                                description="Folder with one silhouette folder per camera; empty: the cameras' footage")
    preset: EnumProperty(name="Filter", items=[(n, n, "") for n in preset_names()], default="HPF+LocalOpt")
    evaluations: IntProperty(name="Evaluations", description="Likelihood evaluations per frame", default=3500,
                             min=10, max=100000)
    renderer: EnumProperty(name="Renderer", items=[("capsule", "Capsules", "limb capsules: quickest"),
                                                   ("fast", "Body mesh", "the skinned body through OpenGL")])
    estimate_lengths: BoolProperty(name="Estimate Bone Lengths", default=False,
                                   description="Fit the limb proportions on the first frame")
    output: StringProperty(name="Output", subtype="DIR_PATH", default="//track",
                           description="Folder for the checkpoint, joints CSV/JSON and spread side file")
    seed: IntProperty(name="Seed", default=0, min=0)

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "ARMATURE"

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        from pathlib import Path

        self._armature = context.active_object
        try:
            inputs, self._release = scene_inputs(context.scene, self._armature,
                                                 bpy.path.abspath(self.silhouettes) or None, self.renderer)
            config = preset(self.preset, inputs["skeleton"], self.evaluations)
        except InputError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        self._out = Path(bpy.path.abspath(self.output))
        self._out.mkdir(parents=True, exist_ok=True)
        self._frames = len(inputs["silhouettes"])
        self._state = {"done": 0, "result": None, "error": None, "stop": False}
        state = self._state

        def work():
            try:
                state["result"] = track(
                    inputs["silhouettes"], inputs["skeleton"], inputs["rig"], inputs["renderer"],
                    inputs["initial_pose"], config, bone_lengths=inputs["bone_lengths"], seed=self.seed,
                    estimate_lengths=self.estimate_lengths, checkpoint=self._out / "checkpoint.npz",
                    progress=lambda done, total, result: state.update(done=done),
                    should_stop=lambda: state["stop"])
            except InputError as error:
                state["error"] = error

        self._thread = threading.Thread(target=work, daemon=True)
        self._thread.start()
        wm = context.window_manager
        wm.progress_begin(0, self._frames)
        self._timer = wm.event_timer_add(0.5, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC":
            self._state["stop"] = True
        if event.type != "TIMER":
            return {"RUNNING_MODAL"}
        context.window_manager.progress_update(self._state["done"])
        if self._thread.is_alive():
            return {"RUNNING_MODAL"}
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        self._release()
        if self._state["error"] is not None:
            self.report({"ERROR"}, str(self._state["error"]))
            return {"CANCELLED"}
        result = self._state["result"]
        bake_track(self._armature, result, frame_start=context.scene.frame_start)
        export_track(self._armature, result, self._out, fps=context.scene.render.fps / context.scene.render.fps_base)
        status = "done" if result.complete else "stopped (run again to resume)"
        self.report({"INFO"}, f"tracked {result.frames}/{self._frames} frames, {status}; "
                              f"{result.seconds[:result.frames].mean():.1f} s/frame")
        return {"FINISHED"}


class ARTICULA_PT_track(SidebarSubPanel, bpy.types.Panel):
    """Markerless tracking with layered particle filters."""

    bl_idname = "ARTICULA_PT_track"
    bl_label = "Track"

    def draw(self, context):
        col = self.layout.column(align=True)
        col.operator(ARTICULA_OT_track.bl_idname, icon="CON_TRACKTO")
        obj = context.active_object
        if obj is not None and obj.type == "ARMATURE" and "articula_track_unobserved_frames" in obj:
            unobserved = len(obj["articula_track_unobserved_frames"])
            col.label(text=f"{unobserved} frames without foreground", icon="INFO")
        if obj is not None and obj.type == "ARMATURE" and "articula_track_bimodal_frames" in obj:
            bimodal = len(obj["articula_track_bimodal_frames"])
            col.label(text=f"{bimodal} frames with a left/right ambiguity", icon="MOD_MIRROR")


classes = (ARTICULA_OT_track, ARTICULA_PT_track)
