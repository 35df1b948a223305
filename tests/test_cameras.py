import cv2
import numpy as np
import pytest

from addon.body.cameras import Camera, CameraRig, default_ring
from addon.body.errors import InputError

DIST = (-0.21, 0.07, 0.0012, -0.0008, -0.011)


def distorted_camera():
    return Camera.look_at("side", (2.5, -1.8, 1.3), (0.1, 0.2, 0.9), width=1280, height=720, fov_deg=62.0,
                          fy=1030.0, principal_point=(651.3, 352.8), dist=DIST)


def body_points(seed=0, count=200):
    rng = np.random.default_rng(seed)
    return rng.uniform([-0.6, -0.6, 0.0], [0.6, 0.6, 1.9], size=(count, 3))


def test_project_matches_cv2_project_points():
    camera = distorted_camera()
    points = body_points()
    rvec = cv2.Rodrigues(camera.R)[0]
    expected = cv2.projectPoints(points, rvec, camera.t, camera.K, camera.dist)[0].reshape(-1, 2)
    assert np.max(np.abs(camera.project(points) - expected)) < 1e-6


def test_project_keeps_leading_shape_and_returns_depth():
    camera = distorted_camera()
    points = body_points(count=24).reshape(2, 3, 4, 3)
    pixels, depth = camera.project_with_depth(points)
    assert pixels.shape == (2, 3, 4, 2) and depth.shape == (2, 3, 4)
    assert np.allclose(pixels.reshape(-1, 2), camera.project(points.reshape(-1, 3)))
    assert np.allclose(depth, (points @ camera.R.T + camera.t)[..., 2])


def test_unproject_inverts_project_with_distortion():
    camera = distorted_camera()
    points = body_points(1)
    pixels, depth = camera.project_with_depth(points)
    assert np.max(np.abs(camera.unproject(pixels, depth) - points)) < 1e-9


def test_undistort_pixels_matches_cv2():
    camera = distorted_camera()
    pixels = camera.project(body_points(2))
    expected = cv2.undistortPointsIter(pixels.reshape(-1, 1, 2), camera.K, camera.dist, None, camera.K,
                                       (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12))
    assert np.max(np.abs(camera.undistort_pixels(pixels) - expected.reshape(-1, 2))) < 1e-6


def test_look_at_puts_target_at_principal_point_and_up_upward():
    camera = Camera.look_at("c", (3.0, 0.0, 1.5), (0.0, 0.0, 1.0), width=640, height=480, fov_deg=50.0)
    assert np.allclose(camera.center, [3.0, 0.0, 1.5])
    assert np.allclose(camera.project([0.0, 0.0, 1.0]), [319.5, 239.5])
    above = camera.project([0.0, 0.0, 1.5])
    assert above[1] < 239.5 and abs(above[0] - 319.5) < 1e-9
    # 50 degrees horizontal field of view: fx = 320 / tan(25 deg)
    assert camera.K[0, 0] == pytest.approx(686.2422, abs=1e-4)


def test_scaled_camera_sees_points_at_scaled_pixels():
    camera = distorted_camera()
    half = camera.scaled(640, 360)
    points = body_points(3)
    assert np.allclose((camera.project(points) + 0.5) * 0.5 - 0.5, half.project(points), atol=1e-9)


def test_default_ring_surrounds_subject_and_sees_it_centred():
    rig = default_ring()
    assert rig.names == ["cam_0", "cam_1", "cam_2", "cam_3"]
    assert np.allclose(rig["cam_0"].center, [0.0, -3.0, 1.5])
    assert np.allclose(rig["cam_1"].center, [3.0, 0.0, 1.5])
    assert np.allclose([np.hypot(*c.center[:2]) for c in rig], 3.0)
    pixels = rig.project(np.zeros((5, 3)) + [0.0, 0.0, 1.0])
    assert pixels.shape == (4, 5, 2)
    assert np.allclose(pixels, [319.5, 239.5])
    # the subject's right hand (at -X when facing -Y) appears on the image's left for cam_0
    assert rig["cam_0"].project([-0.5, 0.0, 1.0])[0] < 319.5


def test_rig_rejects_duplicate_names():
    camera = distorted_camera()
    with pytest.raises(InputError, match="repeated: side"):
        CameraRig([camera, camera])


@pytest.mark.parametrize("field, value, message", [
    ("K", np.eye(2), "shape"),
    ("K", [[-500.0, 0, 320], [0, 500, 240], [0, 0, 1]], "focal lengths must be positive"),
    ("K", [[500.0, 0, 320], [0, np.nan, 240], [0, 0, 1]], "NaN"),
    ("R", np.diag([1.0, 1.0, -1.0]), "rotation"),
    ("R", np.eye(3) * 1.01, "rotation"),
    ("width", 0, "positive"),
    ("dist", [0.1, 0.2], "shape"),
])
def test_invalid_camera_names_the_field(field, value, message):
    fields = dict(name="c", width=640, height=480, K=[[500.0, 0, 320], [0, 500, 240], [0, 0, 1]],
                  dist=np.zeros(5), R=np.eye(3), t=np.zeros(3))
    fields[field] = value
    with pytest.raises(InputError, match=message) as error:
        Camera(**fields)
    assert error.value.where == field
