"""Track sub-panel: markerless tracking of the scene's cameras onto the active armature (thesis §3.4–3.7).

The operator builds a :class:`addon.blender.tracking.TrackJob` (inputs gathered from the scene) and
runs it as every long operator does (:mod:`addon.ui.jobs`): the pure filter in a worker thread
(no bpy there), the share of frames done on the window manager's progress indicator, Esc stops.  A stopped run leaves the scene as it was — the
checkpoint in the output folder keeps the frames done, and running again resumes — while a
complete run is baked on the armature with the per-joint spread as keyframed heat-scale bone
colours, and the side files are written to the output folder.  In background mode (no event
loop) the same job runs synchronously in ``execute``.

The detector-driven presets (DD-HPF, DD-HPF+, DD-HPF+5+1) also need a skin colour model (``.npz``)
and RGB footage (a folder with one folder or video per camera, or else the cameras' attached
footage); Train Skin Colour learns the model from a synthetic take and/or frames the user marked
and stores its path on the scene (``articula_track.skin_model``), the default of the Track dialog.

Below the button: the uncertainty display (a toggle and the mm range of the heat scale, per
scene) and the frames flagged for review on the active armature, each a button that jumps there.
"""

from functools import cache
from pathlib import Path

import bpy
from bpy.props import (
    BoolProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from ..blender.tracking import (
    DEFAULT_RANGE_MM,
    REVIEW_PROP,
    TrackJob,
    clear_uncertainty_colours,
    colour_uncertainty,
    is_tracked,
    review_list,
    synthetic_take_of_cameras,
)
from ..body.errors import InputError
from ..tracking.likelihood import KEYPOINT_WEIGHT
from ..tracking.presets import preset, preset_names
from ..tracking.review import REASONS
from ..tracking.skin_colour import train_skin_model
from .jobs import JobOperator
from .panels import SidebarSubPanel

REASON_ICONS = {"unobserved": "HIDE_ON", "bimodal": "MOD_MIRROR", "low_survival": "ERROR", "lost": "CANCEL",
                "recovered": "FILE_REFRESH", "jump": "FORCE_FORCE"}
MAX_LISTED = 40


def uncertainty_range(scene):
    """The heat-scale range (low, high) mm of the scene's uncertainty display, ``None`` when it is off."""
    settings = getattr(scene, "articula_uncertainty", None)
    if settings is None:
        return DEFAULT_RANGE_MM
    return (settings.low_mm, settings.high_mm) if settings.show else None


def refresh_uncertainty(scene):
    """Re-colour (or clear) every tracked armature of the scene after the display settings changed."""
    colours = uncertainty_range(scene)
    for obj in scene.objects:
        if not is_tracked(obj):
            continue
        if colours is None:
            clear_uncertainty_colours(obj)
        elif colours[1] > colours[0]:
            colour_uncertainty(obj, *colours)
    scene.frame_set(scene.frame_current)  # evaluate the new colour keys at the frame shown


@cache
def detector_driven(preset_name):
    """Whether a preset's layers use part detections (it then needs a skin model and RGB footage)."""
    from ..body.skeleton import default_skeleton

    return preset(preset_name, default_skeleton()).detector_driven


def _refresh(settings, context):
    refresh_uncertainty(context.scene)


class ArticulaUncertaintySettings(bpy.types.PropertyGroup):
    """How the tracker's per-joint spread shows on the armatures of a scene."""

    show: BoolProperty(name="Show Uncertainty", default=True, update=_refresh,
                       description="Colour each bone by its tail joint's posterior spread (heat scale, per frame)")
    low_mm: FloatProperty(name="Low", default=DEFAULT_RANGE_MM[0], min=0.0, soft_max=500.0, unit="NONE",
                          update=_refresh, description="Spread (mm) shown blue; below it as well")
    high_mm: FloatProperty(name="High", default=DEFAULT_RANGE_MM[1], min=0.1, soft_max=1000.0, unit="NONE",
                           update=_refresh, description="Spread (mm) shown red; above it as well")


class ArticulaTrackSettings(bpy.types.PropertyGroup):
    """Tracking inputs kept on a scene."""

    skin_model: StringProperty(name="Skin Model", subtype="FILE_PATH",
                               description="Skin colour model (.npz from Train Skin Colour or train-skin) of the "
                                           "detector-driven presets' part detector; the Track dialog's default")


def scene_skin_model(scene):
    """The scene's skin colour model path ('' when none)."""
    settings = getattr(scene, "articula_track", None)
    return settings.skin_model if settings is not None else ""


class ARTICULA_OT_track(JobOperator, bpy.types.Operator):
    """Track the subject seen by the scene's cameras onto the active armature (its pose is the first frame's); \
Esc stops and leaves the scene as it was (running again resumes from the checkpoint)"""

    bl_idname = "articula.track"
    bl_label = "Track"
    job_name = "tracking"
    bl_options = {"REGISTER", "UNDO"}

    silhouettes: StringProperty(name="Silhouettes", subtype="DIR_PATH",
                                description="Folder with one silhouette folder per camera; empty: the cameras' footage")
    preset: EnumProperty(name="Filter", items=[(n, n, "") for n in preset_names()], default="HPF+LocalOpt")
    evaluations: IntProperty(name="Evaluations", default=3500, min=10, max=100000,
                             description="Likelihood evaluations per frame, E; +LocalOpt spends E + 300, the "
                                         "local optimisation 2/7 of E (at least 300)")
    renderer: EnumProperty(name="Renderer", items=[("capsule", "Capsules", "limb capsules: quickest"),
                                                   ("fast", "Body mesh", "the skinned body through OpenGL")])
    estimate_lengths: BoolProperty(name="Estimate Bone Lengths", default=False,
                                   description="Fit the limb proportions on the first frame")
    estimate_shape: BoolProperty(name="Fit Body Shape", default=False,
                                 description="Fit the body to the subject first: the mesh's surface onto the first "
                                             "frame's outlines (Body mesh renderer; body.npz in the output), the "
                                             "capsules' widths over the first frames")
    output: StringProperty(name="Output", subtype="DIR_PATH", default="//track",
                           description="Folder for the checkpoint, joints CSV/JSON and spread side file")
    seed: IntProperty(name="Seed", default=0, min=0)
    skin_model: StringProperty(name="Skin Model", subtype="FILE_PATH",
                               description="Skin colour model (.npz from Train Skin Colour) of the detector-driven "
                                           "presets; empty: the scene's")
    rgb: StringProperty(name="RGB Footage", subtype="DIR_PATH",
                        description="Folder with one RGB folder or video per camera for the detector-driven "
                                    "presets' part detector; empty: the cameras' attached footage")
    keypoints: StringProperty(name="Keypoints", subtype="FILE_PATH",
                              description="Keypoint file (.npz from the keypoints command: 2D joints per camera) "
                                          "fused with the silhouettes; empty: silhouettes alone")
    keypoint_weight: FloatProperty(name="Keypoint Weight", default=KEYPOINT_WEIGHT, min=0.0, soft_max=20.0,
                                   description="Weight of the keypoint term against the silhouettes' (0: off)")

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "ARMATURE"

    def invoke(self, context, event):
        if scene_skin_model(context.scene):  # the panel's Skin Model (last trained) is the dialog's default
            self.skin_model = scene_skin_model(context.scene)
        return context.window_manager.invoke_props_dialog(self)

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        for name in ("silhouettes", "keypoints", "preset", "evaluations", "renderer", "estimate_lengths",
                     "estimate_shape", "output", "seed"):
            layout.prop(self, name)
            if name == "keypoints" and self.keypoints:
                layout.prop(self, "keypoint_weight")
            if name == "preset" and detector_driven(self.preset):
                box = layout.box()
                box.label(text="Part detector (detector-driven preset)", icon="VIEWZOOM")
                box.prop(self, "skin_model")
                box.prop(self, "rgb")

    def execute(self, context):
        skin_model = self.skin_model or scene_skin_model(context.scene)
        try:
            self._job = TrackJob(context.scene, context.active_object, bpy.path.abspath(self.output),
                                 silhouettes_dir=bpy.path.abspath(self.silhouettes) or None, renderer=self.renderer,
                                 preset_name=self.preset, evaluations=self.evaluations, seed=self.seed,
                                 estimate_lengths=self.estimate_lengths, estimate_shape=self.estimate_shape,
                                 skin_model=bpy.path.abspath(skin_model) if skin_model else None,
                                 rgb_dir=bpy.path.abspath(self.rgb) or None,
                                 keypoints_file=bpy.path.abspath(self.keypoints) or None,
                                 keypoint_weight=self.keypoint_weight)
        except (InputError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        return self.start(context, self._job)

    def progress_fraction(self, done, total, result):
        return done / max(total, 1)

    def stopped_message(self, result):
        if result.complete:
            return None
        return (f"stopped after {result.frames}/{self._job.frames} frames; the scene is unchanged, run Track "
                f"again to resume from {self._job.out_dir}")

    def finish_job(self, context, result):
        self._job.finish(result, uncertainty_range(context.scene))
        return result

    def done(self, context, result):
        flagged = len(review_list(self._job.armature))
        self.report({"INFO"}, f"tracked {result.frames} frames, {result.seconds.mean():.1f} s/frame; "
                              f"{flagged} frames flagged for review")
        return {"FINISHED"}


class ARTICULA_OT_train_skin_colour(bpy.types.Operator):
    """Learn the skin colour model of the detector-driven presets' part detector (Jones & Rehg RGB histograms) from \
a synthetic take and/or frames you marked, write it as .npz and make it the scene's skin model"""

    bl_idname = "articula.train_skin_colour"
    bl_label = "Train Skin Colour"
    bl_options = {"REGISTER"}

    filepath: StringProperty(name="Model File", subtype="FILE_PATH", default="//skin_colour.npz",
                             description="The skin colour model to write (.npz)")
    synth: StringProperty(name="Synthetic Take", subtype="DIR_PATH",
                          description="A synthetic take folder (Add Synthetic Take or the synth command); empty, "
                                      "without marked frames: the take the scene's cameras show")
    images: StringProperty(name="Marked Frames", subtype="DIR_PATH",
                           description="Folder of RGB frames with a mask of the same name in Masks")
    masks: StringProperty(name="Masks", subtype="DIR_PATH",
                          description="Folder of masks: 255 = skin, 0 = not skin, other values unlabelled")
    every: IntProperty(name="Every Nth Frame", default=5, min=1, description="Synthetic frames used: every N-th")
    add_to_current: BoolProperty(name="Add to Current Model", default=False,
                                 description="Add the pixels to the scene's current model instead of starting empty")

    def invoke(self, context, event):
        if not self.synth and not self.images:
            take = synthetic_take_of_cameras(context.scene)
            self.synth = str(take) if take is not None else ""
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        scene = context.scene
        synth, images = bpy.path.abspath(self.synth), bpy.path.abspath(self.images)
        if not synth and not images:
            take = synthetic_take_of_cameras(scene)
            synth = str(take) if take is not None else ""
        base = bpy.path.abspath(scene_skin_model(scene)) if self.add_to_current and scene_skin_model(scene) else None
        filepath = bpy.path.abspath(self.filepath)
        if not Path(filepath).suffix:
            filepath += ".npz"
        try:
            model, path = train_skin_model(filepath, [Path(synth)] if synth else [], images or None,
                                           bpy.path.abspath(self.masks) or None, every=self.every, base=base)
        except (InputError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        if hasattr(scene, "articula_track"):
            scene.articula_track.skin_model = str(path)
        self.report({"INFO"}, f"learnt {int(model.skin.sum())} skin and {int(model.nonskin.sum())} other pixels; "
                              f"wrote {path}")
        return {"FINISHED"}


class ARTICULA_OT_prepare_silhouettes(bpy.types.Operator):
    """Background-subtract the footage of the scene's cameras (or of a calibration file's): one video or image \
folder per camera → silhouette folders, the plates used and a contact sheet to check them (the silhouettes command)"""

    bl_idname = "articula.prepare_silhouettes"
    bl_label = "Prepare Silhouettes"
    bl_options = {"REGISTER"}

    footage: StringProperty(name="Footage", subtype="DIR_PATH",
                            description="Folder with one video (cam01.mp4) or image folder (cam01/) per camera")
    calibration: StringProperty(name="Calibration", subtype="FILE_PATH",
                                description="Calibration file; empty: the scene's cameras")
    backgrounds: StringProperty(name="Plates", subtype="DIR_PATH",
                                description="Folder of background plates <camera>.png; empty: estimated from the "
                                            "footage (temporal median: someone still for over half the clip stays)")
    output: StringProperty(name="Output", subtype="DIR_PATH", default="//silhouettes",
                           description="Folder for the silhouettes, plates, calibration and contact sheet; "
                                       "the Track dialog's Silhouettes folder")
    width: IntProperty(name="Width", default=0, min=0, description="Silhouette width in pixels; 0: the footage's")
    frames: IntProperty(name="Frames", default=0, min=0, description="Frames to prepare; 0: all")
    size_policy: EnumProperty(name="Other Sizes", default="stop", items=[
        ("stop", "Stop", "Frames of another size than calibrated stop with a message"),
        ("scale", "Scale", "Scale the cameras to the frames (same aspect ratio)"),
        ("crop", "Crop or Pad", "The frames are a centred crop or pad: the principal point moves")])

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        from ..blender.cameras import rig_from_blender
        from ..body.calibration_io import read_calibration
        from ..tracking.footage import prepare_silhouettes

        output = bpy.path.abspath(self.output)
        try:
            if not self.footage:
                raise InputError("choose the footage folder (one video or image folder per camera)",
                                 source="Prepare Silhouettes")
            rig = (read_calibration(bpy.path.abspath(self.calibration)) if self.calibration
                   else rig_from_blender(context.scene))
            summary = prepare_silhouettes(rig, bpy.path.abspath(self.footage), output,
                                          backgrounds=bpy.path.abspath(self.backgrounds) or None,
                                          width=self.width or None, count=self.frames or None,
                                          size_policy=self.size_policy)
        except (InputError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        flagged = [f"{name}: {camera['flag']}" for name, camera in summary["cameras"].items() if camera.get("flag")]
        self.report({"WARNING"} if flagged else {"INFO"},
                    f"{summary['frames']} frames × {len(summary['cameras'])} cameras in {output}; contact sheet "
                    f"{summary['contact_sheet']}" + (f"; flagged: {'; '.join(flagged)}" if flagged else ""))
        return {"FINISHED"}


class ARTICULA_OT_jump_to_frame(bpy.types.Operator):
    """Go to this frame"""

    bl_idname = "articula.jump_to_frame"
    bl_label = "Jump to Frame"
    bl_options = {"REGISTER"}

    frame: IntProperty(name="Frame")

    def execute(self, context):
        context.scene.frame_set(self.frame)
        return {"FINISHED"}


class ARTICULA_OT_next_flagged_frame(bpy.types.Operator):
    """Go to the next (or previous) frame flagged for review on the active armature"""

    bl_idname = "articula.next_flagged_frame"
    bl_label = "Next Flagged Frame"
    bl_options = {"REGISTER"}

    previous: BoolProperty(name="Previous", default=False)

    @classmethod
    def poll(cls, context):
        return bool(review_list(context.active_object)) if context.active_object is not None else False

    def execute(self, context):
        frames = [frame for frame, _ in review_list(context.active_object)]
        current = context.scene.frame_current
        candidates = [f for f in frames if f < current] if self.previous else [f for f in frames if f > current]
        if not candidates:
            self.report({"INFO"}, "no flagged frame " + ("before" if self.previous else "after") + f" {current}")
            return {"CANCELLED"}
        context.scene.frame_set(candidates[-1] if self.previous else candidates[0])
        return {"FINISHED"}


def has_review(obj):
    """Whether ``obj`` carries the review flags of a track (any reason, possibly no frames)."""
    return obj is not None and obj.type == "ARMATURE" and any(REVIEW_PROP.format(r) in obj for r in REASONS)


class ARTICULA_PT_track(SidebarSubPanel, bpy.types.Panel):
    """Markerless tracking with layered particle filters."""

    bl_idname = "ARTICULA_PT_track"
    bl_label = "Track"

    def draw(self, context):
        layout = self.layout
        layout.operator(ARTICULA_OT_prepare_silhouettes.bl_idname, icon="IMAGE_ALPHA")
        layout.operator(ARTICULA_OT_track.bl_idname, icon="CON_TRACKTO")
        settings = getattr(context.scene, "articula_uncertainty", None)
        if settings is not None:
            box = layout.box()
            box.prop(settings, "show")
            row = box.row(align=True)
            row.enabled = settings.show
            row.prop(settings, "low_mm")
            row.prop(settings, "high_mm")
            box.label(text="mm: blue ≤ low, green, yellow, red ≥ high")
        obj = context.active_object
        if not has_review(obj):
            return
        flagged = review_list(obj)
        box = layout.box()
        box.label(text=f"{len(flagged)} frames flagged for review", icon="VIEWZOOM")
        counts = {reason: len(obj.get(REVIEW_PROP.format(reason), ())) for reason in REASONS}
        for reason, text in REASONS.items():
            if counts[reason]:
                box.label(text=f"{counts[reason]}: {text}", icon=REASON_ICONS[reason])
        if not flagged:
            return
        row = box.row(align=True)
        row.operator(ARTICULA_OT_next_flagged_frame.bl_idname, text="Previous", icon="TRIA_LEFT").previous = True
        row.operator(ARTICULA_OT_next_flagged_frame.bl_idname, text="Next", icon="TRIA_RIGHT").previous = False
        col = box.column(align=True)
        for frame, reasons in flagged[:MAX_LISTED]:
            col.operator(ARTICULA_OT_jump_to_frame.bl_idname, text=f"Frame {frame}: "
                         + ", ".join(REASONS[r] for r in reasons), icon=REASON_ICONS[reasons[0]],
                         depress=frame == context.scene.frame_current).frame = frame
        if len(flagged) > MAX_LISTED:
            box.label(text=f"… {len(flagged) - MAX_LISTED} more: use Previous / Next")


class ARTICULA_PT_track_detector(SidebarSubPanel, bpy.types.Panel):
    """The part detector of the detector-driven presets: the scene's skin colour model and its training."""

    bl_idname = "ARTICULA_PT_track_detector"
    bl_label = "Part Detector (DD-HPF presets)"
    bl_parent_id = ARTICULA_PT_track.bl_idname

    def draw(self, context):
        layout = self.layout
        settings = getattr(context.scene, "articula_track", None)
        if settings is not None:
            layout.prop(settings, "skin_model")
        layout.operator(ARTICULA_OT_train_skin_colour.bl_idname, icon="COLOR")
        layout.label(text="RGB footage: the cameras' or the Track dialog's folder")


classes = (ArticulaUncertaintySettings, ArticulaTrackSettings, ARTICULA_OT_prepare_silhouettes, ARTICULA_OT_track,
           ARTICULA_OT_train_skin_colour,
           ARTICULA_OT_jump_to_frame, ARTICULA_OT_next_flagged_frame, ARTICULA_PT_track, ARTICULA_PT_track_detector)


def register_properties():
    bpy.types.Scene.articula_uncertainty = PointerProperty(type=ArticulaUncertaintySettings)
    bpy.types.Scene.articula_track = PointerProperty(type=ArticulaTrackSettings)


def unregister_properties():
    for name in ("articula_track", "articula_uncertainty"):
        if hasattr(bpy.types.Scene, name):
            delattr(bpy.types.Scene, name)
