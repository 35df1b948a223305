"""Costs and likelihoods of pose particles: multi-view silhouettes and range data (thesis §3.6, App. B.1).

Every likelihood meets the :class:`Likelihood` protocol, which the particle filter
(:class:`addon.tracking.filter.LayeredParticleFilter`) relies on: the silhouette likelihood
(:class:`SilhouetteLikelihood`), the depth likelihood (:class:`DepthLikelihood`), the
detection-refined cost (:class:`addon.tracking.detection.DetectionCostLikelihood`) and the
bone-length cost of the anthropometric estimation (``addon.tracking.track``).  Renderers
(:class:`addon.tracking.render.Renderer`, :class:`addon.tracking.render.DepthRenderer`) draw the
model for them.

Silhouettes:

* foreground XOR normalised per view (eq. 3.27 / 3.32), restricted to per-view boxes ψ_v for the
  approximate partitioning of observations (eq. 3.33);
* collision penalty from the limb spheres (eq. 3.29, as the penetration depth);
* the cost → weight map ``w ∝ exp(−β·λ·C)`` (a monotone decreasing map, §3.4.1), computed in the
  log domain so annealing exponents β (eq. 3.16) multiply the cost.

Depth: Cost of a particle against one frame's depth in the per-layer boxes ψ_v (eq. 3.33 applied to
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

Keypoints (issue 23, not in the thesis): 2D joints of a learned detector (:mod:`addon.tracking.keypoints`)
beside the silhouettes, :class:`KeypointLikelihood` over any of the above::

    C(x) = C_sil(x) + w · Σ_v [ e_v,head + Σ_g min(e_vg, e'_vg + λ·c_vg) ] / Σ_k c_vk
    e_vg = Σ_{k∈g} c_vk ρ(‖π_v(X_k(x)) − u_vk‖ / s_v),    ρ(r) = r² / (1 + r²)

``u_vk`` the keypoint k seen in view v with confidence ``c_vk`` (views whose confident keypoints
are all missing are left out, keypoints under :data:`KEYPOINT_MIN_CONFIDENCE` count 0), ``X_k``
the model's joint (:func:`addon.tracking.keypoints.skeleton_keypoints`), ``π_v`` the camera, g the
arms and the legs (:data:`addon.tracking.keypoints.LIMBS`), ``e'_vg`` the same sum with the view's
left and right labels exchanged, ``c_vg`` the confidence of g's keypoints and λ =
:data:`KEYPOINT_SWAP_PENALTY`.

* **ρ: Geman–McClure** with the scale ``s_v`` = :data:`KEYPOINT_SCALE` × the view's image diagonal
  (8 px at 320×240, about 8 cm at 3.5 m: the σ of a learned detector, 1–2 % of the image):
  a keypoint within s costs like a squared error, one
  far off (an outlier, a swapped label the swap check missed) at most 1, so one bad view of a
  joint cannot outweigh the others.
* **Left/right swaps**: a learned detector swaps the labels of a whole view now and then
  (MediaPipe: 0–9 % of frames per view), and with four ring cameras a swap in the front view
  cannot be told from one in the back view by triangulation (the side views see both arms in
  line).  So no swap is decided before the likelihood: each view's arms and legs cost the better
  of their labels and the exchanged ones plus λ — a view labelled the other way round still
  votes for its side, at λ instead of the whole mismatch, and a swapped view costs the true pose
  at most λ.
* **Per-view normalisation** by the confidences, as the XOR is by the foreground: each view
  contributes a mean in [0, 1), the silhouette term's range per view.
* **Weight w**: :data:`KEYPOINT_WEIGHT` when keypoints are given (measured, README); 0 turns the
  term off (the likelihood is then not wrapped at all).
* **Layers**: a layer's region (eq. 3.33) keeps the keypoints its joints' subtree moves
  (:attr:`Region.joints`), as the silhouette boxes keep its pixels; the whole body keeps all.
* **Silhouettes weighed by the keypoints** (an extension beyond the thesis, docs/keypoints.md §8):
  a silhouette that shows something else (a mask following another person, a ghost of the plate,
  a second body beside the tracked one) would outweigh keypoints that all contradict it.  So each
  view's XOR term is scaled by ``w_v = r(a_v) · r(b_v)`` (:func:`keypoint_view_weights`), from the
  frame's keypoints triangulated (:func:`addon.tracking.keypoints.triangulate`) and projected into
  the view: ``a_v`` the share of them within ``s_v`` of the view's foreground, ``b_v`` the share
  of the foreground within :data:`AGREEMENT_RADIUS` of their 2D skeleton; ``r`` ramps from 0 at
  0.3 to 1 at 0.8 (:data:`AGREEMENT_RAMP`), so a view that agrees keeps the thesis' term, one that
  misses the keypoints drops out, and one whose foreground is half someone else's counts part.
  A view seeing fewer than :data:`AGREEMENT_MIN_POINTS` triangulated keypoints is not judged (1).
  Without keypoints nothing is weighed.
"""

