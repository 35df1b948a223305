"""3D body-part detection from multiple views and its use in the detector-driven filter (thesis §3.5.2–3.5.3, §3.6.5).

Per frame:

1. **Oriented surface points** Q: the visual hull of the silhouettes carved on a voxel grid
   around the previous pose, its boundary voxels, normals from the gradient of the smoothed
   occupancy (the two-step route of §3.5.3.1).
2. **Visibility** η_c(q) = −r̂_c·n̂_q for points that pass a z-buffer test in camera c, 0 otherwise,
   normalised over the cameras (eq. 3.24; r̂_c is the viewing ray, the per-pixel form of ẑ_c).
3. **Probability** Prob(q) = Σ_c η_c(q)·T_c(proj_c(q)) from the part detector's maps (eq. 3.25),
   read inside the observed silhouettes only: detections outside them never reach a surface point.
4. **Filtering**: Q' = {q : Prob(q) ≥ Γ} (eq. 3.26), Euclidean clusters of Q' (kd-tree, distance
   tolerance ϑ_tol, sizes ϑ_min..ϑ_max from the hand and head surface areas); the centroids are
   the 3D candidates.  Two additions against the phantom volumes of a hull of few views (measured
   on benchmarks/bench_detection.py): a candidate must be seen as a part by two cameras, and
   faces of one part that no camera links (the head between raised arms) are joined first.
5. **Assignment** to end-effectors from the previous pose (eq. 3.21): pairs of least distance
   inside each effector's gate Υ_n, taken greedily until none is left.

:class:`DetectionGuidance` hands the result to the layered filter: IK particles for the layers of
assigned effectors (eq. 3.22–3.23, :mod:`addon.tracking.ik`) and the refinement cost
C_fg + κ·C_dd (eq. 3.34–3.35).  Bad input never stops the filter: no candidates, candidates
outside the silhouettes (from other 3D detectors), candidates left over or ambiguous, targets
out of reach — the layer concerned runs as plain HPF and the frame's notes say why.
"""

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.ndimage import binary_erosion, gaussian_filter
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..body.errors import InputError
from .ik import REACH_TOLERANCE, ChainIK, effector_chain, effector_positions

VOXEL = 0.02  # metres
THRESHOLD = 0.5  # Γ of eq. 3.26
MARGIN = 0.4  # metres around the previous pose carved for the hull
MIN_VIEWS = 2  # cameras a candidate must be seen as a part by
VIEW_SHARE = 0.15  # share of a cluster's probability that makes a camera count as seeing it
PHANTOM_RADIUS = 0.06  # metres (at least) from a camera ray through a candidate where a one-view cluster is its phantom
# gates Υ_n (metres): a frame's motion of the part plus its size; wide for hands and feet, which
# move fast and must be found again after a lost frame (a candidate must also lie within the
# limb's reach of its root joint, so a wide gate cannot take the other side's hand)
GATES = {"head": 0.25, "lhand": 0.6, "rhand": 0.6, "lfoot": 0.6, "rfoot": 0.6}
AMBIGUITY = 1.2  # a runner-up candidate this close (ratio of distances) makes an assignment ambiguous
MIN_REACH = 0.1  # share of IK attempts that must reach the target, or the layer falls back
DD_CAP = 0.3  # metres: C_dd counts a detection at most this far from its nearest effector


@dataclass
class Detections:
    """One frame's 3D candidates (U×3, metres) with their cluster sizes and what was rejected.

    ``rejected`` maps a reason ("small clusters", "large clusters", "seen by too few views") to a
    count; ``surface_points`` is the size of Q.
    """

    candidates: np.ndarray
    sizes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    rejected: dict = field(default_factory=dict)
    surface_points: int = 0


