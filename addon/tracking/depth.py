"""Range data: depth images, their foreground, and the depth-SSD likelihood (thesis eq. 3.28, 3.33, App. B.1).

Cost of a particle against one frame's depth in the per-layer boxes ψ_v (eq. 3.33 applied to
eq. 3.28)::

    C(x) = Σ_v  Σ_{u ∈ ψ_v, D_v(u) valid} min(|D_v(u) − M_v(u)|, τ)²  /  (τ² · max(ψ_vᵀF_v, 1 % of ψ_v))  + κ·ζ(x)

``D`` is the observed depth with the background set to +∞, ``M`` the model's rendered depth
(+∞ where the body is absent), ``F`` the observed foreground, ζ the collision depth (eq. 3.29).

Choices (the thesis leaves them open):

* **Truncation τ** (default 0.1 m): a pixel's residual is capped at τ, so a pixel where only
  one of model and observation has the body costs τ², like one XOR pixel, and one wild reading
  cannot outweigh the rest.  The cost is thus the foreground XOR of eq. 3.33 plus the depth
  misfit of the pixels both cover — the two costs B.1 computes in one pass.  τ = 0.1 m is about
  the thickness of a forearm: a limb in front of the torso (where silhouettes say nothing) is
  still seen; it is well above the sensor noise (≈ 1.5 mm·z²) and the mismatch of a generic body.
* **Normalisation**: by τ² times the foreground count in the box (as ψᵀZ in eq. 3.33), so the
  cost reads as a fraction of the part's pixels explained wrongly, whatever the box size; boxes
  with little foreground use 1 % of their area.  The thesis' 1/U is the same up to a constant
  per frame.
* **Collision weight κ** (default 0.3 per metre of penetration; the silhouette likelihood has 10):
  depth already penalises a limb sunk into the torso (its pixels explain nothing), and a strong
  sphere penalty rejects true poses where the limb spheres overlap: in the synthetic punches'
  guard (fists at the chin, 7 cm into the head's sphere) κ = 10 gave the true pose a cost of
  0.73 against 0.08 for poses with the hand 10–20 cm off; κ = 0.3 keeps the truth the minimum
  (0.03 against ≥ 0.05).
* **Missing depth** (0 or NaN, no reading) is left out of the sum: no evidence either way.
  **Background** (a valid reading that is not the subject: beyond ``max_depth``, or not nearer
  than the background plate by ``margin``) is +∞, which the model must leave empty.

Depth images on disk: 16-bit PNG in millimetres (0 = no reading; what ``synthesise_depth`` and
Kinect-style sensors write) or ``.npy`` arrays in millimetres or metres.  Units are detected from
the median reading (a range sensor sees 0.3–10 m: medians below 20 are metres, from 300 up
millimetres, anything between is rejected as ambiguous); ``units`` forces them.
"""

from pathlib import Path

import cv2
import numpy as np

from ..body.errors import InputError
from ..body.skinning import rest_fit, skin
from .likelihood import layer_boxes
from .observations import clean

DEPTH_SUFFIXES = (".png", ".npy")
UNITS = ("auto", "mm", "m")
BACKGROUND = 1.0e3  # metres: the stand-in for +inf in residuals (any |D − M| with one side absent exceeds τ)


def depth_units(values, source, units="auto"):
    """Metres per stored unit (1e-3 or 1) of depth readings ``values`` (positive, finite), or an InputError."""
    if units not in UNITS:
        raise InputError(f"units must be one of {UNITS}, got {units!r}", source=source)
    if units != "auto":
        return 1e-3 if units == "mm" else 1.0
    if values.size == 0:
        return 1e-3
    median = float(np.median(values))
    if median < 20.0:
        return 1.0
    if median >= 300.0:
        return 1e-3
    raise InputError(f"cannot tell the depth units: the median reading is {median:.0f}, neither metres "
                     "(0.3–10) nor millimetres (300–10000); give the units", source=source)