import copy
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from ..body.errors import InputError

BACKGROUND = 1.0e3  # metres: the stand-in for +inf in depth residuals (any |D − M| with one side absent exceeds τ)
KEYPOINT_SCALE = 0.02  # Geman–McClure scale of the keypoint term: share of the image diagonal
KEYPOINT_WEIGHT = 3.0  # the keypoint term's weight w when keypoints are given (module docstring, README)
KEYPOINT_MIN_CONFIDENCE = 0.3  # keypoints less confident than this count 0 in the keypoint term
KEYPOINT_SWAP_PENALTY = 0.5  # λ: the cost share of a limb pair seen with its left/right labels exchanged
AGREEMENT_RADIUS = 0.2  # metres about the keypoints' 2D skeleton that a view's foreground should lie within
AGREEMENT_RAMP = (0.3, 0.8)  # agreement share at and below which a view's silhouette weighs 0, and from which 1
AGREEMENT_MIN_POINTS = 5  # triangulated keypoints a view must see before its silhouette is judged
AGREEMENT_SAMPLES = 20000  # at most this many foreground pixels (evenly spread) tested against the skeleton
# the keypoints' 2D skeleton: the segments whose neighbourhood a body's foreground lies in
AGREEMENT_SEGMENTS = (("head", "lshoulder"), ("head", "rshoulder"), ("lshoulder", "rshoulder"),
                      ("lshoulder", "rhip"), ("rshoulder", "lhip"), ("lshoulder", "lhip"), ("rshoulder", "rhip"),
                      ("lhip", "rhip"), ("lshoulder", "lelbow"), ("lelbow", "lwrist"), ("lwrist", "lhand"),
                      ("rshoulder", "relbow"), ("relbow", "rwrist"), ("rwrist", "rhand"), ("lhip", "lknee"),
                      ("lknee", "lankle"), ("rhip", "rknee"), ("rknee", "rankle"))


@runtime_checkable
class Likelihood(Protocol):
    """What the layered filter asks of an observation model (§3.4.1, eq. 3.33).

    ``available`` is False when the frame carries no evidence (the filter keeps its prediction
    and flags the frame).
    """

    available: bool

    def cost(self, states, region=None):
        """Cost (P,) of P states, inside the region's boxes (None: the whole observation)."""

    def log_weights(self, costs, beta=1.0):
        """Log of the annealed likelihood ``p(z|x)^β`` (eq. 3.16) of costs."""

    def region(self, joints, mean_state, descendants=True):
        """The observation region of a layer's joints (None: the whole body) at the mean state (eq. 3.33);
        ``descendants`` includes everything below the joints."""

    def joint_positions(self, states):
        """Joint positions (P×J×3) of P states at the model's bone lengths."""