def _votes(centres, silhouettes, rig):
    """Per point: how many cameras see it in front inside the image, and how many of those inside the silhouette."""
    votes = np.zeros(len(centres), dtype=np.int16)
    seen = np.zeros(len(centres), dtype=np.int16)
    for camera, silhouette in zip(rig, silhouettes):
        pixels, depth = camera.project_with_depth(centres)
        u, v = np.rint(pixels[:, 0]).astype(np.int64), np.rint(pixels[:, 1]).astype(np.int64)
        inside = (depth > 0) & (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
        seen += inside
        votes[inside] += silhouette[v[inside], u[inside]]
    return votes, seen


def _grown(silhouettes, rig, centres, size):
    """Silhouettes dilated by the largest image radius of a voxel of ``size`` at these centres:
    a voxel whose centre falls outside them cannot touch the silhouette."""
    out = []
    for camera, silhouette in zip(rig, silhouettes):
        depth = centres @ camera.R[2] + camera.t[2]
        near = max(float(np.min(depth[depth > 0])) if np.any(depth > 0) else 1.0, 0.3)
        radius = int(np.ceil(camera.K[0, 0] * size * np.sqrt(3) / 2 / near))
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1,) * 2)
        out.append(cv2.dilate(silhouette.astype(np.uint8), kernel).astype(bool))
    return out


def visual_hull(silhouettes, rig, lo, hi, voxel=VOXEL, misses=0, levels=3):
    """Voxels of size ``voxel`` in the box ``lo``..``hi`` whose centres project inside the
    silhouettes of every view that sees them (up to ``misses`` views may disagree), carved coarse
    to fine: ``levels − 1`` halvings from voxels of ``voxel·2^(levels−1)``, each level testing
    only the children of the voxels kept above (against silhouettes grown by the voxel's image
    radius, so no thin limb is lost).  Returns the integer indices (N×3) of the occupied voxels
    and the grid origin (centre of voxel 0, 0, 0)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    silhouettes = [np.asarray(s, dtype=bool) for s in silhouettes]
    size = voxel * 2 ** (levels - 1)
    shape = np.maximum(np.ceil((hi - lo) / size).astype(int), 1)
    index = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), axis=-1).reshape(-1, 3)
    children = np.stack(np.meshgrid(*[[0, 1]] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    for level in range(levels):
        centres = lo + size * (index + 0.5)
        masks = silhouettes if level == levels - 1 else _grown(silhouettes, rig, centres, size)
        votes, seen = _votes(centres, masks, rig)
        index = index[(seen >= 2) & (votes >= seen - misses)]
        if level < levels - 1:
            index = (2 * index[:, None] + children[None]).reshape(-1, 3)
            size /= 2
    return index, lo + 0.5 * voxel


def surface_points(occupied, origin, voxel=VOXEL):
    """Oriented points on the hull of occupied voxels (N×3 integer indices): the voxels with an
    empty face neighbour (N'×3 metres) and outward normals (N'×3) from the gradient of the
    occupancy smoothed over one voxel."""
    if not len(occupied):
        return np.zeros((0, 3)), np.zeros((0, 3))
    base = occupied.min(axis=0) - 3
    local = occupied - base
    grid = np.zeros(local.max(axis=0) + 4, dtype=bool)
    grid[tuple(local.T)] = True
    boundary = grid & ~binary_erosion(grid, border_value=0)
    index = np.argwhere(boundary)
    smooth = gaussian_filter(grid.astype(np.float32), 1.0)
    grad = np.stack([g[tuple(index.T)] for g in np.gradient(smooth)], axis=1)
    norm = np.linalg.norm(grad, axis=1, keepdims=True)
    normals = np.where(norm > 1e-6, -grad / np.maximum(norm, 1e-6), 0.0)
    return origin + voxel * (index + base), normals


def visibility(points, normals, rig, voxel=VOXEL):
    """η_c(q) (C×N) of eq. 3.24, normalised so Σ_c η_c(q) = 1 where any camera sees q.

    A point is visible from camera c when no surface point nearer the camera falls in its
    z-buffer cell (cells of about one projected voxel; depth tolerance two voxels).
    """
    eta = np.zeros((len(rig), len(points)))
    if not len(points):
        return eta
    for c, camera in enumerate(rig):
        pixels, depth = camera.project_with_depth(points)
        front = depth > 0
        cell = max(1.0, 1.5 * camera.K[0, 0] * voxel / max(float(np.median(depth[front])) if front.any() else 1.0,
                                                             1e-3))
        cu, cv = np.floor(pixels[:, 0] / cell).astype(np.int64), np.floor(pixels[:, 1] / cell).astype(np.int64)
        cols, rows = int(np.ceil(camera.width / cell)), int(np.ceil(camera.height / cell))
        inside = front & (cu >= 0) & (cu < cols) & (cv >= 0) & (cv < rows)
        flat = cv * cols + cu
        zbuffer = np.full(rows * cols, np.inf)
        np.minimum.at(zbuffer, flat[inside], depth[inside])
        visible = inside.copy()
        visible[inside] = depth[inside] <= zbuffer[flat[inside]] + 2 * voxel
        rays = points - camera.center
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        eta[c] = np.where(visible, np.maximum(-np.einsum("ij,ij->i", rays, normals), 0.0), 0.0)
    total = eta.sum(axis=0)
    return np.where(total > 0, eta / np.maximum(total, 1e-12), 0.0)


def surface_probability(points, eta, rig, maps):
    """Per camera, η_c(q)·T_c(proj_c(q)) (C×N) for per-view probability maps (C of H×W): their sum
    over the cameras is Prob(q) of eq. 3.25."""
    terms = np.zeros((len(rig), len(points)))
    for c, (camera, image) in enumerate(zip(rig, maps)):
        image = np.asarray(image, dtype=float)
        pixels = camera.project(points)
        u = np.clip(np.rint(pixels[:, 0]).astype(np.int64), 0, image.shape[1] - 1)
        v = np.clip(np.rint(pixels[:, 1]).astype(np.int64), 0, image.shape[0] - 1)
        terms[c] = eta[c] * image[v, u]
    return terms


def cluster_limits(skeleton, bone_lengths, voxel=VOXEL):
    """(ϑ_tol, ϑ_min, ϑ_max, ϑ_merge) of the clustering from anthropometrics: ϑ_tol joins face and
    diagonal neighbours; ϑ_min is a fifth of a hand's surface, ϑ_max twice the head's (in voxels);
    clusters short of views whose centres are closer than a head (ϑ_merge) are one part."""
    lengths = np.asarray(bone_lengths, float)

    def length(name, fallback):
        return lengths[skeleton.joint_index[name]] if name in skeleton.joint_index else fallback

    hand = max(length("lhand", 0.09), 0.05) + 0.03  # the hand capsule runs past its joints
    hand_radius = hand / 3.0
    head_radius = 0.4 * length("head_top", 0.24)
    hand_area = 2 * np.pi * hand_radius * hand + 4 * np.pi * hand_radius ** 2
    head_area = 4 * np.pi * head_radius ** 2
    return (1.8 * voxel, max(3, int(0.2 * hand_area / voxel ** 2)), int(2.0 * head_area / voxel ** 2) + 1,
            2.0 * head_radius)


def _groups(points, distance):
    """Labels of the connected components of points joined within ``distance`` (kd-tree)."""
    pairs = cKDTree(points).query_pairs(distance, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(points),) * 2)
    return connected_components(graph, directed=False)


def _phantoms(lonely, accepted, radii, views_of, rig):
    """Which single-view clusters (centres ``lonely``, their camera ``views_of``) lie on their
    camera's ray in front of an accepted candidate (centres ``accepted``), within its radius."""
    out = np.zeros(len(lonely), dtype=bool)
    if not len(accepted):
        return out
    for i, (centre, c) in enumerate(zip(lonely, views_of)):
        camera = rig[int(c)]
        pixels, depths = camera.project_with_depth(np.vstack([centre, accepted]))
        near = np.linalg.norm(pixels[1:] - pixels[0], axis=1) <= camera.K[0, 0] * radii / np.maximum(depths[1:], 1e-3)
        out[i] = bool(np.any(near & (depths[1:] > depths[0])))
    return out


