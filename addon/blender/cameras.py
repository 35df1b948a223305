"""Calibrated cameras <-> Blender camera objects.

Blender's pinhole model: with horizontal sensor fit ``fx = lens * W / sensor_width``,
``fy = fx / ycor`` where ``ycor = pixel_aspect_y / pixel_aspect_x``, and the principal point
moves by ``shift_x * W`` pixels left and ``shift_y * W / ycor`` rows down.  Blender puts pixel
centres at half-integers, OpenCV at integers, hence the 0.5 offsets.  A Blender camera looks
down its local -Z with +Y up; OpenCV looks down +Z with +Y down.  Distortion has no Blender
counterpart and is kept in the object's ``articula_dist`` custom property.
"""

import bpy
import numpy as np
from mathutils import Matrix

from ..body.cameras import Camera, CameraRig
from ..body.errors import InputError

DIST_PROPERTY = "articula_dist"
_OPENCV_TO_BLENDER_AXES = np.diag([1.0, -1.0, -1.0])


def _pixel_aspect(camera):
    """Blender pixel aspect (x, y), both >= 1, that gives ``fy / fx``."""
    ycor = camera.K[0, 0] / camera.K[1, 1]
    return (1.0, ycor) if ycor >= 1.0 else (1.0 / ycor, 1.0)


def create_blender_camera(scene, camera, collection=None, clip_start=0.05, clip_end=100.0):
    """A Blender camera object reproducing ``camera``; sets the scene's resolution and pixel aspect."""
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

    render = scene.render
    render.resolution_x, render.resolution_y, render.resolution_percentage = camera.width, camera.height, 100
    render.pixel_aspect_x, render.pixel_aspect_y = _pixel_aspect(camera)
    return obj


def camera_from_blender(obj, scene):
    """The calibrated camera that ``obj`` renders in ``scene`` (pose, intrinsics, stored distortion)."""
    if obj.type != "CAMERA" or obj.data.type != "PERSP":
        raise InputError("not a perspective camera", source=obj.name, where="type")
    data, render = obj.data, scene.render
    width = round(render.resolution_x * render.resolution_percentage / 100)
    height = round(render.resolution_y * render.resolution_percentage / 100)
    ycor = render.pixel_aspect_y / render.pixel_aspect_x
    fit = data.sensor_fit
    if fit == "AUTO":
        fit = "HORIZONTAL" if render.pixel_aspect_x * width >= render.pixel_aspect_y * height else "VERTICAL"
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
    """Blender camera objects for every camera of ``rig``; they must share size and pixel aspect."""
    first = rig[0]
    for camera in rig:
        if (camera.width, camera.height) != (first.width, first.height) or not np.isclose(
                camera.K[0, 0] / camera.K[1, 1], first.K[0, 0] / first.K[1, 1], rtol=1e-9):
            raise InputError("a Blender scene renders all cameras at one resolution and pixel aspect; "
                             f"{camera.name} differs from {first.name}", source="rig", where=camera.name)
    return [create_blender_camera(scene, camera, collection) for camera in rig]


def rig_from_blender(scene, names=None):
    """The rig of the scene's camera objects (all, sorted by name, or those in ``names``, in order)."""
    if names is None:
        names = sorted(obj.name for obj in scene.objects if obj.type == "CAMERA")
    missing = [name for name in names if name not in scene.objects]
    if missing:
        raise InputError(f"no such camera object: {', '.join(missing)}", source=scene.name, where="names")
    return CameraRig([camera_from_blender(scene.objects[name], scene) for name in names])
