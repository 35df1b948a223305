"""Pinhole cameras with OpenCV distortion, and rigs of them.

Conventions: world Z-up in metres; a camera maps ``x_cam = R @ x_world + t`` into the
OpenCV camera frame (+X right, +Y down, +Z forward).  Pixel coordinates follow OpenCV:
the centre of the top-left pixel is (0, 0).  Distortion is ``(k1, k2, p1, p2, k3)``.
"""

from dataclasses import dataclass

import numpy as np

from .errors import InputError

_UNDISTORT_ITERATIONS = 100
_UNDISTORT_TOLERANCE = 1e-14


def _as_array(value, shape, field, source):
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"expected numbers of shape {shape}", source=source, where=field) from None
    if array.size == int(np.prod(shape)) and array.shape != shape and len(shape) == 1:
        array = array.reshape(shape)
    if array.shape != shape:
        raise InputError(f"expected shape {shape}, got {array.shape}", source=source, where=field)
    if not np.all(np.isfinite(array)):
        raise InputError("contains NaN or infinite values", source=source, where=field)
    return array


@dataclass(eq=False)
class Camera:
    """A calibrated pinhole camera: intrinsics ``K``, distortion ``dist``, pose ``R``, ``t``."""

    name: str
    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray

    def __post_init__(self):
        source = f"camera {self.name!r}"
        if not isinstance(self.name, str) or not self.name:
            raise InputError("camera name must be a non-empty string", source=source, where="name")
        for field in ("width", "height"):
            value = getattr(self, field)
            numeric = isinstance(value, (int, float, np.integer, np.floating)) and np.isfinite(value)
            if not numeric or value <= 0 or int(value) != value:
                raise InputError(f"must be a positive whole number of pixels, got {value}", source=source, where=field)
            setattr(self, field, int(value))
        self.K = _as_array(self.K, (3, 3), "K", source)
        self.dist = _as_array(self.dist, (5,), "dist", source)
        self.R = _as_array(self.R, (3, 3), "R", source)
        self.t = _as_array(self.t, (3,), "t", source)
        if self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise InputError(f"focal lengths must be positive, got fx={self.K[0, 0]}, fy={self.K[1, 1]}",
                             source=source, where="K")
        if not np.allclose(self.K[[0, 1, 2, 2, 2], [1, 0, 0, 1, 2]], [0, 0, 0, 0, 1], atol=1e-12):
            raise InputError("K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)", source=source, where="K")
        if not np.allclose(self.R @ self.R.T, np.eye(3), atol=1e-6) or abs(np.linalg.det(self.R) - 1) > 1e-6:
            raise InputError("R must be a rotation matrix (orthonormal, det +1)", source=source, where="R")

    @classmethod
    def look_at(cls, name, position, target, *, up=(0.0, 0.0, 1.0), width=640, height=480, fov_deg=50.0,
                fy=None, principal_point=None, dist=(0.0, 0.0, 0.0, 0.0, 0.0)):
        """A camera at ``position`` looking at ``target`` with ``up`` roughly up in the image.

        ``fov_deg`` is the horizontal field of view; ``fy`` defaults to ``fx``, the principal
        point to the image centre ``((width - 1) / 2, (height - 1) / 2)``.
        """
        position = np.asarray(position, dtype=float)
        forward = np.asarray(target, dtype=float) - position
        right = np.cross(forward, np.asarray(up, dtype=float))
        if np.linalg.norm(forward) < 1e-12 or np.linalg.norm(right) < 1e-12 * np.linalg.norm(forward):
            raise InputError("target must differ from position and not lie along up", source=f"camera {name!r}",
                             where="look_at")
        forward /= np.linalg.norm(forward)
        right /= np.linalg.norm(right)
        R = np.stack([right, np.cross(forward, right), forward])
        fx = (width / 2.0) / np.tan(np.radians(fov_deg) / 2.0)
        cx, cy = ((width - 1) / 2.0, (height - 1) / 2.0) if principal_point is None else principal_point
        K = np.array([[fx, 0.0, cx], [0.0, fx if fy is None else fy, cy], [0.0, 0.0, 1.0]])
        return cls(name, width, height, K, dist, R, -R @ position)

    @property
    def center(self):
        """Camera centre in world coordinates."""
        return -self.R.T @ self.t

    def project_with_depth(self, points):
        """Pixels (``...x2``) and camera-frame depths ``z`` (``...``) of world points (``...x3``)."""
        cam = np.asarray(points, dtype=float) @ self.R.T + self.t
        depth = cam[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            normalized = cam[..., :2] / depth[..., None]
        return self._to_pixels(self._distort(normalized)), depth

    def project(self, points):
        """Pixels (``...x2``) of world points (``...x3``), distortion applied (as cv2.projectPoints)."""
        return self.project_with_depth(points)[0]

    def undistort_pixels(self, pixels):
        """Where distorted pixels (``...x2``) would land through an ideal pinhole with the same ``K``."""
        return self._to_pixels(self._normalized(pixels))

    def unproject(self, pixels, depth):
        """World points (``...x3``) seen at ``pixels`` (``...x2``) at camera-frame depth ``z`` (``...``)."""
        normalized = self._normalized(pixels)
        depth = np.asarray(depth, dtype=float)[..., None]
        cam = np.concatenate([normalized * depth, np.broadcast_to(depth, normalized.shape[:-1] + (1,))], axis=-1)
        return (cam - self.t) @ self.R

    def scaled(self, width, height):
        """The same camera for an image resized to ``width`` x ``height`` (pixel-centre convention)."""
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0, 0] *= sx
        K[1, 1] *= sy
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return Camera(self.name, width, height, K, self.dist.copy(), self.R.copy(), self.t.copy())

    def _to_pixels(self, normalized):
        return normalized * self.K[[0, 1], [0, 1]] + self.K[[0, 1], [2, 2]]

    def _distort(self, normalized):
        k1, k2, p1, p2, k3 = self.dist
        x, y = normalized[..., 0], normalized[..., 1]
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def _normalized(self, pixels):
        """Undistorted normalized coordinates of pixels, by fixed-point iteration."""
        distorted = (np.asarray(pixels, dtype=float) - self.K[[0, 1], [2, 2]]) / self.K[[0, 1], [0, 1]]
        if not np.any(self.dist):
            return distorted
        k1, k2, p1, p2, k3 = self.dist
        undistorted = distorted.copy()
        for _ in range(_UNDISTORT_ITERATIONS):
            x, y = undistorted[..., 0], undistorted[..., 1]
            r2 = x * x + y * y
            radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            tangential = np.stack([2 * p1 * x * y + p2 * (r2 + 2 * x * x), p1 * (r2 + 2 * y * y) + 2 * p2 * x * y],
                                  axis=-1)
            updated = (distorted - tangential) / radial[..., None]
            converged = np.max(np.abs(updated - undistorted), initial=0.0) < _UNDISTORT_TOLERANCE
            undistorted = updated
            if converged:
                break
        return undistorted