def cluster_candidates(points, terms, threshold, tolerance, min_size, max_size, merge=0.0, min_views=MIN_VIEWS,
                       rig=None):
    """Candidates (U×3): probability-weighted centroids of the Euclidean clusters of the points
    with Prob ≥ Γ (eq. 3.26) whose size is within [ϑ_min, ϑ_max]; with sizes and rejections.

    ``terms`` (C×N) are the per-camera terms of Prob (:func:`surface_probability`).  A cluster
    must draw at least :data:`VIEW_SHARE` of its probability from each of ``min_views`` cameras:
    a part seen as skin by one camera only is most often a phantom volume of the hull on that
    camera's ray through a real part (the visual hull of few views has such ghosts).  Clusters
    short of views whose centres lie within ``merge`` of each other are first joined: the faces
    of one part seen by different cameras, split where no camera sees the surface between them
    (the head between raised arms).  With the ``rig``, a cluster seen by one camera only is kept
    unless it lies on that camera's ray in front of a candidate seen by more — a phantom's
    signature; a hand held in front of the chin is seen by the front camera alone.
    """
    prob = terms.sum(axis=0)
    keep = prob >= threshold
    likely, weight = points[keep], prob[keep]
    if not len(likely):
        return Detections(np.zeros((0, 3)), surface_points=len(points))
    count, labels = _groups(likely, tolerance)

    def summarise(labels, count):
        mass = np.bincount(labels, weight, count)
        centres = np.stack([np.bincount(labels, weight * likely[:, k], count) for k in range(3)], axis=1) / mass[:, None]
        per_camera = np.stack([np.bincount(labels, t[keep], count) for t in terms]) / mass  # C×clusters
        return (np.bincount(labels, minlength=count), centres, np.sum(per_camera >= VIEW_SHARE, axis=0),
                per_camera.argmax(axis=0))

    def radii(labels, count, centres):
        """RMS distance of each cluster's points to its centre."""
        spread = np.bincount(labels, np.sum((likely - centres[labels]) ** 2, axis=1), count)
        return np.sqrt(spread / np.maximum(np.bincount(labels, minlength=count), 1))

    sizes, centroids, views, best = summarise(labels, count)
    lonely = np.flatnonzero((sizes >= min_size) & (views < min_views))
    if merge > 0 and len(lonely) > 1:  # faces of one part seen by different cameras, split apart
        joined = np.arange(count)
        joined[lonely] = lonely[_groups(centroids[lonely], merge)[1]]
        labels = np.unique(joined, return_inverse=True)[1][labels]
        count = labels.max() + 1
        sizes, centroids, views, best = summarise(labels, count)
    small = sizes < min_size
    large = sizes > max_size
    single = ~small & ~large & (views < min_views)
    if rig is not None and single.any():
        lonely, seen = np.flatnonzero(single), ~small & ~large & ~single
        reach = np.maximum(radii(labels, count, centroids)[seen], PHANTOM_RADIUS)
        phantom = _phantoms(centroids[lonely], centroids[seen], reach, best[lonely], rig)
        single[lonely[~phantom]] = False
    good = ~small & ~large & ~single
    rejected = {"small clusters": int(small.sum()), "large clusters": int(large.sum()),
                "seen by too few views": int(single.sum())}
    order = np.argsort(-sizes[good])
    return Detections(centroids[good][order], sizes[good][order], rejected, len(points))


