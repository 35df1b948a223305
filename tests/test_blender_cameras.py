import cv2
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from pathlib import Path  # noqa: E402

from addon.blender import commands  # noqa: E402
from addon.blender.cameras import (  # noqa: E402
    camera_from_blender, create_blender_camera, create_rig, rig_from_blender, use_camera)
from addon.body.calibration_io import read_calibration  # noqa: E402
from addon.body.cameras import Camera, CameraRig, default_ring  # noqa: E402
from addon.body.errors import InputError  # noqa: E402

pytestmark = pytest.mark.bpy

MARKERS = np.array([[0.0, 0.0, 1.0], [0.35, -0.2, 1.45], [-0.4, 0.3, 0.6], [0.15, 0.4, 1.75], [-0.3, -0.35, 0.25]])
MARKER_RADIUS = 0.03


@pytest.fixture
def scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


def off_centre_camera():
    return Camera.look_at("offset", (2.2, -2.0, 1.2), (0.0, 0.0, 1.0), width=640, height=480, fov_deg=48.0,
                          fy=760.0, principal_point=(301.7, 262.4))


def add_markers(scene):
    import bmesh

    mesh = bpy.data.meshes.new("marker")
    sphere = bmesh.new()
    bmesh.ops.create_uvsphere(sphere, u_segments=48, v_segments=24, radius=MARKER_RADIUS)
    sphere.to_mesh(mesh)
    sphere.free()
    for index, position in enumerate(MARKERS):
        marker = bpy.data.objects.new(f"marker_{index}", mesh)
        marker.location = position.tolist()
        scene.collection.objects.link(marker)


def setup_flat_render(scene):
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.render_aa = "OFF"
    scene.display.shading.light = "FLAT"
    scene.display.shading.color_type = "SINGLE"
    scene.display.shading.single_color = (1.0, 1.0, 1.0)
    scene.view_settings.view_transform = "Standard"
    scene.render.dither_intensity = 0.0


def render_blob_centroids(scene, obj, path):
    scene.camera = obj
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    mask = (cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) > 127).astype(np.uint8)
    count, _, stats, centroids = cv2.connectedComponentsWithStats(mask)
    return centroids[1:][stats[1:, cv2.CC_STAT_AREA] > 4]


def reprojection_errors(scene, camera, path):
    obj = create_blender_camera(scene, camera)
    blobs = render_blob_centroids(scene, obj, path)
    expected = camera.project(MARKERS)
    assert len(blobs) == len(MARKERS), f"{camera.name}: {len(blobs)} blobs"
    nearest = np.linalg.norm(expected[:, None] - blobs[None], axis=-1).min(axis=1)
    bpy.data.objects.remove(obj)
    return nearest


@pytest.mark.slow
def test_render_lands_where_camera_projects(scene, tmp_path):
    setup_flat_render(scene)
    add_markers(scene)
    errors = {}
    for camera in list(default_ring(n=4)) + [off_centre_camera()]:
        errors[camera.name] = reprojection_errors(scene, camera, tmp_path / f"{camera.name}.png")
    worst = {name: round(float(e.max()), 3) for name, e in errors.items()}
    assert max(worst.values()) < 0.5, worst


def test_blender_camera_round_trip(scene):
    camera = Camera.look_at("cam", (2.2, -2.0, 1.2), (0.0, 0.0, 1.0), width=1280, height=720, fov_deg=60.0,
                            fy=1180.0, principal_point=(655.2, 349.1), dist=(-0.2, 0.05, 0.001, -0.002, 0.01))
    back = camera_from_blender(create_blender_camera(scene, camera), scene)
    assert back.name == "cam" and (back.width, back.height) == (1280, 720)
    assert np.allclose(back.K, camera.K, rtol=1e-6, atol=1e-6)
    assert np.allclose(back.R, camera.R, atol=1e-6)
    assert np.allclose(back.t, camera.t, atol=1e-6)
    assert np.allclose(back.dist, camera.dist, atol=1e-7)
    points = np.random.default_rng(0).uniform([-0.5, -0.5, 0.0], [0.5, 0.5, 1.8], (100, 3))
    assert np.max(np.abs(back.project(points) - camera.project(points))) < 1e-3


