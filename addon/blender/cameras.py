"""Calibrated cameras <-> Blender camera objects.

Blender's pinhole model: with horizontal sensor fit ``fx = lens * W / sensor_width``,
``fy = fx / ycor`` where ``ycor = pixel_aspect_y / pixel_aspect_x``, and the principal point
moves by ``shift_x * W`` pixels left and ``shift_y * W / ycor`` rows down.  Blender puts pixel
centres at half-integers, OpenCV at integers, hence the 0.5 offsets.  A Blender camera looks
down its local -Z with +Y up; OpenCV looks down +Z with +Y down.

A scene has one render resolution and pixel aspect, but the cameras of a rig need not share
them.  Every camera object made here therefore keeps its own calibrated image size and pixel
aspect in the custom properties ``articula_resolution`` and ``articula_pixel_aspect`` (and its
distortion, which has no Blender counterpart, in ``articula_dist``); :func:`use_camera` puts a
camera's settings on the scene before rendering through it.
"""

import bpy
import numpy as np
from mathutils import Matrix

from ..body.cameras import Camera, CameraRig
from ..body.errors import InputError

DIST_PROPERTY = "articula_dist"
RESOLUTION_PROPERTY = "articula_resolution"
PIXEL_ASPECT_PROPERTY = "articula_pixel_aspect"
_OPENCV_TO_BLENDER_AXES = np.diag([1.0, -1.0, -1.0])


def _pixel_aspect(camera):
    """Blender pixel aspect (x, y), both >= 1, that gives ``fy / fx``."""
    ycor = camera.K[0, 0] / camera.K[1, 1]
    return (1.0, ycor) if ycor >= 1.0 else (1.0 / ycor, 1.0)


def stored_settings(obj):
    """``((width, height), (aspect_x, aspect_y))`` stored on a camera object, or ``None``.

    Cameras made by hand in Blender have none; they render at the scene's settings.
    """
    size, aspect = obj.get(RESOLUTION_PROPERTY), obj.get(PIXEL_ASPECT_PROPERTY)
    if size is None or aspect is None:
        return None
    try:
        width, height = (int(value) for value in size)
        aspect_x, aspect_y = (float(value) for value in aspect)
    except (TypeError, ValueError):
        raise InputError(f"expected two numbers in {RESOLUTION_PROPERTY!r} and {PIXEL_ASPECT_PROPERTY!r}",
                         source=obj.name, where="custom properties") from None
    if width <= 0 or height <= 0 or not (aspect_x > 0 and aspect_y > 0):
        raise InputError(f"stored size {width}x{height} or pixel aspect {aspect_x}:{aspect_y} is not positive",
                         source=obj.name, where="custom properties")
    return (width, height), (aspect_x, aspect_y)


class use_camera:  # noqa: N801 - used like a function
    """Render through ``obj`` at its calibrated size and pixel aspect.

    Calling it sets ``scene.camera`` and, where ``obj`` stores its settings, the scene's
    resolution (at 100 %) and pixel aspect.  As a context manager it restores the previous
    settings on exit; called plainly, call :meth:`restore` (or the returned object) to undo::

        with use_camera(scene, obj):
            bpy.ops.render.render(write_still=True)
    """

    def __init__(self, scene, obj):
        if obj.type != "CAMERA":
            raise InputError("not a camera", source=obj.name, where="type")
        render = scene.render
        self.scene, self.obj = scene, obj
        self._saved = (scene.camera, render.resolution_x, render.resolution_y, render.resolution_percentage,
                       render.pixel_aspect_x, render.pixel_aspect_y)
        settings = stored_settings(obj)
        scene.camera = obj
        if settings is not None:
            (render.resolution_x, render.resolution_y), (render.pixel_aspect_x, render.pixel_aspect_y) = settings
            render.resolution_percentage = 100

    def restore(self):
        render = self.scene.render
        (self.scene.camera, render.resolution_x, render.resolution_y, render.resolution_percentage,
         render.pixel_aspect_x, render.pixel_aspect_y) = self._saved

    __call__ = restore

    def __enter__(self):
        return self.obj

    def __exit__(self, *exc):
        self.restore()
        return False