class MultiViewPartDetector:
    """3D candidates of the parts an image detector fires on, fused over the views (§3.5.3).

    ``images`` is indexable by frame, each item the C RGB images (H×W×3 uint8) of the rig's
    views; ``part_detector`` follows :mod:`addon.tracking.skin_colour`'s interface.  Maps are
    resized to the camera size when the footage has another resolution.
    """

    def __init__(self, rig, part_detector, images, voxel=VOXEL, threshold=THRESHOLD, margin=MARGIN, dilate=1,
                 misses=0, min_views=MIN_VIEWS):
        self.rig, self.part_detector, self.images = rig, part_detector, images
        self.parts = tuple(part_detector.parts)
        self.voxel, self.threshold, self.margin, self.dilate, self.misses = voxel, threshold, margin, dilate, misses
        self.min_views = min(min_views, len(rig))

    @property
    def settings(self):
        """What makes two detectors give different candidates (for checkpoint fingerprints)."""
        return (type(self.part_detector).__name__, self.parts, self.voxel, self.threshold, self.margin, self.dilate,
                self.misses, self.min_views)

    def maps(self, t):
        """The part detector's probability maps of frame t, one per camera at the camera's size."""
        images = self.images[t]
        if len(images) != len(self.rig):
            raise InputError(f"{len(images)} images for {len(self.rig)} cameras", source="detector images",
                             where=f"frame {t}")
        maps = self.part_detector.probability_maps(images)
        return [m if m.shape == (cam.height, cam.width) else
                cv2.resize(np.asarray(m, np.float32), (cam.width, cam.height), interpolation=cv2.INTER_LINEAR)
                for m, cam in zip(maps, self.rig)]

    def detect(self, t, silhouettes, joint_positions, skeleton, bone_lengths):
        """:class:`Detections` of frame t from its silhouettes (C×H×W) around the previous pose's joints."""
        observed = np.asarray(silhouettes, dtype=bool)
        silhouettes = observed
        if self.dilate:
            kernel = np.ones((2 * self.dilate + 1,) * 2, np.uint8)
            silhouettes = np.stack([cv2.dilate(s.astype(np.uint8), kernel).astype(bool) for s in observed])
        lo = joint_positions.min(axis=0) - self.margin
        hi = joint_positions.max(axis=0) + self.margin
        occupied, origin = visual_hull(silhouettes, self.rig, lo, hi, self.voxel, self.misses)
        points, normals = surface_points(occupied, origin, self.voxel)
        if not len(points):
            return Detections(np.zeros((0, 3)))
        eta = visibility(points, normals, self.rig, self.voxel)
        # the detector counts inside the observed silhouettes only (skin-like background gives no
        # probability); just outside them each pixel takes the largest value inside within
        # 1 + dilate pixels, because the hull's corners — and its dilation — put surface points on
        # the contour, outside the part's pixels
        grow = np.ones((2 * (1 + self.dilate) + 1,) * 2, np.uint8)
        maps = []
        for m, s in zip(self.maps(t), observed):
            inside = (m * s).astype(np.float32)
            maps.append(np.where(s, inside, cv2.dilate(inside, grow)))
        terms = surface_probability(points, eta, self.rig, maps)
        return cluster_candidates(points, terms, self.threshold, *cluster_limits(skeleton, bone_lengths, self.voxel),
                                  self.min_views, self.rig)