@dataclass(frozen=True)
class Region:
    """Per-view pixel boxes ψ_v (C×4 ints: x0, y0, x1, y1, end-exclusive) of one layer (eq. 3.33),
    the skeleton joints of its part (sorted indices; None: the whole body) for the keypoint term, and
    the ``stride`` s of the silhouette counts: s > 1 lets the renderer count s² × the XOR on every
    s-th pixel of every s-th row (:meth:`addon.tracking.render.FastRenderer.xor_counts`)."""

    boxes: np.ndarray
    joints: np.ndarray | None = None
    stride: int = 1


class _BoxedLikelihood:
    """What the silhouette and depth likelihoods share: costs at the model's lengths, the annealed
    weights (eq. 3.16), the layer boxes ψ_v (eq. 3.33) and the views with evidence inside a box.
    A subclass sets ``skeleton``, ``bone_lengths``, ``rig``, ``scale``, ``region_margin``, ``views``
    (the views with evidence) and ``full`` (every view's whole image), and defines ``cost_at_lengths``."""

    def cost(self, poses, region=None):
        """Cost (P,) of P poses inside the region's boxes (None: the whole images)."""
        return self.cost_at_lengths(poses, self.bone_lengths, region)

    def log_weights(self, costs, beta=1.0):
        """Log of the annealed likelihood ``p(z|x)^β = exp(−β·λ·C)`` (eq. 3.16)."""
        return -beta * self.scale * np.asarray(costs)

    def region(self, joints, mean_pose, descendants=True):
        """Boxes ψ_v around the projected 3D box of ``joints`` at the mean pose (eq. 3.33).

        The 3D box encloses the joints of the layer and (with ``descendants``) everything below
        them (``None``: the whole body), grown by ``region_margin`` plus 0.3 × the part's longest
        bone (its anthropometric size).  The whole-body box gives the full-image cost up to a
        constant (the data outside it), so every layer renders and compares only inside a box.
        """
        return Region(layer_boxes(self.skeleton, self.bone_lengths, self.rig, joints, mean_pose, self.region_margin,
                                  descendants))

    def joint_positions(self, poses):
        """Joint positions (P×J×3) at the model's bone lengths."""
        return self.skeleton.joint_positions(poses, self.bone_lengths)

    def _views_in(self, region):
        """The views with evidence whose box in ``region`` is not empty."""
        boxes = region.boxes
        return [v for v in self.views if boxes[v, 2] > boxes[v, 0] and boxes[v, 3] > boxes[v, 1]]


def _checked_view_weights(view_weights, n_views):
    view_weights = np.asarray(view_weights, dtype=float)
    if view_weights.shape != (n_views,) or not np.all((view_weights >= 0) & (view_weights <= 1)):
        raise InputError(f"expected {n_views} view weights in [0, 1], got {view_weights}", source="silhouette likelihood")
    return view_weights


