"""Operators of the Articula sidebar and of File > Import / Export.

Each operator is a thin wrapper over :mod:`addon.blender.commands` or the ``addon.blender``
helpers: it turns its properties into arguments, reports :class:`InputError` (and, for file
writes, :class:`OSError`) as an ERROR and returns ``{'CANCELLED'}``.  Whatever a failed call
had already added to the file is removed again (:class:`addon.blender.commands.rollback`), so a cancelled operator
leaves the scene as it was.  ``execute`` is all that runs headless; ``invoke`` (the file
browser of :class:`ImportHelper` / :class:`ExportHelper`) only runs in the GUI.

In background mode Blender turns an ERROR report into a ``RuntimeError`` raised by the
``bpy.ops`` call, carrying the message.
"""

import os
from pathlib import Path

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ..blender import commands, footage
from ..blender import mesh as blender_mesh
from ..blender.armature import create_armature
from ..body.body_mesh import default_body_mesh
from ..body.calibration_io import FORMATS, UNITS
from ..body.errors import InputError
from ..body.motion_io import find_asf
from ..body.skeleton import default_skeleton
from ..body.tracker_body import check_poses

MOTION_UNITS = (
    ("AUTO", "Auto", "BVH: guessed from the skeleton's size; AMC: inches (CMU)"),
    ("m", "Metres", ""),
    ("cm", "Centimetres", ""),
    ("mm", "Millimetres", ""),
    ("inch", "Inches", ""),
)
CALIBRATION_UNITS = (("AUTO", "Auto", "The format's own unit: " + ", ".join(
                         f"{f.label} {f.units}" for f in FORMATS.values())),
                     *((unit, label, "") for unit, (label, _) in UNITS.items()))
CALIBRATION_EXTENSIONS = {name: f.suffix for name, f in FORMATS.items()}
_FORMAT_ITEMS = tuple((name, f.label, f"{f.label} calibration") for name, f in FORMATS.items())
_CALIBRATION_GLOB = ";".join(dict.fromkeys(p for f in FORMATS.values() for p in f.patterns))

def _user_units(value):
    return None if value == "AUTO" else value


def _make_active(context, obj):
    view_layer = context.view_layer
    view_layer.update()  # drops objects a rollback removed
    if obj.name not in view_layer.objects:
        return
    for other in view_layer.objects:
        if other.select_get():
            other.select_set(False)
    obj.select_set(True)
    view_layer.objects.active = obj


def add_body(context, height_scale=1.0, with_mesh=True):
    """Armature (and generated body mesh) of the default skeleton, bone lengths scaled."""
    skeleton = default_skeleton()
    lengths = skeleton.default_lengths * height_scale
    collection = context.collection or context.scene.collection
    armature_obj = create_armature(skeleton, lengths, name="Articula Body", collection=collection)
    body_obj = None
    if with_mesh:
        body_obj = blender_mesh.create_body_object(default_body_mesh(skeleton, lengths), armature_obj,
                                                   name="Articula Body Mesh", collection=collection)
    return armature_obj, body_obj


class ARTICULA_OT_add_default_body(bpy.types.Operator):
    """Add the default body model: an Articula armature and its generated body mesh, at the origin"""

    bl_idname = "articula.add_default_body"
    bl_label = "Add Default Body"
    bl_options = {"REGISTER", "UNDO"}

    height_scale: FloatProperty(
        name="Height Scale",
        description="Subject size relative to the default body (all bone lengths are scaled)",
        default=1.0, min=0.8, max=1.2, step=1, precision=3,
    )
    with_mesh: BoolProperty(name="Body Mesh", description="Also add the generated body mesh", default=True)

    def execute(self, context):
        try:
            with commands.rollback():
                armature_obj, _ = add_body(context, self.height_scale, self.with_mesh)
        except InputError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        _make_active(context, armature_obj)
        return {"FINISHED"}


class _restore_rig_target:  # noqa: N801 - used like a function
    """Put a mesh's parent, transform, vertex groups and modifiers back if rigging fails."""

    def __init__(self, obj):
        self.obj = obj

    def __enter__(self):
        obj = self.obj
        self.parent, self.parent_type = obj.parent, obj.parent_type
        self.matrix_basis = obj.matrix_basis.copy()  # local, unlike matrix_world never stale
        self.parent_inverse = obj.matrix_parent_inverse.copy()
        self.groups = {group.name for group in obj.vertex_groups}
        self.modifiers = {modifier.name for modifier in obj.modifiers}
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            return False
        obj = self.obj
        for modifier in [m for m in obj.modifiers if m.name not in self.modifiers]:
            obj.modifiers.remove(modifier)
        for group in [g for g in obj.vertex_groups if g.name not in self.groups]:
            obj.vertex_groups.remove(group)
        obj.parent, obj.parent_type = self.parent, self.parent_type
        obj.matrix_parent_inverse = self.parent_inverse
        obj.matrix_basis = self.matrix_basis
        return False


