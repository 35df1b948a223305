"""Geodesic extrema of a depth image: head and hand candidates from range data (thesis App. B.2, B.3).

The masked depth pixels become a graph (8-neighbours, edges only between pixels whose 3D points
are closer than ``max_edge``, weighted by that distance); geodesic distances from a source near
the body's lowered centre of mass are computed with Dijkstra (``scipy.sparse.csgraph``).

Extrema: the thesis filters the geodesic map with a component tree [ALMPC11].  We take the
accumulative geodesic extrema instead (Plagemann et al. 2010): the farthest point is an
extremum, then geodesic distances are recomputed from the source *and* every extremum found so
far (a zero-length edge joins them) and the next farthest point is taken, until ``count``
extrema or none farther than ``min_distance``.  That distance is each extremum's prominence:
small bumps of the surface never qualify, and the ``count`` most prominent tips of a standing
body are head, hands (and feet when visible).  A candidate's position is the centroid of the
surface points within ``tip_radius`` of its tip, moved back along the viewing ray by
``surface_offset`` (visible surface → part centre).

For the online initialisation (B.3) every extremum keeps its geodesic path from the source:
:func:`fork_labels` names head, left and right hand by the directions of the paths near the
source (the *fork* pattern, cosines within [0.5, 0.9]); :func:`shoulder_breadth` and
:func:`arm_length` are the anthropometric measurements.
"""

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from ..body.errors import InputError

NEIGHBOURS = ((0, 1), (1, 0), (1, 1), (1, -1))  # each undirected 8-neighbour pair once


@dataclass
class Extrema:
    """Geodesic extrema of one depth frame.

    ``candidates`` (M×3, world metres) are the part-centre estimates, ``tips`` (M×3) the extreme
    surface points, ``prominence`` (M,) their geodesic distance to the source and the earlier
    extrema, ``reach`` (M,) their geodesic distance to the source alone, ``paths`` (M lists of
    node indices, source first); ``nodes`` (N×3) and ``pixels`` (N×2, u, v) are the graph's
    points, ``source`` a node index, ``distance`` (N,) the geodesic distance from the source.
    """

    candidates: np.ndarray
    tips: np.ndarray
    prominence: np.ndarray
    reach: np.ndarray
    paths: list
    nodes: np.ndarray
    pixels: np.ndarray
    source: int
    distance: np.ndarray

    def __len__(self):
        return len(self.candidates)


def pixel_points(depth, camera):
    """World points (H×W×3) of a depth image (camera-frame z in metres; NaN where missing)."""
    H, W = depth.shape
    if (W, H) != (camera.width, camera.height):
        raise InputError(f"depth image is {W}×{H}, the camera {camera.name!r} is {camera.width}×{camera.height}",
                         source="depth")
    v, u = np.mgrid[0:H, 0:W]
    z = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan)
    return camera.unproject(np.stack([u, v], axis=-1).astype(float), z)


def point_graph(points, mask, max_edge):
    """Sparse symmetric graph (N×N) over the ``mask`` pixels of ``points`` (H×W×3) with 8-neighbour
    edges no longer than ``max_edge`` metres; returns (graph, node index image H×W, −1 outside)."""
    H, W = mask.shape
    index = np.full((H, W), -1, dtype=np.int64)
    index[mask] = np.arange(int(mask.sum()))
    rows, cols, weights = [], [], []
    for dy, dx in NEIGHBOURS:
        y0, y1 = 0, H - dy
        x0, x1 = max(0, -dx), W - max(0, dx)
        a = index[y0:y1, x0:x1]
        b = index[y0 + dy:y1 + dy, x0 + dx:x1 + dx]
        both = (a >= 0) & (b >= 0)
        length = np.linalg.norm(points[y0:y1, x0:x1][both] - points[y0 + dy:y1 + dy, x0 + dx:x1 + dx][both], axis=-1)
        near = length <= max_edge
        rows.append(a[both][near])
        cols.append(b[both][near])
        weights.append(np.maximum(length[near], 1e-6))  # a zero weight would be read as no edge
    n = int(mask.sum())
    rows, cols, weights = np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
    graph = coo_matrix((np.concatenate([weights, weights]), (np.concatenate([rows, cols]),
                                                             np.concatenate([cols, rows]))), shape=(n, n)).tocsr()
    return graph, index