class CameraRig:
    """An ordered set of cameras with unique names."""

    def __init__(self, cameras):
        self.cameras = list(cameras)
        if not self.cameras:
            raise InputError("a camera rig needs at least one camera", where="cameras")
        for camera in self.cameras:
            if not isinstance(camera, Camera):
                raise InputError(f"expected Camera, got {type(camera).__name__}", where="cameras")
        names = [camera.name for camera in self.cameras]
        duplicates = sorted({name for name in names if names.count(name) > 1})
        if duplicates:
            raise InputError(f"camera names must be unique, repeated: {', '.join(duplicates)}", where="cameras")

    def __len__(self):
        return len(self.cameras)

    def __iter__(self):
        return iter(self.cameras)

    def __getitem__(self, key):
        """A camera by position or by name."""
        if isinstance(key, str):
            for camera in self.cameras:
                if camera.name == key:
                    return camera
            raise KeyError(key)
        return self.cameras[key]

    @property
    def names(self):
        return [camera.name for camera in self.cameras]

    def project(self, points):
        """Pixels ``C x ... x 2`` of world points ``... x 3`` in every camera."""
        return np.stack([camera.project(points) for camera in self.cameras])


def default_ring(n=4, radius=3.0, height=1.5, target=(0.0, 0.0, 1.0), width=640, height_px=480, fov_deg=50.0):
    """``n`` cameras on a horizontal ring around the origin, all looking at ``target``.

    The subject stands at the origin facing -Y, so ``cam_0`` is in front of it (at -Y) and
    the others follow counter-clockwise seen from above.
    """
    if n < 1 or radius <= 0:
        raise InputError(f"need n >= 1 and radius > 0, got n={n}, radius={radius}", where="default_ring")
    cameras = []
    for index in range(n):
        angle = -np.pi / 2 + 2 * np.pi * index / n
        position = (radius * np.cos(angle), radius * np.sin(angle), height)
        cameras.append(Camera.look_at(f"cam_{index}", position, target, width=width, height=height_px,
                                      fov_deg=fov_deg))
    return CameraRig(cameras)
