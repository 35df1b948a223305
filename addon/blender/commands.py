"""Scene-level actions shared by the UI operators and the headless runner: their door to bpy.

Each function takes plain arguments, does the work on the current scene and returns what it
made; bad input raises :class:`InputError` before the scene is touched.  The file itself is
opened, reset and saved here (:func:`open_blend`, :func:`reset_scene`, :func:`save_blend`), its
armatures found (:func:`find_armature`), and a failed action undone (:class:`rollback`).
"""

import shutil
from pathlib import Path

import bpy

from ..body.body_mesh import default_body_mesh
from ..body.calibration_io import read_calibration, write_calibration
from ..body.errors import InputError
from ..body.fileio import atomic_path
from ..body.motion_io import read_motion
from ..body.retarget import retarget
from ..body.skeleton import default_skeleton
from . import armature, cameras, mesh


# ID collections an action may add to; new IDs are removed (objects first) when it fails.
ROLLBACK_COLLECTIONS = ("objects", "meshes", "armatures", "cameras", "actions", "materials", "movieclips", "scenes")


class rollback:  # noqa: N801 - used like a function
    """Remove the data-blocks added inside the ``with`` block when it raises."""

    def __enter__(self):
        self.before = {name: set(getattr(bpy.data, name)[:]) for name in ROLLBACK_COLLECTIONS}
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            for name in ROLLBACK_COLLECTIONS:
                ids = getattr(bpy.data, name)
                for block in [b for b in ids if b not in self.before[name]]:
                    ids.remove(block)
        return False


def open_blend(path):
    """Open a .blend file; returns its scene."""
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found", source=path)
    bpy.ops.wm.open_mainfile(filepath=str(path))
    return bpy.context.scene


def reset_scene():
    """Start an empty file (no default cube); returns its scene."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


def current_scene(fresh_unless_open=False):
    """The scene of the open file; with ``fresh_unless_open`` an empty one when no .blend was opened."""
    if fresh_unless_open and not bpy.data.filepath:
        return reset_scene()
    return bpy.context.scene


def find_armature(name=None, scene=None, animated=False):
    """The armature object ``name`` (of ``scene``, or of the file), or without a name the first
    animated one (``animated``); InputError naming the file otherwise."""
    objects = scene.objects if scene is not None else bpy.data.objects
    source = bpy.data.filepath or (scene.name if scene is not None else "the file")
    if name:
        obj = objects.get(name)
        if obj is None or obj.type != "ARMATURE":
            raise InputError(f"no armature object {name!r} in the scene", source=source, where="--armature")
        return obj
    for obj in objects:
        if obj.type == "ARMATURE" and (not animated or (obj.animation_data and obj.animation_data.action)):
            return obj
    raise InputError(f"no {'animated ' if animated else ''}armature in the file", source=source)


def import_motion(path, skeleton_path=None, units=None, fps=None, with_mesh=True, scene=None, name=None):
    """Read a BVH or ASF/AMC file, retarget it to the body model and bake it on a new armature.

    Returns ``(armature_object, action, retargeted)``; the scene's frame range and rate follow
    the motion.  ``units`` is the file's length unit where it cannot be told from the file.
    """
    options = {}
    if units:
        options["units"] = units
    if fps:
        options["fps"] = fps
    motion = read_motion(path, skeleton_path=skeleton_path, **options)
    result = retarget(motion, default_skeleton())
    scene = scene or bpy.context.scene
    label = name or Path(path).stem
    obj = armature.create_armature(result.skeleton, result.bone_lengths, name=label, collection=scene.collection)
    action = armature.bake_poses(obj, result.poses, frame_start=1, action_name=f"{label} motion")
    if with_mesh:
        mesh.create_body_object(default_body_mesh(result.skeleton, result.bone_lengths), obj,
                                name=f"{label} body", collection=scene.collection)
    set_frame_range(scene, len(result.poses), result.fps)
    return obj, action, result


def set_frame_range(scene, frames, fps):
    """Scene frames 1…frames at ``fps`` (fractional rates through fps_base)."""
    scene.frame_start = 1
    scene.frame_end = frames
    scene.render.fps = max(1, int(round(fps)))
    scene.render.fps_base = scene.render.fps / fps


def scene_fps(scene):
    """The scene's frame rate (fractional rates through fps_base)."""
    return scene.render.fps / scene.render.fps_base


def import_calibration(path, format=None, units=None, scene=None):
    """Create Blender cameras matching a calibration file; returns the camera objects."""
    rig = read_calibration(path, format=format, units=units)
    return cameras.create_rig(scene or bpy.context.scene, rig)


def export_calibration(path, format, names=None, units=None, scene=None):
    """Write the scene's calibrated cameras (all, or ``names``) to a calibration file."""
    rig = cameras.rig_from_blender(scene or bpy.context.scene, names=names)
    write_calibration(path, rig, format, units=units)
    return rig


def save_blend(path):
    """Save the open file as ``path`` through a temporary file and a rename."""
    path = Path(path).resolve()
    with atomic_path(path) as tmp:
        tmp.unlink()  # an existing target would make Blender keep a .blend1 backup of it
        try:
            bpy.ops.wm.save_as_mainfile(filepath=str(tmp), copy=True, compress=False)
        except RuntimeError:  # Blender says only "No such file or directory", whatever the cause
            raise InputError(f"Blender could not write the file (disk full or folder unwritable? "
                             f"{shutil.disk_usage(path.parent).free >> 20} MiB free)", source=path,
                             where="output") from None
        if not tmp.exists() or tmp.stat().st_size == 0:
            raise InputError("Blender did not write the file", source=path)
    return path


def render_previews(out_dir, camera_objects, width=320, height=240, scene=None):
    """Workbench renders of the current frame through each camera; returns the PNG paths.

    Each camera renders at its own calibrated size and pixel aspect, scaled (as a whole
    percentage) to about ``width`` pixels across; ``height`` follows the camera's aspect.
    The scene's camera and render size are restored afterwards.
    """
    scene = scene or bpy.context.scene
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "FLAT"
    scene.display.shading.color_type = "MATERIAL"
    scene.render.image_settings.file_format = "PNG"
    paths = []
    for obj in camera_objects:
        with cameras.use_camera(scene, obj):
            full_width = scene.render.resolution_x * scene.render.resolution_percentage / 100
            scene.render.resolution_percentage = max(1, int(round(100 * width / full_width)))
            target = Path(out_dir) / f"preview_{obj.name}.png"
            with atomic_path(target) as tmp:
                scene.render.filepath = str(tmp)
                bpy.ops.render.render(write_still=True)
        paths.append(target)
    return paths