class ARTICULA_OT_rig_selected_mesh(bpy.types.Operator):
    """Fit an Articula armature to the selected humanoid mesh (its unit, up axis, facing and rest pose \
found from the geometry) and bind the mesh at its own pose, replacing any old rig"""

    bl_idname = "articula.rig_selected_mesh"
    bl_label = "Rig Selected Mesh"
    bl_options = {"REGISTER", "UNDO"}

    weights: EnumProperty(name="Weights", default="HEAT", items=(
        ("HEAT", "Heat", "Blender's automatic weights, checked; the fallback where they fail"),
        ("FALLBACK", "Nearest Bone", "Geodesic nearest-bone weights smoothed over the mesh")))
    existing: EnumProperty(name="Existing Rig", default="REPLACE", items=(
        ("REPLACE", "Replace", "Remove the old parent armature, Armature modifiers and weight groups"),
        ("KEEP", "Keep and Drive", "Keep the character's own armature: bake motion onto it instead")))

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        if obj is None or obj.type != "MESH":
            cls.poll_message_set("Make a mesh object active")
            return False
        if context.mode != "OBJECT":
            cls.poll_message_set("Switch to Object Mode")
            return False
        return True

    def execute(self, context):
        if self.existing == "KEEP":
            self.report({"WARNING"}, "Keeping the character's armature: drive it with the bake (retarget) "
                                     "feature; nothing was changed")
            return {"CANCELLED"}
        active = context.active_object
        try:
            mesh_obj = blender_mesh.check_rig_target(context.selected_objects, active)
            with commands.rollback(), _restore_rig_target(mesh_obj):
                armature_obj, _, report = blender_mesh.rig_selected(
                    mesh_obj, method=self.weights.lower(), test_poses=check_poses())
        except InputError as error:
            self.report({"ERROR"}, str(error))
            _make_active(context, active)
            return {"CANCELLED"}
        _make_active(context, armature_obj)
        before = report["before"]
        replaced = [f"parent {before['parent_armature']}"] if before["parent_armature"] else []
        replaced += [f"{len(before['armature_modifiers'])} Armature modifiers"] if before["armature_modifiers"] else []
        left = ", ".join(item["what"] for item in report["left_out"][:4])
        self.report({"INFO"}, f"Rigged {mesh_obj.name} ({report['unit']}, arms {report['rest_pose']['larm']['pose']}, "
                              f"{report['weights']} weights" + (f"; replaced {', '.join(replaced)}" if replaced else "")
                    + (f"; left out {left}" if left else "") + ")")
        return {"FINISHED"}


class ARTICULA_OT_import_motion(bpy.types.Operator, ImportHelper):
    """Import a BVH or ASF/AMC motion, retargeted onto a new Articula armature"""

    bl_idname = "articula.import_motion"
    bl_label = "Import Motion"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".bvh"
    filter_glob: StringProperty(default="*.bvh;*.amc", options={"HIDDEN"})
    asf_filepath: StringProperty(
        name="ASF Skeleton",
        description="Skeleton file of an AMC motion (empty: the matching .asf beside the AMC file)",
        subtype="FILE_PATH",
    )
    units: EnumProperty(name="Units", description="Length unit of the file", items=MOTION_UNITS, default="AUTO")
    amc_fps: FloatProperty(name="AMC Frame Rate", description="Frame rate of an AMC motion (CMU: 120)",
                           default=120.0, min=1.0, soft_max=480.0)
    with_mesh: BoolProperty(name="Body Mesh", description="Also add the body mesh skinned to the armature",
                            default=True)

    def execute(self, context):
        path = Path(bpy.path.abspath(self.filepath))
        is_amc = path.suffix.lower() == ".amc"
        skeleton_path = None
        if is_amc:
            skeleton_path = bpy.path.abspath(self.asf_filepath) if self.asf_filepath else find_asf(path)
        try:
            with commands.rollback():
                obj, _, result = commands.import_motion(
                    path, skeleton_path=skeleton_path, units=_user_units(self.units),
                    fps=self.amc_fps if is_amc else None, with_mesh=self.with_mesh, scene=context.scene)
        except InputError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        _make_active(context, obj)
        self.report({"INFO"}, f"Imported {len(result.poses)} frames onto {obj.name}")
        return {"FINISHED"}


