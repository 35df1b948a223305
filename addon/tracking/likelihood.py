"""Costs and likelihood of pose particles against multi-view silhouettes (thesis §3.6).

* foreground XOR normalised per view (eq. 3.27 / 3.32), restricted to per-view boxes ψ_v for the
  approximate partitioning of observations (eq. 3.33);
* collision penalty from the limb spheres (eq. 3.29, as the penetration depth);
* the cost → weight map ``w ∝ exp(−β·λ·C)`` (a monotone decreasing map, §3.4.1), computed in the
  log domain so annealing exponents β (eq. 3.16) multiply the cost.

A *renderer* is any callable ``renderer(poses, bone_lengths, boxes=None) → P×C×H×W`` bool
silhouettes: :class:`CapsuleRenderer` (limb capsules drawn with OpenCV, no mesh needed) or
:func:`mesh_renderer` (the skinned body mesh through :mod:`addon.tracking.render`).
"""

from dataclasses import dataclass

import cv2
import numpy as np

from ..body.errors import InputError

# (from-joint, to-joint, radius in metres) of the default body's limb capsules
DEFAULT_CAPSULES = (
    ("pelvis", "spine", 0.13), ("spine", "neck", 0.13), ("neck", "head_top", 0.085),
    ("spine", "lshoulder", 0.06), ("spine", "rshoulder", 0.06),
    ("lshoulder", "lelbow", 0.045), ("rshoulder", "relbow", 0.045),
    ("lelbow", "lwrist", 0.035), ("relbow", "rwrist", 0.035),
    ("lwrist", "lhand", 0.035), ("rwrist", "rhand", 0.035),
    ("pelvis", "lhip", 0.08), ("pelvis", "rhip", 0.08),
    ("lhip", "lknee", 0.07), ("rhip", "rknee", 0.07),
    ("lknee", "lankle", 0.05), ("rknee", "rankle", 0.05),
    ("lankle", "ltoe", 0.04), ("rankle", "rtoe", 0.04),
)