class SilhouetteLikelihood(_BoxedLikelihood):
    """The cost of pose particles against one frame's silhouettes (eq. 3.27, 3.29, 3.33).

    ``C(x) = Σ_v ψ_vᵀ|Z_v − X_v| / ψ_vᵀZ_v + κ·ζ(x)`` over the views with foreground; views
    whose silhouette is empty are left out (they carry no evidence) and ``available`` is False
    when no view is left — the filter then keeps its prediction and flags the frame. With a
    ``floor`` height (m), joints below it add ``floor_weight`` × their summed depth under it, so
    the body stays above the ground (not in the thesis: silhouettes alone let a body sink).
    ``view_weights`` (C, in [0, 1]; None: all 1, the thesis' sum) scale each view's XOR term;
    a view at 0 is not rendered (:meth:`with_view_weights`, the keypoint fusion's agreement).
    """

    def __init__(self, silhouettes, skeleton, bone_lengths, renderer, rig, collision_weight=10.0,
                 scale=20.0, region_margin=0.15, floor=None, floor_weight=20.0, view_weights=None):
        silhouettes = np.asarray(silhouettes)
        if silhouettes.ndim != 3 or silhouettes.shape[0] != len(rig):
            raise InputError(f"expected {len(rig)} silhouettes (one per camera) of H×W, got shape "
                             f"{silhouettes.shape}", source="silhouettes")
        canvas = (max(c.height for c in rig), max(c.width for c in rig))
        if silhouettes.shape[1:] != canvas:  # e.g. full-size masks with cameras scaled to a tracking width
            raise InputError(f"silhouettes of {silhouettes.shape[2]}×{silhouettes.shape[1]} for cameras of " + ", ".join(
                f"{c.name}: {c.width}×{c.height}" for c in rig) + " (masks and cameras must be scaled alike)",
                source="silhouettes")
        self.silhouettes = silhouettes.astype(bool)
        self.skeleton = skeleton
        self.bone_lengths = np.asarray(bone_lengths, dtype=float)
        self.renderer = renderer
        self.rig = rig
        self.collision_weight = collision_weight
        self.floor, self.floor_weight = floor, floor_weight
        self.scale = scale
        self.region_margin = region_margin
        self.foreground = self.silhouettes.reshape(len(rig), -1).sum(axis=1)
        self.views = np.flatnonzero(self.foreground > 0)
        self.available = len(self.views) > 0
        self.full = Region(np.array([[0, 0, c.width, c.height] for c in rig]))
        self.view_weights = None if view_weights is None else _checked_view_weights(view_weights, len(rig))

    def with_view_weights(self, view_weights):
        """The same likelihood with each view's XOR term scaled by ``view_weights`` (C, in [0, 1]),
        sharing this one's silhouettes and their counts."""
        weighted = copy.copy(self)
        weighted.view_weights = _checked_view_weights(view_weights, len(self.rig))
        return weighted

    def cost_at_lengths(self, poses, bone_lengths, region=None):
        """Cost (P,): normalised XOR inside the boxes (each view's scaled by its weight, when weighted)
        plus the collision (and floor) penalty, at other bone lengths (J or P×J; the anthropometric estimation)."""
        poses = np.atleast_2d(poses)
        region = region or self.full
        lengths = np.asarray(bone_lengths, dtype=float)
        kinematics = self.skeleton.forward_kinematics(poses, lengths)  # once: the renderer and ζ share it
        joints = kinematics.joint_positions
        views = self._views_in(region)
        if self.view_weights is not None:
            views = [v for v in views if self.view_weights[v] > 0]
        crops = [self.silhouettes[v, y0:y1, x0:x1] for v, (x0, y0, x1, y1) in enumerate(region.boxes)]
        normalisers = np.array([max(int(crop.sum()), int(0.01 * crop.size), 1) for crop in crops], dtype=float)
        boxes = region.boxes.copy()
        boxes[np.setdiff1d(np.arange(len(boxes)), views).astype(int)] = 0  # views without evidence: nothing to draw
        observed = [np.ascontiguousarray(self.silhouettes[v, y0:y1, x0:x1], np.uint8)
                    for v, (x0, y0, x1, y1) in enumerate(boxes)]
        coarse = {"stride": region.stride} if region.stride > 1 and getattr(self.renderer, "strides", False) else {}
        counts = self.renderer.xor_counts(poses, lengths, boxes, observed, kinematics=kinematics, **coarse)
        shares = 1.0 / normalisers if self.view_weights is None else self.view_weights / normalisers
        xor = counts[:, views] @ shares[views] if views else np.zeros(len(poses))
        cost = xor + self.collision_weight * self.skeleton.collision_depth(joints, lengths)
        if self.floor is not None:  # joints under the floor: their summed depth, metres (like ζ)
            cost = cost + self.floor_weight * np.clip(self.floor - joints[..., 2], 0.0, None).sum(axis=-1)
        return cost