class ARTICULA_OT_import_calibration(bpy.types.Operator, ImportHelper):
    """Create cameras from a calibration file (or an EasyMocap folder with intri.yml and extri.yml)"""

    bl_idname = "articula.import_calibration"
    bl_label = "Import Calibration"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".yml"
    filter_glob: StringProperty(default=_CALIBRATION_GLOB, options={"HIDDEN"})
    format: EnumProperty(name="Format", description="Calibration layout of the file",
                         items=(("AUTO", "Auto", "Tell the format from the file's name and content"),
                                *_FORMAT_ITEMS), default="AUTO")
    units: EnumProperty(name="Units", description="Unit of the camera translations",
                        items=CALIBRATION_UNITS, default="AUTO")

    def execute(self, context):
        path = bpy.path.abspath(self.filepath)
        try:
            with commands.rollback():
                cameras = commands.import_calibration(path, format=_user_units(self.format),
                                                      units=_user_units(self.units), scene=context.scene)
        except InputError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        if context.scene.camera is None and cameras:
            context.scene.camera = cameras[0]
        self.report({"INFO"}, f"Imported {len(cameras)} cameras")
        return {"FINISHED"}


class ARTICULA_OT_export_calibration(bpy.types.Operator, ExportHelper):
    """Write the scene's cameras (or the selected ones) to a calibration file"""

    bl_idname = "articula.export_calibration"
    bl_label = "Export Calibration"
    bl_options = {"REGISTER", "UNDO"}

    filter_glob: StringProperty(default=_CALIBRATION_GLOB, options={"HIDDEN"})
    format: EnumProperty(name="Format", description="Calibration layout to write", items=_FORMAT_ITEMS,
                         default="pose2sim")
    units: EnumProperty(name="Units", description="Unit of the camera translations",
                        items=CALIBRATION_UNITS, default="AUTO")
    selected_only: BoolProperty(name="Selected Cameras Only",
                                description="Write the selected cameras only (default: every camera of the scene)",
                                default=False)

    @property
    def filename_ext(self):
        return CALIBRATION_EXTENSIONS.get(self.format, ".yml")

    def check(self, context):
        filepath = calibration_filepath(self.filepath, self.format)
        if filepath != self.filepath:
            self.filepath = filepath
            return True
        return False

    def execute(self, context):
        path = bpy.path.abspath(self.filepath)
        names = None
        if self.selected_only:
            names = sorted(obj.name for obj in context.selected_objects if obj.type == "CAMERA")
        try:
            if names == [] or not any(obj.type == "CAMERA" for obj in context.scene.objects):
                raise InputError("no cameras to export" + (" (none selected)" if self.selected_only else ""),
                                 source=context.scene.name)
            rig = commands.export_calibration(path, self.format, names=names, units=_user_units(self.units),
                                              scene=context.scene)
        except (InputError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Wrote {len(rig)} cameras to {path}")
        return {"FINISHED"}


FOOTAGE_KINDS = (("composite", "Composite", "Camera images: background-subtracted for tracking"),
                 ("silhouette", "Silhouettes", "Foreground masks, used as they are"),
                 ("rgb", "RGB", "The subject alone on black"))


class ARTICULA_OT_attach_footage(bpy.types.Operator):
    """Show an image sequence behind each camera as a movie clip: <folder>/<camera>/<kind>/000001.png …; \
Track reads the footage from there"""

    bl_idname = "articula.attach_footage"
    bl_label = "Attach Footage"
    bl_options = {"REGISTER", "UNDO"}

    directory: StringProperty(name="Footage Folder", subtype="DIR_PATH",
                              description="Folder holding one folder per camera, named as the camera")
    kind: EnumProperty(name="Images", items=FOOTAGE_KINDS, default="composite")

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        folder = Path(bpy.path.abspath(self.directory))
        cameras = sorted((obj for obj in context.scene.objects if obj.type == "CAMERA"), key=lambda o: o.name)
        found = [obj for obj in cameras if (folder / obj.name / self.kind).is_dir()]
        try:
            if not found:
                raise InputError(f"no folder <camera>/{self.kind}/ for any of the scene's cameras "
                                 f"({', '.join(o.name for o in cameras) or 'none'})", source=str(folder))
            with commands.rollback():
                clips = footage.attach_footage(found, folder, self.kind)
        except InputError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        missing = sorted({o.name for o in cameras} - {o.name for o in found})
        self.report({"WARNING"} if missing else {"INFO"}, f"Attached {len(clips)} clips"
                    + (f"; no footage for {', '.join(missing)}" if missing else ""))
        return {"FINISHED"}


class ARTICULA_OT_add_synthetic_take(bpy.types.Operator):
    """Synthesise the demo's multi-action take of the default body (walk, wave, jump, punch, crouch) through a \
camera ring into a folder, and build it here: the armature with the ground truth, the body mesh, the cameras with \
their footage, action markers; optionally a labelled training take in its own scene"""

    bl_idname = "articula.add_synthetic_take"
    bl_label = "Add Synthetic Take"
    bl_options = {"REGISTER", "UNDO"}

    directory: StringProperty(name="Footage Folder", subtype="DIR_PATH", default="//synthetic_take",
                              description="Where the footage, calibration and ground truth are written")
    frames: IntProperty(name="Frames", default=150, min=5, soft_max=600)
    cameras: IntProperty(name="Cameras", default=4, min=1, max=16)
    width: IntProperty(name="Width", default=640, min=16, soft_max=1920)
    height: IntProperty(name="Height", default=480, min=16, soft_max=1080)
    seed: IntProperty(name="Seed", default=0, min=0)
    training_take: BoolProperty(name="Training Take", default=True,
                                description="Also add the scene 'Training take': a labelled procedural take with "
                                            "action:<label> markers for Train Actions")

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        from ..blender.demo import build_training_take

        scene, wm = context.scene, context.window_manager
        wm.progress_begin(0, self.frames)
        rendered = [0]

        def progress(message):
            rendered[0] += 1
            wm.progress_update(min(self.frames, rendered[0] * 8))

        try:
            with commands.rollback():
                made = footage.build_synthetic_scene(
                    Path(bpy.path.abspath(self.directory)), segments=footage.demo_segments(self.frames),
                    n_cameras=self.cameras, width=self.width, height=self.height, seed=self.seed, scene=scene,
                    progress=progress)
                if self.training_take:
                    build_training_take(scene, fps=made["summary"]["fps"], seed=self.seed + 1)
        except (InputError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        if scene.camera is None:
            scene.camera = made["cameras"][0]
        scene.frame_set(scene.frame_start)
        _make_active(context, made["armature"])
        self.report({"INFO"}, f"Synthesised {len(made['poses'])} frames through {len(made['cameras'])} cameras")
        return {"FINISHED"}


def calibration_filepath(filepath, format):
    """``filepath`` with its calibration extension swapped for ``format``'s (``.qca.txt`` has two dots)."""
    name = os.path.basename(filepath)
    if not name:
        return filepath
    lower = name.lower()
    for ext in sorted(set(CALIBRATION_EXTENSIONS.values()) | {".yaml"}, key=len, reverse=True):
        if lower.endswith(ext) and len(ext) < len(name):
            filepath = filepath[: len(filepath) - len(ext)]
            break
    return filepath + CALIBRATION_EXTENSIONS.get(format, ".yml")


def menu_import(self, context):
    self.layout.operator(ARTICULA_OT_import_motion.bl_idname, text="Articula motion (.bvh/.amc)")
    self.layout.operator(ARTICULA_OT_import_calibration.bl_idname, text="Articula calibration")


def menu_export(self, context):
    self.layout.operator(ARTICULA_OT_export_calibration.bl_idname, text="Articula calibration")


classes = (
    ARTICULA_OT_add_default_body,
    ARTICULA_OT_rig_selected_mesh,
    ARTICULA_OT_import_motion,
    ARTICULA_OT_import_calibration,
    ARTICULA_OT_export_calibration,
    ARTICULA_OT_attach_footage,
    ARTICULA_OT_add_synthetic_take,
)


def register_menus():
    bpy.types.TOPBAR_MT_file_import.append(menu_import)
    bpy.types.TOPBAR_MT_file_export.append(menu_export)


def unregister_menus():
    bpy.types.TOPBAR_MT_file_import.remove(menu_import)
    bpy.types.TOPBAR_MT_file_export.remove(menu_export)