def read_depth(path, camera=None, units="auto"):
    """A depth image (H×W float32, metres, NaN where there is no reading) from a 16-bit PNG or a .npy.

    With ``camera``, an image of another size with the same aspect ratio is resized (nearest
    neighbour, readings are not blended); another aspect ratio is an InputError.
    """
    path = Path(path)
    if path.suffix.lower() == ".npy":
        try:
            raw = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InputError(f"not a readable .npy array ({exc})", source=path) from None
    else:
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise InputError("unreadable image", source=path)
        if raw.dtype != np.uint16:
            raise InputError(f"depth PNGs must be 16-bit (millimetres), this one is {raw.dtype} with "
                             f"{1 if raw.ndim == 2 else raw.shape[2]} channel(s)", source=path)
    if raw.ndim != 2 or not np.issubdtype(raw.dtype, np.number):
        raise InputError(f"a depth image is one channel of numbers, got shape {raw.shape} of {raw.dtype}", source=path)
    raw = raw.astype(np.float64)
    readings = np.isfinite(raw) & (raw > 0)
    scale = depth_units(raw[readings], path, units)
    if path.suffix.lower() == ".png" and scale == 1.0 and units == "auto":
        raise InputError("a 16-bit depth PNG holds millimetres, but the readings look like metres "
                         f"(median {np.median(raw[readings]):.1f}); write millimetres", source=path)
    depth = np.where(readings, raw * scale, np.nan).astype(np.float32)
    if camera is not None:
        depth = fit_to_camera(depth, camera, path)
    return depth


def fit_to_camera(depth, camera, source):
    """``depth`` at the camera's size: unchanged, resized (same aspect, nearest) or an InputError."""
    h, w = depth.shape
    if (w, h) == (camera.width, camera.height):
        return depth
    if abs(w / h - camera.width / camera.height) > 0.01:
        raise InputError(f"depth image is {w}×{h}, the camera {camera.name!r} is calibrated at "
                         f"{camera.width}×{camera.height} (another aspect ratio)", source=source)
    return cv2.resize(depth, (camera.width, camera.height), interpolation=cv2.INTER_NEAREST)