def test_rig_round_trip_by_name(scene):
    rig = default_ring(n=3)
    create_rig(scene, rig)
    back = rig_from_blender(scene, names=["cam_2", "cam_0"])
    assert back.names == ["cam_2", "cam_0"]
    assert np.allclose(back["cam_2"].center, rig["cam_2"].center, atol=1e-6)
    assert rig_from_blender(scene).names == ["cam_0", "cam_1", "cam_2"]
    with pytest.raises(InputError, match="no such camera object: cam_9"):
        rig_from_blender(scene, names=["cam_9"])


def mixed_rig():
    """640x480 with fx != fy and an off-centre principal point, and a square-pixel 1280x720."""
    small = Camera.look_at("small", (2.2, -2.0, 1.2), (0.0, 0.0, 1.0), width=640, height=480, fov_deg=50.0,
                           fy=640.0, principal_point=(310.3, 251.8), dist=(-0.1, 0.02, 0.0, 0.001, 0.0))
    large = Camera.look_at("large", (-2.6, -1.5, 1.6), (0.0, 0.0, 0.9), width=1280, height=720, fov_deg=62.0,
                           principal_point=(648.9, 355.2))
    return CameraRig([small, large])


def assert_same_camera(back, camera):
    assert back.name == camera.name and (back.width, back.height) == (camera.width, camera.height)
    assert np.allclose(back.K, camera.K, rtol=1e-6, atol=0.0), (back.K, camera.K)
    assert np.allclose(back.R, camera.R, atol=1e-6)
    assert np.allclose(back.t, camera.t, atol=1e-6)
    assert np.allclose(back.dist, camera.dist, atol=1e-7)


def test_mixed_rig_round_trips_whatever_the_scene_resolution(scene):
    rig = mixed_rig()
    assert rig["small"].K[0, 0] != rig["small"].K[1, 1]
    objects = create_rig(scene, rig)
    render = scene.render
    assert scene.camera is objects[0]
    assert (render.resolution_x, render.resolution_y, render.resolution_percentage) == (640, 480, 100)
    assert tuple(objects[1]["articula_resolution"]) == (1280, 720)
    for settings in [(640, 480, 100, 1.0, 1.0), (333, 777, 37, 2.0, 1.0), (1920, 1080, 100, 1.0, 1.7)]:
        (render.resolution_x, render.resolution_y, render.resolution_percentage,
         render.pixel_aspect_x, render.pixel_aspect_y) = settings
        back = rig_from_blender(scene, names=["small", "large"])
        for camera in rig:
            assert_same_camera(back[camera.name], camera)


def test_use_camera_sets_and_restores_scene_settings(scene):
    small, large = create_rig(scene, mixed_rig())
    render = scene.render
    render.resolution_percentage = 50
    before = (scene.camera, render.resolution_x, render.resolution_y, render.resolution_percentage,
              render.pixel_aspect_x, render.pixel_aspect_y)
    with use_camera(scene, large) as obj:
        assert obj is large and scene.camera is large
        assert (render.resolution_x, render.resolution_y, render.resolution_percentage) == (1280, 720, 100)
        assert (render.pixel_aspect_x, render.pixel_aspect_y) == (1.0, 1.0)
    assert (scene.camera, render.resolution_x, render.resolution_y, render.resolution_percentage,
            render.pixel_aspect_x, render.pixel_aspect_y) == before
    restore = use_camera(scene, small)
    expected_aspect = mixed_rig()["small"].K[0, 0] / mixed_rig()["small"].K[1, 1]
    assert render.pixel_aspect_y / render.pixel_aspect_x == pytest.approx(expected_aspect, rel=1e-6)
    restore()
    assert (scene.camera, render.resolution_x, render.resolution_percentage) == (before[0], before[1], before[3])