class CapsuleRenderer:
    """A renderer drawing one capsule per limb segment in every camera (OpenCV thick lines).

    The projected radius of a capsule is ``f·r / z`` at the mean depth of its end points.  Used
    where no mesh is wanted (tests, quick tracking) and as the sphere/capsule body of §3.6.3.
    Output follows :mod:`addon.tracking.render`: view ``c``'s box fills ``[:, c, :h_c, :w_c]``.
    """

    chunk = 64

    def __init__(self, skeleton, rig, capsules=DEFAULT_CAPSULES):
        self.skeleton = skeleton
        self.cameras = list(rig)
        self.starts = np.array([skeleton.joint_index[a] for a, _, _ in capsules])
        self.ends = np.array([skeleton.joint_index[b] for _, b, _ in capsules])
        self.radii = np.array([r for _, _, r in capsules])
        self.full = np.array([[0, 0, c.width, c.height] for c in self.cameras])

    def __call__(self, poses, bone_lengths, boxes=None):
        return self.draw_joints(self.skeleton.joint_positions(poses, bone_lengths), boxes)

    def xor_counts(self, poses, bone_lengths, boxes, observed, kinematics=None):
        """XOR pixel counts (P×C) of P poses against the observed box crops (C uint8 0/1 images);
        ``kinematics``: their forward kinematics when the caller has it."""
        if kinematics is None:
            kinematics = self.skeleton.forward_kinematics(poses, bone_lengths)
        return self.joint_xor_counts(kinematics.joint_positions, boxes, observed)

    def draw_joints(self, joints, boxes=None):
        """Silhouettes of posed joint positions (P×J×3)."""
        boxes = self.full if boxes is None else np.asarray(boxes, dtype=int)
        heights, widths = boxes[:, 3] - boxes[:, 1], boxes[:, 2] - boxes[:, 0]
        out = np.zeros((len(joints), len(self.cameras), max(heights.max(), 1), max(widths.max(), 1)), dtype=bool)
        for c, p, canvas in self._draw(joints, boxes):
            out[p, c, :heights[c], :widths[c]] = canvas.view(bool)
        return out

    def joint_xor_counts(self, joints, boxes, observed):
        """XOR pixel counts (P×C) of posed joints against the observed box crops (C uint8 0/1 images),
        without building the silhouette array: |M ⊕ S| = |M| + |S| − 2|M ∧ S|."""
        counts = np.zeros((len(joints), len(self.cameras)))
        sizes = [cv2.countNonZero(o) if o.size else 0 for o in observed]
        for c, p, canvas in self._draw(joints, boxes):
            counts[p, c] = cv2.countNonZero(canvas) + sizes[c] - 2 * cv2.countNonZero(cv2.bitwise_and(canvas, observed[c]))
        return counts

    def _draw(self, joints, boxes):
        """Yield (camera, particle, canvas) with the particle's capsules drawn into its box (reused canvas)."""
        for c, camera in enumerate(self.cameras):
            h, w = boxes[c, 3] - boxes[c, 1], boxes[c, 2] - boxes[c, 0]
            if h <= 0 or w <= 0:
                continue
            canvas = np.zeros((h, w), dtype=np.uint8)
            pixels, depth = camera.project_with_depth(joints)
            pixels = pixels - boxes[c, :2]
            a, b = pixels[:, self.starts], pixels[:, self.ends]
            z = np.maximum(0.5 * (depth[:, self.starts] + depth[:, self.ends]), 1e-3)
            thickness = np.maximum(np.rint(2 * camera.K[0, 0] * self.radii / z), 1).astype(int).tolist()
            a = np.rint(np.clip(a, -4 * camera.width, 4 * camera.width) * 16).astype(np.int64).tolist()
            b = np.rint(np.clip(b, -4 * camera.width, 4 * camera.width) * 16).astype(np.int64).tolist()
            for p in range(len(joints)):
                canvas[:] = 0
                for s in range(len(self.radii)):
                    cv2.line(canvas, a[p][s], b[p][s], 1, thickness[p][s], cv2.LINE_8, 4)
                yield c, p, canvas


class MeshRenderer:
    """The skinned body mesh as a likelihood renderer, through a backend of :mod:`addon.tracking.render`
    (``backend.render(poses, bone_lengths, mesh, skeleton, rig, depth, boxes)``).

    Calling it gives silhouettes (P×C×H×W); :meth:`xor_counts` gives the mismatch counts of
    eq. 3.27 directly — on the GPU side when the backend can (:meth:`FastRenderer.xor_counts`),
    otherwise from rendered silhouettes in chunks of :attr:`chunk` poses.  ``crop_here`` renders
    whole views and crops the boxes in numpy (for backends whose own box renders are off by a
    pixel: the Blender backend at 5.0.1).
    """

    chunk = 256

    def __init__(self, mesh, skeleton, rig, backend, crop_here=False):
        self.mesh, self.skeleton, self.rig, self.backend = mesh, skeleton, rig, backend
        self.crop_here = crop_here

    def __call__(self, poses, bone_lengths, boxes=None):
        backend, mesh, skeleton, rig = self.backend, self.mesh, self.skeleton, self.rig
        if not self.crop_here or boxes is None:
            return backend.render(poses, bone_lengths, mesh, skeleton, rig, depth=False, boxes=boxes).silhouettes
        whole = backend.render(poses, bone_lengths, mesh, skeleton, rig, depth=False).silhouettes
        boxes = np.asarray(boxes, dtype=int)
        out = np.zeros((len(whole), len(boxes), max((boxes[:, 3] - boxes[:, 1]).max(), 1),
                        max((boxes[:, 2] - boxes[:, 0]).max(), 1)), dtype=bool)
        for c, (x0, y0, x1, y1) in enumerate(boxes):
            out[:, c, :y1 - y0, :x1 - x0] = whole[:, c, y0:y1, x0:x1]
        return out

    def xor_counts(self, poses, bone_lengths, boxes, observed, kinematics=None):
        """XOR pixel counts (P×C) of P poses against the observed box crops (C 0/1 images);
        ``kinematics``: their forward kinematics when the caller has it."""
        if hasattr(self.backend, "xor_counts") and not self.crop_here:
            return self.backend.xor_counts(poses, bone_lengths, self.mesh, self.skeleton, self.rig, boxes, observed,
                                           kinematics=kinematics)
        return rendered_xor_counts(self, poses, bone_lengths, boxes, observed)