def geodesic_extrema(depth, camera, mask, count=5, max_edge=0.05, source=None, source_drop=0.1, upper_extent=0.8,
                     min_distance=0.25, tip_radius=0.07, surface_offset=0.02, up=(0.0, 0.0, 1.0)):
    """The ``count`` most prominent geodesic extrema of the masked depth (see the module docstring).

    The source is the body point nearest to ``source`` (3D, e.g. the tracked torso) or, without
    one, to the centre of mass of the points within ``upper_extent`` metres below the highest
    one (the upper body, when the legs are in view too), lowered by ``source_drop`` along ``up``
    (B.2: a lower source separates the paths to head and hands).  Only the connected component
    holding most points is searched.  Returns an :class:`Extrema` (possibly empty).
    """
    points = pixel_points(depth, camera)
    mask = np.asarray(mask, dtype=bool) & np.isfinite(points[..., 0])
    empty = Extrema(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0), [], np.zeros((0, 3)),
                    np.zeros((0, 2)), -1, np.zeros(0))
    if mask.sum() < 10:
        return empty
    graph, index = point_graph(points, mask, max_edge)
    _, labels = connected_components(graph, directed=False)
    biggest = np.bincount(labels).argmax()
    keep = labels == biggest
    nodes = points[mask][keep]
    pixels = np.argwhere(mask)[keep][:, ::-1].astype(float)
    graph = graph[keep][:, keep]
    up = np.asarray(up, dtype=float)
    if source is None:
        height = nodes @ up
        source = nodes[height >= height.max() - upper_extent].mean(axis=0) - source_drop * up
    source = int(np.argmin(np.linalg.norm(nodes - np.asarray(source, dtype=float), axis=1)))
    distance, predecessors = dijkstra(graph, directed=False, indices=source, return_predecessors=True)
    nearest = distance.copy()
    tips, prominence = [], []
    for _ in range(count):
        tip = int(np.argmax(np.where(np.isfinite(nearest), nearest, -1.0)))
        if not nearest[tip] >= min_distance:
            break
        tips.append(tip)
        prominence.append(float(nearest[tip]))
        nearest = np.minimum(nearest, dijkstra(graph, directed=False, indices=tip, limit=float(nearest.max())))
    if not tips:
        return Extrema(*[a[:0] for a in (empty.candidates, empty.tips, empty.prominence, empty.reach)], [],
                       nodes, pixels, source, distance)
    candidates = []
    for tip in tips:
        near = (np.linalg.norm(nodes - nodes[tip], axis=1) <= tip_radius) & \
            (distance >= distance[tip] - 2 * tip_radius)
        centroid = nodes[near].mean(axis=0)
        ray = centroid - camera.center
        candidates.append(centroid + surface_offset * ray / np.linalg.norm(ray))
    paths = [_path(predecessors, source, tip) for tip in tips]
    return Extrema(np.array(candidates), nodes[tips], np.array(prominence), distance[tips], paths, nodes, pixels,
                   source, distance)


def _path(predecessors, source, node):
    path = [node]
    while path[-1] != source and predecessors[path[-1]] >= 0:
        path.append(int(predecessors[path[-1]]))
    return np.array(path[::-1])


def assign(candidates, effectors, gates):
    """Candidates to end-effectors by eq. 3.21: repeatedly the closest pair within its effector's gate.

    ``candidates`` M×3, ``effectors`` N×3 (predicted positions), ``gates`` N (metres, Υ).  Returns
    (N,) candidate indices, −1 where an effector got none.  Iterative minimum-distance assignment is
    the thesis' own solution of eq. 3.21 (it maximises the assignments under the gates and takes
    the smallest distances first).
    """
    effectors = np.asarray(effectors, dtype=float).reshape(-1, 3)
    out = np.full(len(effectors), -1)
    if len(candidates) == 0:
        return out
    D = np.linalg.norm(effectors[:, None] - np.asarray(candidates)[None], axis=-1)
    D[D > np.asarray(gates, dtype=float)[:, None]] = np.inf
    while np.isfinite(D).any():
        n, m = np.unravel_index(np.argmin(D), D.shape)
        out[n] = m
        D[n, :] = np.inf
        D[:, m] = np.inf
    return out