class DepthLikelihood(_BoxedLikelihood):
    """The truncated depth SSD of pose particles against one frame (eq. 3.28, 3.33; module docstring).

    A :class:`Likelihood`; ``available`` is False when no view has ``min_foreground``
    foreground pixels (an empty or missing frame).

    ``depth`` C×H×W (or H×W for one camera), metres, NaN/0 = no reading; ``foreground`` the
    subject's pixels (default: every reading); ``renderer`` the model's depth, a
    :class:`addon.tracking.render.DepthRenderer` (e.g. :class:`~addon.tracking.render.MeshDepthRenderer`).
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
        self.full = Region(np.array([[0, 0, c.width, c.height] for c in rig]))

    def cost_at_lengths(self, poses, bone_lengths, region=None):
        """Cost (P,) of P poses inside the region's boxes, at other bone lengths (J or P×J)."""
        poses = np.atleast_2d(poses)
        region = region or self.full
        lengths = np.asarray(bone_lengths, dtype=float)
        views = self._views_in(region)
        if views:
            rendered, joints = self.renderer.depth_and_joints(poses, lengths, boxes=region.boxes)
        else:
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


class KeypointCost:
    """The keypoint term of one frame (module docstring): 2D keypoints (pixels C×K×2 in
    :data:`addon.tracking.keypoints.JOINTS` order, confidences C×K) against the model's joints."""

    def __init__(self, pixels, confidences, skeleton, rig, scale=KEYPOINT_SCALE, min_confidence=KEYPOINT_MIN_CONFIDENCE,
                 swap_penalty=KEYPOINT_SWAP_PENALTY):
        from .keypoints import JOINT_INDEX, JOINTS, LIMBS, MIRROR, keypoint_map

        pixels, confidences = np.asarray(pixels, float), np.asarray(confidences, float)
        if pixels.shape != (len(rig), len(JOINTS), 2) or confidences.shape != pixels.shape[:2]:
            raise InputError(f"expected keypoints of shape ({len(rig)}, {len(JOINTS)}, 2) with confidences "
                             f"({len(rig)}, {len(JOINTS)}), got {pixels.shape} and {confidences.shape}",
                             source="keypoints")
        usable = np.isfinite(pixels).all(axis=2) & np.isfinite(confidences) & (confidences >= min_confidence)
        self.pixels = np.where(usable[..., None], pixels, 0.0)
        self.weights = np.where(usable, confidences, 0.0)
        self.skeleton, self.rig = skeleton, rig
        self.sigma = scale * np.array([np.hypot(c.width, c.height) for c in rig])
        self.mapping = keypoint_map(skeleton)  # kept: the cost runs per particle batch
        self.anchors = self.mapping[1]
        self.mirror, self.swap_penalty = MIRROR, float(swap_penalty)
        self.groups = [np.array([JOINT_INDEX[side + s] for s in segments for side in "lr"])
                       for segments in LIMBS.values()]
        self.single = np.setdiff1d(np.arange(len(JOINTS)), np.concatenate(self.groups))
        self.available = bool(self.weights.any())

    def cost(self, joint_positions, joints=None):
        """Cost (P,) of posed skeleton joints (P×J×3); ``joints`` (skeleton indices; None: all) keep
        the keypoints their subtree moves."""
        from .keypoints import skeleton_keypoints

        points = skeleton_keypoints(self.skeleton, joint_positions, self.mapping)  # P×K×3
        inside = np.ones(len(self.anchors)) if joints is None else np.isin(self.anchors, joints).astype(float)
        weights = self.weights * inside[None]  # (model joint k, its own label)
        swapped = self.weights[:, self.mirror] * inside[None]  # (model joint k, the opposite side's label)
        totals = weights.sum(axis=1)
        out = np.zeros(len(points))
        for v in np.flatnonzero(totals > 0):
            projected, depth = self.rig[v].project_with_depth(points)
            straight = self._rho(projected - self.pixels[v], depth, self.sigma[v]) * weights[v]
            exchanged = self._rho(projected - self.pixels[v, self.mirror], depth, self.sigma[v]) * swapped[v]
            cost = straight[:, self.single].sum(axis=1)
            for g in self.groups:
                cost += np.minimum(straight[:, g].sum(axis=1),
                                   exchanged[:, g].sum(axis=1) + self.swap_penalty * weights[v, g].sum())
            out += cost / totals[v]
        return out

    @staticmethod
    def _rho(residuals, depth, sigma):
        """Geman–McClure ρ (P×K) of pixel residuals (P×K×2) at scale σ; 1 behind the camera."""
        r2 = np.sum(residuals ** 2, axis=-1) / sigma ** 2
        return np.where((depth > 0) & np.isfinite(r2), r2 / (1.0 + r2), 1.0)


