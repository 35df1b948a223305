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
surface points within ``tip_radius`` (geodesic) of its tip — the last 12 cm of a hand, whose
centroid lies near the hand's centre — moved back along the viewing ray by ``surface_offset``
(the visible surface of a limb of radius r lies on average π/4·r in front of its axis).

For the online initialisation (B.3) every extremum keeps its geodesic path from the source:
:func:`fork_labels` names head, left and right hand by the directions of the paths near the
source (the *fork* pattern, cosines within [0.5, 0.9]); :func:`shoulder_breadth` is the
anthropometric measurement of the shoulders.
"""

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from ..body.errors import InputError

# each undirected pair of pixels at most 2 apart (a 5×5 neighbourhood) once: a rim of missing
# readings one pixel wide along a contour does not cut the surface behind it
NEIGHBOURS = ((0, 1), (1, 0), (1, 1), (1, -1), (0, 2), (2, 0), (1, 2), (2, 1), (2, 2), (1, -2), (2, -1), (2, -2))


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
    """Sparse symmetric graph (N×N) over the ``mask`` pixels of ``points`` (H×W×3): edges between
    pixels up to 2 apart whose 3D distance is at most ``max_edge`` metres per pixel of separation
    (a smooth surface), weighted by that distance; returns (graph, node index image H×W, −1 outside)."""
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
        near = length <= max_edge * np.hypot(dy, dx)
        rows.append(a[both][near])
        cols.append(b[both][near])
        weights.append(np.maximum(length[near], 1e-6))  # a zero weight would be read as no edge
    n = int(mask.sum())
    rows, cols, weights = np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
    graph = coo_matrix((np.concatenate([weights, weights]), (np.concatenate([rows, cols]),
                                                             np.concatenate([cols, rows]))), shape=(n, n)).tocsr()
    return graph, index


def geodesic_extrema(depth, camera, mask, count=5, max_edge=0.05, source=None, source_drop=0.1, upper_extent=0.8,
                     min_distance=0.25, tip_radius=0.12, surface_offset=0.03, min_component=15, max_gap=0.08,
                     up=(0.0, 0.0, 1.0)):
    """The ``count`` most prominent geodesic extrema of the masked depth (see the module docstring).

    The source is the body point nearest to ``source`` (3D, e.g. the tracked torso) or, without
    one, to the centre of mass of the points within ``upper_extent`` metres below the highest
    one (the upper body, when the legs are in view too), lowered by ``source_drop`` along ``up``
    (B.2: a lower source separates the paths to head and hands).  Isolated missing readings are
    filled first (:func:`fill_holes`), edges span up to 2 pixels (:func:`point_graph`), and pieces
    the graph still splits off are joined through their closest points when these are within
    ``max_gap`` (:func:`bridge_components`): a gap of missing readings, not a depth step like a
    fist in front of the chest.  Returns an :class:`Extrema` (possibly empty).
    """
    depth, mask = fill_holes(depth, mask)
    points = pixel_points(depth, camera)
    mask = mask & np.isfinite(points[..., 0])
    empty = Extrema(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0), [], np.zeros((0, 3)),
                    np.zeros((0, 2)), -1, np.zeros(0))
    if mask.sum() < 10:
        return empty
    graph, _ = point_graph(points, mask, max_edge)
    nodes = points[mask]
    pixels = np.argwhere(mask)[:, ::-1].astype(float)
    up = np.asarray(up, dtype=float)
    if source is None:
        height = nodes @ up
        source = nodes[height >= height.max() - upper_extent].mean(axis=0) - source_drop * up
    source = int(np.argmin(np.linalg.norm(nodes - np.asarray(source, dtype=float), axis=1)))
    graph, keep = bridge_components(graph, nodes, source, min_component, max_gap)
    nodes, pixels, graph = nodes[keep], pixels[keep], graph[keep][:, keep]
    source = int(np.cumsum(keep)[source] - 1)
    distance, predecessors = dijkstra(graph, directed=False, indices=source, return_predecessors=True)
    nearest = distance.copy()
    tips, prominence, candidates = [], [], []
    for _ in range(count):
        tip = int(np.argmax(np.where(np.isfinite(nearest), nearest, -1.0)))
        if not nearest[tip] >= min_distance:
            break
        from_tip = dijkstra(graph, directed=False, indices=tip, limit=float(nearest.max()))
        centroid = nodes[from_tip <= tip_radius].mean(axis=0)
        ray = centroid - camera.center
        tips.append(tip)
        prominence.append(float(nearest[tip]))
        candidates.append(centroid + surface_offset * ray / np.linalg.norm(ray))
        nearest = np.minimum(nearest, from_tip)
    if not tips:
        return Extrema(*[a[:0] for a in (empty.candidates, empty.tips, empty.prominence, empty.reach)], [],
                       nodes, pixels, source, distance)
    paths = [_path(predecessors, source, tip) for tip in tips]
    return Extrema(np.array(candidates), nodes[tips], np.array(prominence), distance[tips], paths, nodes, pixels,
                   source, distance)


def fill_holes(depth, mask, min_neighbours=5):
    """Depth and mask with isolated missing readings filled: a pixel outside ``mask`` with at least
    ``min_neighbours`` of its 8 neighbours inside takes their median depth (sensor drop-outs, not
    the rims of missing readings along occluding contours, which have body on one side only)."""
    mask = np.asarray(mask, dtype=bool)
    depth = np.where(mask, depth, np.nan).astype(np.float64)
    padded = np.pad(depth, 1, constant_values=np.nan)
    H, W = depth.shape
    neighbours = np.stack([padded[1 + dy:1 + dy + H, 1 + dx:1 + dx + W] for dy in (-1, 0, 1) for dx in (-1, 0, 1)
                           if dy or dx])
    count = np.isfinite(neighbours).sum(axis=0)
    holes = ~mask & (count >= min_neighbours)
    if not holes.any():
        return depth, mask
    filled = depth.copy()
    filled[holes] = np.nanmedian(neighbours[:, holes], axis=0)
    return filled, mask | holes


def bridge_components(graph, nodes, source, min_component=15, max_gap=0.08):
    """The graph with its pieces joined to the source's: ``(graph, kept nodes mask)``.

    Pieces of at least ``min_component`` nodes are joined, nearest first, by one edge between
    their closest points and the already joined part (when closer than ``max_gap`` metres): a
    geodesic that jumps the gap.  Other pieces are dropped.
    """
    from scipy.spatial import cKDTree

    _, labels = connected_components(graph, directed=False)
    joined = labels == labels[source]
    sizes = np.bincount(labels)
    pending = [c for c in np.flatnonzero(sizes >= min_component) if c != labels[source]]
    rows, cols, weights = [], [], []
    while pending:
        tree = cKDTree(nodes[joined])
        inside = np.flatnonzero(joined)
        best = None
        for c in pending:
            members = np.flatnonzero(labels == c)
            gap, nearest = tree.query(nodes[members])
            k = int(np.argmin(gap))
            if best is None or gap[k] < best[0]:
                best = (gap[k], c, members[k], inside[nearest[k]])
        gap, c, a, b = best
        if gap > max_gap:
            break
        rows.append(a)
        cols.append(b)
        weights.append(max(gap, 1e-6))
        joined |= labels == c
        pending.remove(c)
    if rows:
        n = graph.shape[0]
        graph = graph + coo_matrix((weights + weights, (rows + cols, cols + rows)), shape=(n, n)).tocsr()
    return graph, joined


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


def shoulder_breadth(depth, camera, mask, head=0.3, neck=0.2, under=(0.03, 0.08)):
    """Shoulder breadth (metres) from the row widths of a frontal depth silhouette (B.3, Fig. B.4), or None.

    Per image row (isolated missing readings filled), the 3D distance between the leftmost and
    rightmost body points.  From the head top down: the head's widest row within ``head``
    metres, then the neck (the narrowest row below it within ``neck`` metres), then the
    shoulders: the largest rise of the width within ``neck`` metres below the neck — the
    prominent maximum of the width's derivative.  The breadth is the median width of the rows
    ``under`` (metres) below that rise: the outer edges of the hanging arms.
    """
    depth, mask = fill_holes(depth, mask)
    points = pixel_points(depth, camera)
    rows = np.flatnonzero(mask.any(axis=1))
    if len(rows) < 10:
        return None
    width = np.zeros(mask.shape[0])
    height = np.full(mask.shape[0], np.nan)
    for r in rows:
        cols = np.flatnonzero(mask[r])
        width[r] = np.linalg.norm(points[r, cols[-1]] - points[r, cols[0]])
        height[r] = np.nanmedian(points[r, cols, 2])
    top = np.nanmax(height)
    below = rows[rows >= rows[0]]

    def within(metres, after):
        return [r for r in below if r > after and top - height[r] <= metres + (top - height[after])]

    head_rows = [r for r in below if top - height[r] <= head]
    if not head_rows:
        return None
    widest = max(head_rows, key=lambda r: width[r])
    neck_rows = within(neck, widest)
    if not neck_rows:
        return None
    narrowest = min(neck_rows, key=lambda r: width[r])
    shoulder_rows = within(neck, narrowest)
    if len(shoulder_rows) < 2:
        return None
    rise = np.diff(width[[narrowest] + shoulder_rows])
    corner = shoulder_rows[int(np.argmax(rise))]
    drop = height[corner] - height
    chosen = width[(drop >= under[0]) & (drop <= under[1]) & (width > 0)]
    return float(np.median(chosen)) if len(chosen) else None