def mesh_renderer(mesh, skeleton, rig, backend, crop_here=False):
    """A :class:`MeshRenderer` of ``mesh`` through ``backend``."""
    return MeshRenderer(mesh, skeleton, rig, backend, crop_here)


def rendered_xor_counts(renderer, poses, bone_lengths, boxes, observed):
    """XOR pixel counts (P×C) from a renderer's silhouettes, drawn in chunks of ``renderer.chunk`` poses."""
    lengths = np.asarray(bone_lengths, dtype=float)
    counts = np.zeros((len(poses), len(observed)))
    chunk = getattr(renderer, "chunk", 64)
    for start in range(0, len(poses), chunk):
        part = slice(start, start + chunk)
        rendered = renderer(poses[part], lengths if lengths.ndim == 1 else lengths[part], boxes=boxes)
        for v, crop in enumerate(observed):
            h, w = crop.shape
            if h == 0 or w == 0:
                continue
            mismatch = rendered[:, v, :h, :w] ^ (crop > 0)
            counts[part, v] = mismatch.reshape(len(mismatch), -1).sum(axis=1)
    return counts


@dataclass(frozen=True)
class Region:
    """Per-view pixel boxes ψ_v (C×4 ints: x0, y0, x1, y1, end-exclusive) of one layer (eq. 3.33)."""

    boxes: np.ndarray


