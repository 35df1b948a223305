"""Shape from silhouette: the visual hull of calibrated views, split into people and objects.

The visual hull is the largest volume whose projection lies inside every view's silhouette
[Laurentini 1994]. It is carved on a voxel grid, coarse to fine: a voxel is kept when every camera
that sees it has foreground there (with ``tolerance`` views allowed to disagree, for holes in a
silhouette) and at least two cameras have foreground there. The kept voxels are split into 3D connected
components — one per person or object in the capture area — so one of them can be chosen (the
largest, the one nearest a point the user gives) and the others masked out of every view before
the likelihood sees them. The lowest points of the hull also give the floor.
"""

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from ..body.errors import InputError


@dataclass(frozen=True)
class Hull:
    """Occupied voxel centres (N×3, metres) of a carved hull, the voxel size and their component labels."""

    points: np.ndarray
    voxel: float
    labels: np.ndarray  # (N,) component of each point, 0 … K−1, largest first

    @property
    def n_components(self):
        return int(self.labels.max()) + 1 if len(self.labels) else 0

    def component(self, k):
        """The points of component ``k`` (0 is the largest)."""
        return self.points[self.labels == k]

    def summary(self):
        """Per component: voxel count, volume (m³), centroid, lowest and highest z — the largest first."""
        rows = []
        for k in range(self.n_components):
            p = self.component(k)
            rows.append({"voxels": len(p), "volume_m3": len(p) * self.voxel ** 3, "centroid": p.mean(0).tolist(),
                         "z_min": float(p[:, 2].min()), "z_max": float(p[:, 2].max())})
        return rows


def capture_bounds(rig, floor=0.0, height=2.3, margin=0.5):
    """A box (3×2, min/max per axis) over the capture area: the cameras' footprint in x and y
    (cameras surround it), from the floor to ``height`` above it."""
    centres = np.array([camera.center for camera in rig])
    low, high = centres[:, :2].min(0) - margin, centres[:, :2].max(0) + margin
    return np.array([[low[0], high[0]], [low[1], high[1]], [floor - 0.1, floor + height]])


def _support(points, silhouettes, rig):
    """For every point (N×3): how many cameras see it in their image, and how many of those have foreground."""
    seen = np.zeros(len(points), dtype=np.int16)
    inside = np.zeros(len(points), dtype=np.int16)
    for c, camera in enumerate(rig):
        pixels, depth = camera.project_with_depth(points)
        x, y = np.floor(pixels[:, 0] + 0.5), np.floor(pixels[:, 1] + 0.5)
        visible = (depth > 0.05) & (x >= 0) & (y >= 0) & (x < camera.width) & (y < camera.height)
        xi, yi = x[visible].astype(int), y[visible].astype(int)
        seen[visible] += 1
        inside[np.flatnonzero(visible)[silhouettes[c][yi, xi]]] += 1
    return seen, inside