def assign(candidates, effectors, gates, admissible=None):
    """Eq. 3.21 by its iterative solution: repeatedly pair the effector and candidate of least
    distance inside the effector's gate.  ``effectors`` N×3, ``gates`` (N,), ``admissible`` an
    optional N×M mask of allowed pairs; returns (N,) candidate indices (−1: none) and the N×M
    distance matrix D."""
    candidates = np.asarray(candidates, float).reshape(-1, 3)
    D = np.linalg.norm(np.asarray(effectors, float)[:, None] - candidates[None], axis=-1)
    allowed = D <= np.asarray(gates, float)[:, None]
    if admissible is not None:
        allowed &= admissible
    free = np.where(allowed, D, np.inf)
    assignment = np.full(len(D), -1)
    while np.isfinite(free).any():
        n, m = np.unravel_index(np.argmin(free), free.shape)
        assignment[n] = m
        free[n, :] = np.inf
        free[:, m] = np.inf
    return assignment, D


def inside_silhouettes(points, silhouettes, rig, misses=0):
    """(U,) True for 3D points inside the silhouettes of every view that sees them (up to ``misses``)."""
    votes, seen = _votes(np.asarray(points, float).reshape(-1, 3), [np.asarray(s, bool) for s in silhouettes], rig)
    return (seen >= 1) & (votes >= seen - misses)


class DetectionCostLikelihood:
    """C_rf = C_fg + κ·C_dd (eq. 3.35), C_dd the mean distance from each detection to its nearest
    end-effector (eq. 3.34, capped at :data:`DD_CAP` so a stray detection adds a constant); a
    :class:`addon.tracking.likelihood.Likelihood` over the wrapped one."""

    def __init__(self, likelihood, skeleton, bone_lengths, detections, chains, kappa, cap=DD_CAP):
        self.likelihood, self.skeleton, self.bone_lengths = likelihood, skeleton, bone_lengths
        self.detections, self.chains, self.kappa, self.cap = np.asarray(detections, float), chains, kappa, cap
        self.available = likelihood.available

    def detection_cost(self, states):
        joints = self.skeleton.joint_positions(states, self.bone_lengths)
        ends = effector_positions(self.skeleton, joints, self.chains)  # P×K×3
        d = np.linalg.norm(ends[:, None] - self.detections[None, :, None], axis=-1).min(axis=2)  # P×U
        return np.minimum(d, self.cap).mean(axis=1)

    def cost(self, states, region=None):
        return self.likelihood.cost(states, region) + self.kappa * self.detection_cost(np.atleast_2d(states))

    def log_weights(self, costs, beta=1.0):
        return self.likelihood.log_weights(costs, beta)

    def region(self, joints, mean_state, descendants=True):
        return self.likelihood.region(joints, mean_state, descendants)

    def joint_positions(self, states):
        return self.likelihood.joint_positions(states)