class SilhouetteLikelihood:
    """The cost of pose particles against one frame's silhouettes (eq. 3.27, 3.29, 3.33).

    ``C(x) = Σ_v ψ_vᵀ|Z_v − X_v| / ψ_vᵀZ_v + κ·ζ(x)`` over the views with foreground; views
    whose silhouette is empty are left out (they carry no evidence) and ``available`` is False
    when no view is left — the filter then keeps its prediction and flags the frame.
    """

    def __init__(self, silhouettes, skeleton, bone_lengths, renderer, rig, collision_weight=10.0,
                 scale=20.0, region_margin=0.15):
        silhouettes = np.asarray(silhouettes)
        if silhouettes.ndim != 3 or silhouettes.shape[0] != len(rig):
            raise InputError(f"expected {len(rig)} silhouettes (one per camera) of H×W, got shape "
                             f"{silhouettes.shape}", source="silhouettes")
        self.silhouettes = silhouettes.astype(bool)
        self.skeleton = skeleton
        self.bone_lengths = np.asarray(bone_lengths, dtype=float)
        self.renderer = renderer
        self.rig = rig
        self.collision_weight = collision_weight
        self.scale = scale
        self.region_margin = region_margin
        self.foreground = self.silhouettes.reshape(len(rig), -1).sum(axis=1)
        self.views = np.flatnonzero(self.foreground > 0)
        self.available = len(self.views) > 0
        H, W = self.silhouettes.shape[1:]
        self.full = Region(np.tile(np.array([0, 0, W, H]), (len(rig), 1)))

    def cost(self, poses, region=None, bone_lengths=None):
        """Cost of P poses (P,): normalised XOR inside the boxes plus the collision penalty.

        ``bone_lengths`` (J or P×J) overrides the model's lengths (anthropometric estimation).
        """
        poses = np.atleast_2d(poses)
        region = region or self.full
        lengths = self.bone_lengths if bone_lengths is None else np.asarray(bone_lengths, dtype=float)
        kinematics = self.skeleton.forward_kinematics(poses, lengths)  # once: the renderer and ζ share it
        joints = kinematics.joint_positions
        views = [v for v in self.views if region.boxes[v, 2] > region.boxes[v, 0] and region.boxes[v, 3] > region.boxes[v, 1]]
        crops = [self.silhouettes[v, y0:y1, x0:x1] for v, (x0, y0, x1, y1) in enumerate(region.boxes)]
        normalisers = np.array([max(int(crop.sum()), int(0.01 * crop.size), 1) for crop in crops], dtype=float)
        boxes = region.boxes.copy()
        boxes[np.setdiff1d(np.arange(len(boxes)), views).astype(int)] = 0  # views without evidence: nothing to draw
        observed = [np.ascontiguousarray(self.silhouettes[v, y0:y1, x0:x1], np.uint8)
                    for v, (x0, y0, x1, y1) in enumerate(boxes)]
        if hasattr(self.renderer, "xor_counts"):
            counts = self.renderer.xor_counts(poses, lengths, boxes, observed, kinematics=kinematics)
        else:
            counts = rendered_xor_counts(self.renderer, poses, lengths, boxes, observed)
        xor = counts[:, views] @ (1.0 / normalisers[views]) if views else np.zeros(len(poses))
        return xor + self.collision_weight * self.skeleton.collision_depth(joints, lengths)

    def log_weights(self, costs, beta=1.0):
        """Log of the annealed likelihood ``p(z|x)^β = exp(−β·λ·C)`` (eq. 3.16)."""
        return -beta * self.scale * np.asarray(costs)

    def region(self, joints, mean_pose):
        """Boxes ψ_v around the projected 3D box of ``joints`` at the mean pose (eq. 3.33).

        The 3D box encloses the joints of the layer and their descendants (``None``: the whole
        body), grown by ``region_margin`` plus 0.3 × the part's longest bone (its anthropometric
        size).  The whole-body box gives the full-image cost up to a constant (the silhouette
        outside it), so every layer renders and compares only inside a box.
        """
        return Region(layer_boxes(self.skeleton, self.bone_lengths, self.rig, joints, mean_pose, self.region_margin))


def layer_boxes(skeleton, bone_lengths, rig, joints, mean_pose, margin, descendants=True):
    """Pixel boxes ψ_v (C×4: x0, y0, x1, y1) around a layer's body part at the mean pose (eq. 3.33).

    The 3D box encloses ``joints`` (None: the root) and, with ``descendants``, everything below
    them, grown by ``margin`` plus 0.3 × the part's longest bone (its anthropometric size); each
    view gets the 2D box of its projected corners (the whole image when a corner is behind the
    camera).
    """
    joints = [0] if joints is None else joints
    subtree = subtree_joints(skeleton, joints) if descendants else np.array(sorted(joints))
    positions = skeleton.joint_positions(mean_pose, bone_lengths)[0, subtree]
    size = margin + 0.3 * np.asarray(bone_lengths)[subtree].max()
    lo, hi = positions.min(axis=0) - size, positions.max(axis=0) + size
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    boxes = []
    for camera in rig:
        pixels, z = camera.project_with_depth(corners)
        if np.any(z <= 0):
            boxes.append([0, 0, camera.width, camera.height])
            continue
        x0, y0 = np.floor(pixels.min(axis=0)).astype(int)
        x1, y1 = np.ceil(pixels.max(axis=0)).astype(int) + 1
        boxes.append([np.clip(x0, 0, camera.width), np.clip(y0, 0, camera.height),
                      np.clip(x1, 0, camera.width), np.clip(y1, 0, camera.height)])
    return np.array(boxes, dtype=int)


def subtree_joints(skeleton, joints):
    """The joints and all their descendants (sorted indices)."""
    out, stack = set(), [int(j) for j in joints]
    while stack:
        j = stack.pop()
        if j not in out:
            out.add(j)
            stack.extend(skeleton.children[j])
    return np.array(sorted(out))