def silhouette_agreement(silhouettes, points, rig, radius=AGREEMENT_RADIUS, scale=KEYPOINT_SCALE,
                         min_points=AGREEMENT_MIN_POINTS):
    """How far each view's silhouette (C×H×W) agrees with triangulated keypoints (K×3 in
    :data:`addon.tracking.keypoints.JOINTS` order, NaN: not triangulated) (module docstring):
    ``(inside, near)``, each C, NaN for a view that sees fewer than ``min_points`` of them in front of
    it and inside its image.  ``inside``: the share of the projected keypoints within ``scale`` × the
    image diagonal of the foreground; ``near``: the share of the foreground (every n-th pixel, at most
    :data:`AGREEMENT_SAMPLES`) within ``radius`` metres (at the keypoints' depth) of their 2D skeleton
    (:data:`AGREEMENT_SEGMENTS`)."""
    from scipy.ndimage import distance_transform_edt

    from .keypoints import JOINT_INDEX

    silhouettes = np.asarray(silhouettes, dtype=bool)
    points = np.asarray(points, dtype=float)
    known = np.isfinite(points).all(axis=1)
    segments = np.array([(JOINT_INDEX[a], JOINT_INDEX[b]) for a, b in AGREEMENT_SEGMENTS])
    segments = segments[known[segments].all(axis=1)]
    lonely = np.setdiff1d(np.flatnonzero(known), segments)  # triangulated without a segment: a point of its own
    segments = np.vstack([segments, np.stack([lonely, lonely], axis=1)]) if len(lonely) else segments
    inside, near = np.full(len(rig), np.nan), np.full(len(rig), np.nan)
    for v, camera in enumerate(rig):
        mask = silhouettes[v]
        pixels, depth = camera.project_with_depth(np.where(known[:, None], points, 0.0))
        seen = known & (depth > 0) & np.all((pixels >= 0) & (pixels < [camera.width, camera.height]), axis=1)
        if seen.sum() < min_points or not mask.any():
            continue
        distance = distance_transform_edt(~mask)
        u = np.clip(np.rint(pixels[seen]), 0, [camera.width - 1, camera.height - 1]).astype(int)  # centres at integers
        inside[v] = float(np.mean(distance[u[:, 1], u[:, 0]] <= scale * np.hypot(camera.width, camera.height)))
        ends = segments[np.all(depth[segments] > 0, axis=1)]  # never empty: the seen points are in front
        foreground = np.argwhere(mask)[:, ::-1].astype(float)  # pixel centres (x, y), at integers as the cameras'
        foreground = foreground[::-(-len(foreground) // AGREEMENT_SAMPLES)]  # every n-th: at most the samples
        a, b = pixels[ends[:, 0]], pixels[ends[:, 1]]
        span = b - a
        length2 = np.maximum(np.sum(span ** 2, axis=1), 1e-12)
        along = np.clip(np.einsum("nsd,sd->ns", foreground[:, None] - a[None], span) / length2, 0.0, 1.0)
        gap = np.linalg.norm(foreground[:, None] - (a[None] + along[..., None] * span[None]), axis=2)
        reach = camera.K[0, 0] * radius / (0.5 * (depth[ends[:, 0]] + depth[ends[:, 1]]))
        near[v] = float(np.mean(np.any(gap <= reach[None], axis=1)))
    return inside, near


def agreement_weights(inside, near, ramp=AGREEMENT_RAMP):
    """Per view silhouette weights (C, in [0, 1]) from :func:`silhouette_agreement`'s shares: each
    share mapped linearly from 0 at ``ramp[0]`` to 1 at ``ramp[1]``, the two multiplied; 1 where a
    share is NaN (nothing to judge by)."""
    lo, hi = ramp

    def mapped(share):
        return np.where(np.isfinite(share), np.clip((np.nan_to_num(share) - lo) / (hi - lo), 0.0, 1.0), 1.0)

    return mapped(np.asarray(inside, float)) * mapped(np.asarray(near, float))


def keypoint_view_weights(silhouettes, pixels, confidences, rig):
    """One frame's silhouette weights from its keypoints (pixels C×K×2, confidences C×K):
    ``(inside, near, weights)`` (C each) of the keypoints triangulated
    (:func:`addon.tracking.keypoints.triangulate`) against the silhouettes (C×H×W)."""
    from .keypoints import triangulate

    points = triangulate(pixels, confidences, rig, source="keypoints")[0]
    inside, near = silhouette_agreement(silhouettes, points, rig)
    return inside, near, agreement_weights(inside, near)


class KeypointLikelihood:
    """A :class:`Likelihood` plus the keypoint term: ``C = C_inner + weight · C_kp`` (module
    docstring).  It stands in for the wrapped likelihood (its silhouettes, rig, skeleton, floor,
    bone lengths, renderer and views are the wrapped one's), so the layered filters, the detection
    refinement (eq. 3.35), the length estimation, recovery and the hypothesis check use it unchanged.

    With ``weigh_views`` (a weighted term, a :class:`SilhouetteLikelihood` inside), each view's
    silhouette term is scaled by its agreement with the keypoints triangulated in this frame
    (:func:`silhouette_agreement`, :func:`agreement_weights`; module docstring): ``view_weights``
    (None when not weighed)."""

    def __init__(self, likelihood, keypoints, weight=KEYPOINT_WEIGHT, weigh_views=True):
        if not weight >= 0:
            raise InputError(f"the keypoint weight must be ≥ 0, got {weight}", source="keypoint likelihood")
        self.view_weights = None
        if weigh_views and weight > 0 and isinstance(likelihood, SilhouetteLikelihood) and keypoints.available:
            self.view_weights = keypoint_view_weights(likelihood.silhouettes, keypoints.pixels, keypoints.weights,
                                                      likelihood.rig)[2]
            likelihood = likelihood.with_view_weights(self.view_weights)
        self.likelihood, self.keypoints, self.weight = likelihood, keypoints, float(weight)
        self.available = likelihood.available

    def __getattr__(self, name):
        if name in ("silhouettes", "rig", "skeleton", "floor", "bone_lengths", "renderer", "views"):
            return getattr(self.likelihood, name)
        raise AttributeError(name)

    def cost(self, poses, region=None):
        """Cost (P,) of P poses inside the region (None: the whole observation)."""
        return self.cost_at_lengths(poses, self.likelihood.bone_lengths, region)

    def cost_at_lengths(self, poses, bone_lengths, region=None):
        """Cost (P,) at other bone lengths (J or P×J; the anthropometric estimation)."""
        poses = np.atleast_2d(poses)
        inner = self.likelihood.cost_at_lengths(poses, bone_lengths, region)
        joints = self.likelihood.skeleton.joint_positions(poses, bone_lengths)
        return inner + self.weight * self.keypoints.cost(joints, None if region is None else region.joints)

    def log_weights(self, costs, beta=1.0):
        return self.likelihood.log_weights(costs, beta)

    def region(self, joints, mean_pose, descendants=True):
        """The wrapped likelihood's boxes with the layer's joints (its subtree with ``descendants``)."""
        boxes = self.likelihood.region(joints, mean_pose, descendants).boxes
        if joints is None:
            return Region(boxes)
        part = subtree_joints(self.likelihood.skeleton, joints) if descendants else np.array(sorted(joints))
        return Region(boxes, part)

    def joint_positions(self, poses):
        return self.likelihood.joint_positions(poses)