class DetectionGuidance:
    """One frame's detections as the filter uses them (the ``guidance`` of
    :meth:`addon.tracking.filter.LayeredParticleFilter.step`).

    ``targets`` maps effector names to their assigned 3D detection; ``blocked`` maps effectors of
    the detector's parts without a usable detection to the reason; ``shares`` maps layer indices
    to the IK share α' = 1 − α carried from the previous frame.
    """

    def __init__(self, skeleton, bone_lengths, candidates, targets, parts, blocked=None, shares=None, notes=()):
        self.skeleton, self.bone_lengths = skeleton, np.asarray(bone_lengths, float)
        self.candidates = np.asarray(candidates, float).reshape(-1, 3)
        self.targets, self.parts = dict(targets), tuple(parts)
        self.blocked, self.shares, self.notes = dict(blocked or {}), dict(shares or {}), list(notes)
        self._ik, self._explored = {}, set()

    def share(self, layer_index, default):
        return self.shares.get(layer_index, default)

    def _solver(self, name):
        if name not in self._ik:
            self._ik[name] = ChainIK(self.skeleton, effector_chain(self.skeleton, name), self.bone_lengths)
        return self._ik[name]

    def propose(self, layer, states, share, rng):
        """Mix IK particles into a layer's propagated particles (eq. 3.23): a share of them, drawn at
        random, is moved by IK onto each assigned effector of the layer.  The first layer of an
        effector in the frame samples swivel angles; later ones (the elbow after the shoulder)
        take the pure swing, keeping the swivel the earlier layer selected.  Returns the
        particles, the mask of IK particles (None when the layer falls back to plain HPF) and a note."""
        wanted = [e for e in layer.effectors if e in self.parts]
        reasons = [f"{e}: {self.blocked[e]}" for e in wanted if e in self.blocked]
        active = [e for e in wanted if e in self.targets]
        if not active:
            return states, None, "; ".join(reasons) + " (plain HPF)" if reasons else ""
        chosen = np.flatnonzero(rng.random(len(states)) < share)
        ik = np.zeros(len(states), dtype=bool)
        if not len(chosen):
            return states, ik, "; ".join(reasons)
        states = states.copy()
        moved = np.ones(len(chosen), dtype=bool)
        solved_any = False
        for name in active:
            solved, ok = self._solver(name).solve(states[chosen], self.targets[name], rng,
                                                  swivel=name not in self._explored)
            self._explored.add(name)
            if ok.mean() < MIN_REACH:
                reasons.append(f"{name}: target out of reach")
                continue
            states[chosen] = solved
            moved &= ok
            solved_any = True
        if not solved_any or not moved.any():
            return states, None, "; ".join(reasons) + " (plain HPF)"
        ik[chosen[moved]] = True
        return states, ik, "; ".join(reasons)

    def refinement(self, likelihood, kappa):
        """The refinement layer's likelihood (eq. 3.35): κ = 0 without detections."""
        if not len(self.candidates) or kappa == 0:
            return likelihood, "no detections (κ = 0)"
        chains = [effector_chain(self.skeleton, name) for name in self.parts]
        return DetectionCostLikelihood(likelihood, self.skeleton, self.bone_lengths, self.candidates, chains,
                                       kappa), ""