def carve(silhouettes, rig, bounds=None, voxel=0.03, coarse=0.09, tolerance=0, min_views=3):
    """The visual hull of one frame's views (C×H×W bool, sized as ``rig``'s cameras).

    Carved at ``coarse`` first, then at ``voxel`` inside the kept coarse cells and their
    neighbours. ``tolerance``: views that may miss a voxel (0: a strict hull); ``min_views``:
    cameras that must see a voxel (fewer than all where the cameras' fields of view leave the
    volume poorly constrained; capped at the number of cameras). Returns a :class:`Hull` with
    26-connected components, the largest first.
    """
    if len(silhouettes) != len(rig):
        raise InputError(f"need one silhouette per camera ({len(rig)}), got {len(silhouettes)}", source="visual hull")
    for camera, mask in zip(rig, silhouettes):  # a shared canvas holds each view in its top-left corner
        if np.shape(mask)[0] < camera.height or np.shape(mask)[1] < camera.width:
            raise InputError(f"the silhouette of {camera.name} is {np.shape(mask)[1]}×{np.shape(mask)[0]}, the "
                             f"camera {camera.width}×{camera.height}", source="visual hull")
    silhouettes = [np.asarray(mask, dtype=bool)[:camera.height, :camera.width] for mask, camera in zip(silhouettes, rig)]
    bounds = capture_bounds(rig) if bounds is None else np.asarray(bounds, dtype=float)
    cells = _grid(bounds, coarse)
    min_views = max(2, min(min_views, len(rig)))
    kept = _kept(cells.reshape(-1, 3), silhouettes, rig, tolerance, min_views).reshape(cells.shape[:3])
    kept = ndimage.binary_dilation(kept, iterations=1)
    steps = int(round(coarse / voxel))
    fine_voxel = coarse / steps
    offsets = (np.stack(np.meshgrid(*[np.arange(steps)] * 3, indexing="ij"), -1).reshape(-1, 3) + 0.5) \
        * fine_voxel - coarse / 2
    fine = (cells[kept][:, None, :] + offsets[None]).reshape(-1, 3)
    points = fine[_kept(fine, silhouettes, rig, tolerance, min_views)]
    return Hull(points, fine_voxel, _components(points, bounds[:, 0], fine_voxel))


def _grid(bounds, step):
    axes = [np.arange(low + step / 2, high, step) for low, high in bounds]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)


def _kept(points, silhouettes, rig, tolerance, min_views):
    seen, inside = _support(points, silhouettes, rig)
    return (seen >= min_views) & (inside >= 2) & (inside >= seen - tolerance)


def inside_hull(points, silhouettes, rig, tolerance=1):
    """Whether each point (N×3) lies in the visual hull of one frame's views: at least two cameras
    have foreground there and at most ``tolerance`` of the cameras that see it have none."""
    return _kept(np.asarray(points, dtype=float).reshape(-1, 3), silhouettes, rig, tolerance, 2)


def _components(points, origin, voxel):
    """26-connected components of the voxels at ``points``, relabelled largest first."""
    if not len(points):
        return np.zeros(0, dtype=int)
    index = np.floor((points - origin) / voxel).astype(int)
    index -= index.min(0)
    grid = np.zeros(index.max(0) + 1, dtype=bool)
    grid[tuple(index.T)] = True
    labelled, count = ndimage.label(grid, structure=np.ones((3, 3, 3)))
    labels = labelled[tuple(index.T)] - 1
    order = np.argsort(-np.bincount(labels, minlength=count), kind="stable")
    rank = np.empty(count, dtype=int)
    rank[order] = np.arange(count)
    return rank[labels]


def people_hull(silhouettes, rig, voxel=0.03):
    """``(hull, people)`` of one frame: the strict hull, or — when holes in real silhouettes carve
    every person away — the hull that lets one view miss (from three cameras on)."""
    for tolerance in (0, 1) if len(rig) >= 3 else (0,):
        hull = carve(silhouettes, rig, voxel=voxel, tolerance=tolerance)
        found = people(hull, rig, silhouettes)
        if found:
            break
    return hull, found


def people(hull, rig, silhouettes, min_volume=0.01, min_height=0.8, min_exclusive=0.2):
    """Components that are people: tall and big enough (0.01 m³ ≈ a tenth of a body; 0.8 m tall),
    and not *phantoms*.

    With several people, view cones of different people intersect in volumes that every view
    explains — phantoms of the hull. A component is real when some view shows silhouette pixels
    that only it explains (at least ``min_exclusive`` of its projection there); a phantom's
    pixels all belong to the others. The least exclusive component is dropped until every one
    left is real. Returns component indices, the largest first.
    """
    candidates = [k for k, row in enumerate(hull.summary())
                  if row["volume_m3"] >= min_volume and row["z_max"] - row["z_min"] >= min_height]
    masks = {k: [projected_mask(hull.component(k), camera, hull.voxel, 0)
                 & np.asarray(view, dtype=bool)[:camera.height, :camera.width]
                 for camera, view in zip(rig, silhouettes)] for k in candidates}
    while candidates:
        shares = []
        for k in candidates:
            others = [np.any([masks[j][c] for j in candidates if j != k] or [np.zeros_like(m)], axis=0)
                      for c, m in enumerate(masks[k])]
            shares.append(max((m & ~o).sum() / max(m.sum(), 1) for m, o in zip(masks[k], others)))
        weakest = int(np.argmin(shares))
        if shares[weakest] >= min_exclusive:
            break
        candidates.pop(weakest)
    return candidates