def depth_files(folder):
    """Sorted depth image paths (.png, .npy) of a folder; an InputError when there are none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("not a folder of depth images", source=folder)
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in DEPTH_SUFFIXES)
    if not files:
        raise InputError(f"no depth images ({', '.join(DEPTH_SUFFIXES)}) in the folder", source=folder)
    return files


def depth_foreground(depth, background=None, max_depth=None, min_depth=0.3, margin=0.1, min_area=30):
    """The subject's pixels (H×W bool) of a depth image (metres, NaN = no reading).

    A reading is foreground when it lies in [``min_depth``, ``max_depth``] and, with a
    ``background`` plate (the scene's depth without the subject, NaN/inf where unknown), at least
    ``margin`` metres nearer than the plate.  Blobs smaller than ``min_area`` pixels are dropped.
    """
    depth = np.asarray(depth, dtype=np.float32)
    with np.errstate(invalid="ignore"):
        mask = np.isfinite(depth) & (depth >= min_depth)
        if max_depth is not None:
            mask &= depth <= max_depth
        if background is not None:
            background = np.asarray(background, dtype=np.float32)
            if background.shape != depth.shape:
                raise InputError(f"background plate is {background.shape[1]}×{background.shape[0]}, the depth "
                                 f"{depth.shape[1]}×{depth.shape[0]}", source="background depth")
            mask &= ~(np.isfinite(background) & (depth > background - margin))
    return clean(mask, open_px=0, close_px=0, min_area=min_area) if min_area else mask


class MeshDepthRenderer:
    """Depth of the skinned body mesh for P poses through a backend of :mod:`addon.tracking.render`.

    ``renderer(poses, bone_lengths, boxes) → P×C×H×W float32`` camera-frame z (inf = no body),
    view ``c``'s box in ``[:, c, :h_c, :w_c]``.  :meth:`depth_and_joints` also returns the joint
    positions of the one forward-kinematics pass it skins with (the likelihood's collision term
    needs them).
    """

    def __init__(self, mesh, skeleton, rig, backend):
        self.mesh, self.skeleton, self.rig, self.backend = mesh, skeleton, rig, backend

    def __call__(self, poses, bone_lengths, boxes=None):
        return self.depth_and_joints(poses, bone_lengths, boxes)[0]

    def depth_and_joints(self, poses, bone_lengths, boxes=None):
        fk = self.skeleton.forward_kinematics(poses, bone_lengths)
        vertices = skin(self.mesh, self.skeleton, fk.bone_transforms @ rest_fit(self.mesh, self.skeleton, bone_lengths))
        depth = self.backend.render_vertices(vertices, self.mesh.triangles, self.rig, depth=True, boxes=boxes).depth
        return depth, fk.joint_positions


class DepthRegion:
    """Per-view pixel boxes ψ_v (C×4 ints, end exclusive) of one layer."""

    def __init__(self, boxes):
        self.boxes = np.asarray(boxes, dtype=int)


class DepthLikelihood:
    """The truncated depth SSD of pose particles against one frame (eq. 3.28, 3.33; module docstring).

    Same interface as :class:`addon.tracking.likelihood.SilhouetteLikelihood`, so
    :class:`addon.tracking.filter.LayeredParticleFilter` runs on it: ``cost(states, region)``,
    ``log_weights(costs, β)``, ``region(joints, mean_pose)``, ``available`` (False when no view
    has ``min_foreground`` foreground pixels: an empty or missing frame).

    ``depth`` C×H×W (or H×W for one camera), metres, NaN/0 = no reading; ``foreground`` the
    subject's pixels (default: every reading); ``renderer(poses, lengths, boxes)`` the model's
    depth (e.g. :class:`MeshDepthRenderer`).
    """

    def __init__(self, depth, skeleton, bone_lengths, renderer, rig, foreground=None, truncation=0.1, scale=20.0,
                 collision_weight=0.3, region_margin=0.1, min_foreground=30):
        depth = np.asarray(depth, dtype=np.float32)
        if depth.ndim == 2:
            depth = depth[None]
        if depth.ndim != 3 or depth.shape[0] != len(rig):
            raise InputError(f"expected {len(rig)} depth images (one per camera) of H×W, got shape {depth.shape}",
                             source="depth")
        for camera, image in zip(rig, depth):
            if image.shape != (camera.height, camera.width):
                raise InputError(f"depth image is {image.shape[1]}×{image.shape[0]}, the camera {camera.name!r} "
                                 f"is {camera.width}×{camera.height}", source="depth")
        if not truncation > 0:
            raise InputError(f"the truncation τ must be positive metres, got {truncation}", source="depth likelihood")
        valid = np.isfinite(depth) & (depth > 0)
        foreground = valid if foreground is None else np.asarray(foreground, dtype=bool).reshape(depth.shape) & valid
        self.valid = valid
        self.foreground = foreground
        self.target = np.where(foreground, depth, BACKGROUND).astype(np.float32)
        self.skeleton, self.renderer, self.rig = skeleton, renderer, rig
        self.bone_lengths = np.asarray(bone_lengths, dtype=float)
        self.truncation, self.scale = float(truncation), float(scale)
        self.collision_weight, self.region_margin = collision_weight, region_margin
        counts = foreground.reshape(len(rig), -1).sum(axis=1)
        self.views = np.flatnonzero(counts >= min_foreground)
        self.available = len(self.views) > 0
        self.full = DepthRegion([[0, 0, c.width, c.height] for c in rig])

    def cost(self, poses, region=None, bone_lengths=None):
        """Cost (P,) of P poses inside the region's boxes; ``bone_lengths`` (J or P×J) override the model's."""
        poses = np.atleast_2d(poses)
        region = region or self.full
        lengths = self.bone_lengths if bone_lengths is None else np.asarray(bone_lengths, dtype=float)
        views = [v for v in self.views if region.boxes[v, 2] > region.boxes[v, 0] and region.boxes[v, 3] > region.boxes[v, 1]]
        if hasattr(self.renderer, "depth_and_joints") and views:
            rendered, joints = self.renderer.depth_and_joints(poses, lengths, boxes=region.boxes)
        else:
            rendered = self.renderer(poses, lengths, boxes=region.boxes) if views else None
            joints = self.skeleton.joint_positions(poses, lengths)
        total = self.collision_weight * self.skeleton.collision_depth(joints, lengths)
        if not views:
            return total
        tau2 = self.truncation ** 2
        for v in views:
            x0, y0, x1, y1 = region.boxes[v]
            target = self.target[v, y0:y1, x0:x1]
            valid = self.valid[v, y0:y1, x0:x1].ravel().astype(np.float32)
            normaliser = max(float(self.foreground[v, y0:y1, x0:x1].sum()), 0.01 * target.size, 1.0)
            model = rendered[:, v, :y1 - y0, :x1 - x0]
            model = np.where(np.isfinite(model), model, np.float32(BACKGROUND))
            residual = np.minimum(np.abs(model - target), np.float32(self.truncation))
            total = total + (residual * residual).reshape(len(poses), -1) @ valid / (tau2 * normaliser)
        return total

    def log_weights(self, costs, beta=1.0):
        """Log of the annealed likelihood ``exp(−β·λ·C)`` (eq. 3.16)."""
        return -beta * self.scale * np.asarray(costs)

    def region(self, joints, mean_pose, descendants=True):
        """Boxes ψ_v of a layer's joints (None: the whole body) at the mean pose (:func:`layer_boxes`)."""
        return DepthRegion(layer_boxes(self.skeleton, self.bone_lengths, self.rig, joints, mean_pose,
                                       self.region_margin, descendants))