def frame_guidance(detector, t, silhouettes, previous_joints, skeleton, bone_lengths, shares=None, gates=None):
    """Detect, check and assign one frame's candidates; a :class:`DetectionGuidance` and the
    frame's :class:`Detections`.  ``previous_joints`` (J×3) is the previous frame's estimate."""
    gates = {**GATES, **(gates or {})}
    detections = detector.detect(t, silhouettes, previous_joints, skeleton, bone_lengths)
    candidates = np.asarray(detections.candidates, float).reshape(-1, 3)
    parts = tuple(p for p in detector.parts if p in skeleton.effectors or p in gates)
    notes = []
    if len(candidates):
        outside = ~inside_silhouettes(candidates, silhouettes, detector.rig, misses=1)
        if outside.any():
            notes.append(f"{int(outside.sum())} detections outside the silhouettes ignored")
            candidates = candidates[~outside]
    if not len(candidates):
        blocked = {p: "no detections" for p in parts}
        return DetectionGuidance(skeleton, bone_lengths, candidates, {}, parts, blocked, shares,
                                 notes + ["no detections"]), detections
    chains = [effector_chain(skeleton, p) for p in parts]
    previous_joints = np.asarray(previous_joints, float)
    ends = effector_positions(skeleton, previous_joints[None], chains)[0]
    reach = np.array([ChainIK(skeleton, chain, bone_lengths).reach_range()[1] + REACH_TOLERANCE for chain in chains])
    roots = previous_joints[[chain.root for chain in chains]]
    within_reach = np.linalg.norm(roots[:, None] - candidates[None], axis=-1) <= reach[:, None] + MARGIN
    assignment, D = assign(candidates, ends, [gates.get(p, 0.4) for p in parts], within_reach)
    targets, blocked = {}, {}
    for n, part in enumerate(parts):
        m = assignment[n]
        if m < 0:
            blocked[part] = "no detection inside its gate"
            continue
        others = np.setdiff1d(np.flatnonzero(D[n] <= gates.get(part, 0.4)), assignment[assignment >= 0])
        if np.any(D[n, others] < AMBIGUITY * D[n, m]):
            blocked[part] = "ambiguous: a spare candidate is nearly as close"
            continue
        targets[part] = candidates[m]
    spare = len(candidates) - int(np.sum(assignment >= 0))
    if spare > 0:
        notes.append(f"{spare} candidates left unassigned")
    return DetectionGuidance(skeleton, bone_lengths, candidates, targets, parts, blocked, shares, notes), detections


class FootageFrames:
    """RGB footage of a rig, frame by frame: ``frames[t]`` is the C images (H×W×3 uint8, RGB) of
    frame t at each camera's size.  ``sources`` holds one entry per camera: a folder of images (read
    on demand, in name order), a video file (read once) or a list of arrays."""

    def __init__(self, sources, rig):
        from .observations import IMAGE_SUFFIXES, read_frames

        self.rig, self.views = rig, []
        for camera, source in zip(rig, sources):
            if isinstance(source, (list, tuple)):
                self.views.append(list(source))
                continue
            path = Path(source)
            if path.is_dir():
                files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
                if not files:
                    raise InputError("no images in the folder", source=path)
                self.views.append(files)
            else:
                self.views.append(read_frames(path))
        if len(self.views) != len(rig):
            raise InputError(f"footage for {len(self.views)} of {len(rig)} cameras", source="footage")
        counts = {camera.name: len(v) for camera, v in zip(rig, self.views)}
        if len(set(counts.values())) != 1:
            raise InputError("frame counts differ across cameras: " + ", ".join(f"{n}: {c}" for n, c in counts.items()),
                             source="footage")

    def __len__(self):
        return len(self.views[0])

    def __getitem__(self, t):
        out = []
        for camera, view in zip(self.rig, self.views):
            image = view[t]
            if isinstance(image, Path):
                raw = cv2.imread(str(image), cv2.IMREAD_COLOR)
                if raw is None:
                    raise InputError("unreadable image", source=image)
                image = cv2.cvtColor(raw, cv2.COLOR_BGR2RGB)
            image = np.asarray(image)
            if image.shape[:2] != (camera.height, camera.width):
                image = cv2.resize(image, (camera.width, camera.height), interpolation=cv2.INTER_AREA)
            out.append(image)
        return out


def skin_part_detector(rig, skin_model, footage=None, sources=None):
    """The multi-view skin detector of the detector-driven presets (§3.5.3): a skin colour model
    (a :class:`addon.tracking.skin_colour.SkinColourModel` or the path of its ``.npz``) fused over
    the rig's RGB footage — ``sources`` (one folder, video or image list per camera) or, from a
    ``footage`` folder, per camera the folder ``<footage>/<camera>`` or else a video ``<footage>/<camera>.*``."""
    from .observations import camera_footage
    from .skin_colour import SkinColourModel

    model = skin_model if isinstance(skin_model, SkinColourModel) else SkinColourModel.load(skin_model)
    if sources is None:
        sources = [camera_footage(footage, name) for name in rig.names]
    return MultiViewPartDetector(rig, model, FootageFrames(sources, rig))