def test_mixed_rig_renders_each_camera_where_it_projects(scene, tmp_path):
    setup_flat_render(scene)
    add_markers(scene)
    rig = mixed_rig()
    objects = create_rig(scene, rig)
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 200, 200, 100
    worst = {}
    for camera, obj in zip(rig, objects):
        # Blender renders no lens distortion: compare with the same camera without it
        pinhole = Camera(camera.name, camera.width, camera.height, camera.K, np.zeros(5), camera.R, camera.t)
        with use_camera(scene, obj):
            blobs = render_blob_centroids(scene, obj, tmp_path / f"{camera.name}.png")
        image = cv2.imread(str(tmp_path / f"{camera.name}.png"), cv2.IMREAD_GRAYSCALE)
        assert image.shape == (camera.height, camera.width)
        expected = pinhole.project(MARKERS)
        assert len(blobs) == len(MARKERS), f"{camera.name}: {len(blobs)} blobs"
        worst[camera.name] = round(float(np.linalg.norm(expected[:, None] - blobs[None], axis=-1).min(axis=1).max()), 3)
    print("max px error per camera:", worst)
    assert max(worst.values()) < 0.5, worst
    assert (scene.render.resolution_x, scene.render.resolution_y) == (200, 200)


def test_calib_toml_with_differing_pixel_aspects_imports(scene):
    path = Path(__file__).parent / "fixtures" / "calibration" / "Calib.toml"
    rig = read_calibration(path)
    objects = commands.import_calibration(path, scene=scene)
    assert [obj.name for obj in objects] == rig.names
    back = rig_from_blender(scene, names=rig.names)
    for camera in rig:
        assert_same_camera(back[camera.name], camera)


def test_previews_render_each_camera_at_its_own_aspect(scene, tmp_path):
    objects = create_rig(scene, mixed_rig())
    scene.render.resolution_x = 999
    paths = commands.render_previews(tmp_path, objects, width=320, scene=scene)
    shapes = [cv2.imread(str(path)).shape[:2] for path in paths]
    assert shapes == [(240, 320), (180, 320)]
    assert scene.render.resolution_x == 999 and scene.camera is objects[0]


def test_hand_made_portrait_camera_reads_back_as_rendered(scene, tmp_path):
    """A camera set up in Blender (auto sensor fit, portrait, lens shift) projects where it renders."""
    setup_flat_render(scene)
    add_markers(scene)
    data = bpy.data.cameras.new("portrait")
    data.lens, data.sensor_width, data.shift_x, data.shift_y = 50.0, 36.0, 0.04, -0.03
    obj = bpy.data.objects.new("portrait", data)
    scene.collection.objects.link(obj)
    obj.location = (1.2, -5.0, 1.1)
    obj.rotation_euler = (np.radians(90.0), 0.0, np.radians(13.0))
    scene.render.resolution_x, scene.render.resolution_y = 480, 640
    camera = camera_from_blender(obj, scene)
    # auto fit on a portrait frame: the sensor width spans the image height
    assert camera.K[0, 0] == pytest.approx(50.0 * 640 / 36.0, rel=1e-6)
    assert camera.K[0, 2] == pytest.approx(239.5 - 0.04 * 640, rel=1e-6)
    assert camera.K[1, 2] == pytest.approx(319.5 - 0.03 * 640, rel=1e-6)
    blobs = render_blob_centroids(scene, obj, tmp_path / "portrait.png")
    expected = camera.project(MARKERS)
    inside = (expected > 8).all(axis=1) & (expected < [472, 632]).all(axis=1)
    assert inside.sum() >= 3 and len(blobs) == inside.sum()
    assert np.linalg.norm(expected[inside][:, None] - blobs[None], axis=-1).min(axis=1).max() < 0.5