def path_direction(extrema, k, radius):
    """Unit image direction (east, north) of path ``k`` where it leaves ``radius`` metres of the source."""
    path = extrema.paths[k]
    along = extrema.distance[path]
    i = min(int(np.searchsorted(along, radius)), len(path) - 1)
    step = extrema.pixels[path[i]] - extrema.pixels[extrema.source]
    step = np.array([step[0], -step[1]])  # image rows grow downwards
    norm = np.linalg.norm(step)
    return step / norm if norm > 0 else step


def fork_labels(extrema, radius=0.2, cosines=(0.5, 0.9), min_up=0.5):
    """Head, left-hand and right-hand candidate indices by the fork pattern (B.3), or None.

    Of the three most prominent extrema whose paths leave the source northwards (feet, when in
    view, go south), the head's path is the most northern one (its direction's north component
    at least ``min_up``); the subject faces the sensor, so the left
    hand's path runs north-east and the right hand's north-west in a non-mirrored image.  The
    fork is accepted when the cosine between the head path and each hand path lies in
    ``cosines`` (thesis: [0.5, 0.9]).
    """
    directions = {k: path_direction(extrema, k, radius) for k in range(len(extrema))}
    top = [k for k in np.argsort(-extrema.prominence) if directions[k][1] > 0][:3]
    if len(top) < 3:
        return None
    head = max(top, key=lambda k: directions[k][1])
    if directions[head][1] < min_up:
        return None
    a, b = [k for k in top if k != head]
    left, right = (a, b) if directions[a][0] > directions[b][0] else (b, a)
    lo, hi = cosines
    for hand in (left, right):
        c = float(directions[head] @ directions[hand])
        if not lo <= c <= hi:
            return None
    if not (directions[left][0] > 0 > directions[right][0]):
        return None
    return {"head": int(head), "lhand": int(left), "rhand": int(right)}


def shoulder_breadth(points, mask, up=(0.0, 0.0, 1.0), rows_around=2, min_rise=0.02):
    """Shoulder breadth (metres) from the row widths of a frontal depth silhouette (B.3, Fig. B.4), or None.

    Per image row, the width between the leftmost and rightmost body points (3D, metres); from
    the head top down, the first prominent local maximum of the width's derivative (a rise of at
    least ``min_rise`` metres per row) marks the shoulders; the widths of the rows just below it
    (``rows_around``) give the breadth.  ``points`` H×W×3 world points, ``mask`` the body pixels.
    """
    H, W = mask.shape
    rows = np.flatnonzero(mask.any(axis=1))
    if len(rows) < 10:
        return None
    width = np.full(H, np.nan)
    for r in rows:
        cols = np.flatnonzero(mask[r])
        width[r] = np.linalg.norm(points[r, cols[-1]] - points[r, cols[0]])
    top = rows[0]
    profile = np.nan_to_num(width[top:rows[-1] + 1])
    rise = np.diff(profile)
    for i in range(1, len(rise) - 1):
        if rise[i] >= min_rise and rise[i] >= rise[i - 1] and rise[i] >= rise[i + 1]:
            below = profile[i + 1:i + 2 + rows_around]
            return float(np.median(below)) if len(below) else None
    return None


def arm_length(extrema, k, window=(0.25, 0.5), smooth=3):
    """Arm length (metres) along the geodesic path ``k`` to a hand (B.3, Fig. B.5), or None.

    The path's image projection is smoothed and its curvature (second derivative) taken; the
    point of highest curvature between ``window`` fractions of the path length (from the source)
    is where the path leaves the torso below the shoulder, and the path length from there to the
    tip is the arm length.
    """
    path = extrema.paths[k]
    if len(path) < 4 * smooth:
        return None
    along = extrema.distance[path]
    pixels = extrema.pixels[path]
    kernel = np.ones(smooth) / smooth
    smoothed = np.stack([np.convolve(np.pad(pixels[:, i], smooth, mode="edge"), kernel, mode="same")[smooth:-smooth]
                         for i in range(2)], axis=1)
    curvature = np.linalg.norm(np.gradient(np.gradient(smoothed, axis=0), axis=0), axis=1)
    total = along[-1]
    inside = np.flatnonzero((along >= window[0] * total) & (along <= window[1] * total))
    if len(inside) == 0:
        return None
    corner = inside[np.argmax(curvature[inside])]
    return float(total - along[corner])