def choose_component(hull, near=None, candidates=None):
    """The component to track: the one whose centroid is nearest ``near`` (x, y[, z]), else the largest."""
    candidates = list(range(hull.n_components)) if candidates is None else list(candidates)
    if not candidates:
        raise InputError("the visual hull holds no person-sized component: check the silhouettes "
                         "(contact sheet) and the calibration", source="visual hull")
    if near is None:
        return candidates[0]
    near = np.asarray(near, dtype=float)
    centroids = np.array([hull.component(k).mean(0)[:len(near)] for k in candidates])
    return candidates[int(np.argmin(np.linalg.norm(centroids - near, axis=1)))]


def projected_mask(points, camera, voxel, dilate_px=2):
    """Where ``points`` (voxel centres) cover ``camera``'s image: each voxel drawn as a disc of its
    projected size, then dilated by ``dilate_px`` (H×W bool)."""
    mask = np.zeros((camera.height, camera.width), np.uint8)
    if not len(points):
        return mask.astype(bool)
    pixels, depth = camera.project_with_depth(points)
    front = depth > 0.05
    radius = np.clip(np.ceil(camera.K[0, 0] * voxel * 0.75 / depth[front]), 1, 12).astype(int)
    for (x, y), r in zip(np.round(pixels[front]).astype(int), radius):
        cv2.circle(mask, (int(x), int(y)), int(r), 1, -1)
    if dilate_px:
        mask = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilate_px + 1,) * 2))
    return mask.astype(bool)


def keep_component(silhouettes, rig, hull, k, dilate_px=3):
    """Silhouettes (C×H×W) with only the pixels that component ``k`` of ``hull`` explains: the other
    people and objects are masked out of every view before the likelihood sees them."""
    chosen = hull.component(k)
    kept = np.array(silhouettes, dtype=bool)
    for mask, camera in zip(kept, rig):
        mask[:camera.height, :camera.width] &= projected_mask(chosen, camera, hull.voxel, dilate_px)
    return kept


def floor_height(hull, k=None, lowest=5):
    """The floor under component ``k`` (all components when None): the ``lowest``-th lowest voxel's
    bottom (the feet are a few voxels of a person's thousands; one stray voxel does not count)."""
    points = hull.points if k is None else hull.component(k)
    if not len(points):
        raise InputError("an empty visual hull has no floor", source="visual hull")
    rank = min(lowest, len(points)) - 1
    return float(np.partition(points[:, 2], rank)[rank]) - hull.voxel / 2


def follow_person(silhouettes, rig, near, voxel=0.04, progress=None):
    """Silhouettes T×C×H×W with, in every frame, only the person nearest where they were the frame
    before (starting ``near``, x y): the others and the objects are masked out of every view.
    Returns ``(silhouettes, centres T×2)``; a frame whose hull holds no person keeps its views."""
    kept = np.array(silhouettes, dtype=bool)
    centres = np.zeros((len(kept), 2))
    centre = np.asarray(near, dtype=float)[:2]
    for t, views in enumerate(kept):
        hull, found = people_hull(views, rig, voxel)
        if found:
            k = choose_component(hull, near=centre, candidates=found)
            kept[t] = keep_component(views, rig, hull, k)
            centre = hull.component(k)[:, :2].mean(axis=0)
        centres[t] = centre
        if progress is not None and ((t + 1) % 25 == 0 or t + 1 == len(kept)):
            progress(t + 1, len(kept))
    return kept, centres