def create_blender_camera(scene, camera, collection=None, clip_start=0.05, clip_end=100.0, make_active=True):
    """A Blender camera object reproducing ``camera``, with its size and pixel aspect stored on it.

    With ``make_active`` the scene renders through it at its calibrated settings afterwards.
    """
    data = bpy.data.cameras.new(camera.name)
    data.type = "PERSP"
    data.sensor_fit = "HORIZONTAL"
    fx, fy, cx, cy = camera.K[0, 0], camera.K[1, 1], camera.K[0, 2], camera.K[1, 2]
    data.lens = fx * data.sensor_width / camera.width
    ycor = fx / fy
    data.shift_x = (camera.width / 2 - 0.5 - cx) / camera.width
    data.shift_y = (cy - camera.height / 2 + 0.5) * ycor / camera.width
    data.clip_start, data.clip_end = clip_start, clip_end

    obj = bpy.data.objects.new(camera.name, data)
    (collection or scene.collection).objects.link(obj)
    rotation = camera.R.T @ _OPENCV_TO_BLENDER_AXES
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation, camera.center
    obj.matrix_world = Matrix(pose.tolist())
    obj[DIST_PROPERTY] = [float(value) for value in camera.dist]
    obj[RESOLUTION_PROPERTY] = [int(camera.width), int(camera.height)]
    obj[PIXEL_ASPECT_PROPERTY] = [float(value) for value in _pixel_aspect(camera)]
    if make_active:
        use_camera(scene, obj)
    return obj


def camera_from_blender(obj, scene):
    """The calibrated camera that ``obj`` renders (pose, intrinsics, stored distortion).

    Size and pixel aspect come from the object's stored settings, else from ``scene``'s render
    settings (a camera made by hand in Blender).
    """
    if obj.type != "CAMERA" or obj.data.type != "PERSP":
        raise InputError("not a perspective camera", source=obj.name, where="type")
    data, render = obj.data, scene.render
    settings = stored_settings(obj)
    if settings is not None:
        (width, height), (aspect_x, aspect_y) = settings
    else:
        width = round(render.resolution_x * render.resolution_percentage / 100)
        height = round(render.resolution_y * render.resolution_percentage / 100)
        aspect_x, aspect_y = render.pixel_aspect_x, render.pixel_aspect_y
    ycor = aspect_y / aspect_x
    fit = data.sensor_fit
    if fit == "AUTO":
        fit = "HORIZONTAL" if aspect_x * width >= aspect_y * height else "VERTICAL"
    sensor = data.sensor_height if data.sensor_fit == "VERTICAL" else data.sensor_width
    viewfac = width if fit == "HORIZONTAL" else ycor * height
    fx = data.lens * viewfac / sensor
    K = [[fx, 0.0, width / 2 - 0.5 - data.shift_x * viewfac],
         [0.0, fx / ycor, height / 2 - 0.5 + data.shift_y * viewfac / ycor],
         [0.0, 0.0, 1.0]]

    scene.view_layers[0].update()  # matrix_world lags behind edits of location and rotation
    rotation = np.array(obj.matrix_world.to_quaternion().to_matrix()) @ _OPENCV_TO_BLENDER_AXES
    center = np.array(obj.matrix_world.translation)
    dist = list(obj.get(DIST_PROPERTY, [0.0] * 5))
    R = rotation.T
    return Camera(obj.name, width, height, K, dist, R, -R @ center)


def create_rig(scene, rig, collection=None):
    """Blender camera objects for every camera of ``rig``, each with its own size and pixel aspect.

    The scene renders through the first camera at its settings; :func:`use_camera` switches.
    """
    objects = [create_blender_camera(scene, camera, collection, make_active=False) for camera in rig]
    if objects:
        use_camera(scene, objects[0])
    return objects


def rig_from_blender(scene, names=None):
    """The rig of the scene's camera objects (all, sorted by name, or those in ``names``, in order)."""
    if names is None:
        names = sorted(obj.name for obj in scene.objects if obj.type == "CAMERA")
    missing = [name for name in names if name not in scene.objects]
    if missing:
        raise InputError(f"no such camera object: {', '.join(missing)}", source=scene.name, where="names")
    return CameraRig([camera_from_blender(scene.objects[name], scene) for name in names])
