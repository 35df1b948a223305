"""Rig any humanoid mesh: understand it, fit the Articula skeleton to it, weight it, check it.

Pure numpy/scipy (no bpy).  The steps, each a plain function on plain data:

1. :func:`understand_mesh` — the body part (MakeHuman ``helper-*``/``joint-*`` groups and
   detached geometry left out, with a report), the length unit and the up axis from the extent
   (and what the file says), the facing from the feet, giving a :class:`MeshFrame` that maps the
   file's coordinates to the model's world frame (metres, Z up, facing −Y, left +X; thesis §3.3).
2. :func:`fit_joints` — joint centres from the geometry: the crotch (the lowest surface on the
   mid-sagittal plane), the legs as the parts below it that reach the floor (horizontal
   cross-section centres), the arms as geodesic rings from the finger tips up to the armpit,
   where the ring spreads onto the torso; elbow, wrist and hand split the arm by anthropometric
   ratios (Drillis & Contini), the torso column gives pelvis, spine, neck and head top.
3. :func:`fit_rig` — the skeleton with the mesh's lengths and girdle shape
   (:meth:`Skeleton.with_offsets`, T-pose, world-aligned DOFs kept) and the mesh's own pose
   θ_bind (least squares on FK, eq. A.5), so the bind pose is the mesh's; per-vertex weights by
   geodesic Voronoi regions of the bones smoothed over the mesh graph (the fallback when
   Blender's heat weights fail); the T-pose :class:`BodyMesh` by inverting each vertex's blended
   bind transform, so skinning at θ_bind gives the input back.
4. :func:`check_rig` — every vertex weighted, no attached part coming loose and no vertex moving
   far more than its neighbours (tearing, candy-wrap) under test poses; the worst vertices.
"""

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from .errors import InputError
from .skeleton import default_skeleton
from .skinning import BodyMesh, skin

HELPER_PREFIXES = ("helper-", "joint-")
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "dm": 0.1, "inch": 0.0254}
HEIGHT_RANGE = (0.9, 2.6)  # metres: what a standing human measures
# shoulder→elbow, elbow→wrist, wrist→finger tip as fractions of the stature (Drillis & Contini)
ARM_RATIOS = np.array([0.186, 0.146, 0.108])
ARMPIT_SPREAD = 2.0  # a ring this much wider than the arm's has reached the torso
SHOULDER_HALF_WIDTH = 0.1  # the shoulder joints' distance from the midline / stature (biacromial 0.26)
BIND_RIDGE = 0.005  # metres of joint error worth one radian of bind-pose rotation
TEAR_RATIO = 3.0  # a rigid motion moves a vertex at most 2 edge lengths relative to its neighbours


@dataclass
class MeshFrame:
    """How the file's coordinates map to the model's world frame: p = scale · R · (v − centre) + shift."""

    unit: str
    scale: float
    up_axis: str
    front_axis: str
    rotation: np.ndarray
    centre: np.ndarray
    shift: np.ndarray
    notes: list = field(default_factory=list)

    def to_world(self, vertices):
        return self.scale * (np.asarray(vertices, float) - self.centre) @ self.rotation.T + self.shift

    def to_file(self, points):
        return (np.asarray(points, float) - self.shift) / self.scale @ self.rotation + self.centre


@dataclass
class MeshUnderstanding:
    """The mesh in world coordinates, which vertices are the body, and what was left out."""

    vertices: np.ndarray          # V×3, world frame (all vertices)
    triangles: np.ndarray         # F×3 (all faces, triangulated)
    body: np.ndarray              # V bool: the vertices the skeleton is fitted to
    frame: MeshFrame
    left_out: list                # [{"what": ..., "vertices": n, "why": ...}]
    components: np.ndarray        # V: raw connected component of each vertex
    edges: np.ndarray             # E×2 mesh edges plus links between touching parts
    surface: np.ndarray           # V bool: body vertices not buried inside another part


@dataclass
class RigFit:
    """The fitted rig: skeleton (T-pose, the mesh's anthropometry), bone lengths, the mesh's
    own pose θ_bind, its joints (J×3, world), weights, and the T-pose :class:`BodyMesh`."""

    skeleton: object
    bone_lengths: np.ndarray
    bind_pose: np.ndarray
    joints: np.ndarray
    measured_joints: np.ndarray
    weights: np.ndarray
    body_mesh: BodyMesh
    rest_pose: dict
    understanding: MeshUnderstanding

    def report(self):
        """A JSON-ready summary of what was found."""
        f = self.understanding.frame
        names = self.skeleton.joint_names
        return {"unit": f.unit, "up_axis": f.up_axis, "front_axis": f.front_axis, "notes": list(f.notes),
                "height_m": round(float(np.ptp(self.understanding.vertices[self.understanding.body, 2])), 4),
                "rest_pose": self.rest_pose, "left_out": self.understanding.left_out,
                "joints_m": {n: [round(float(c), 4) for c in p] for n, p in zip(names, self.joints)},
                "bone_lengths_m": {n: round(float(v), 4) for n, v in zip(names, self.bone_lengths)},
                "fit_residual_mm": {n: round(float(1000 * d), 1) for n, d in
                                    zip(names, np.linalg.norm(self.joints - self.measured_joints, axis=1))}}


# ---------------------------------------------------------------------------------- reading
def read_obj(path):
    """Vertices (V×3), triangles (F×3, polygons fanned) and each triangle's group (``g``/``o``)."""
    vertices, triangles, groups, group = [], [], [], ""
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            for number, line in enumerate(fh, 1):
                head, _, rest = line.strip().partition(" ")
                try:
                    if head == "v":
                        vertices.append([float(x) for x in rest.split()[:3]])
                    elif head in ("g", "o"):
                        group = rest.strip()
                    elif head == "f":
                        idx = [int(t.split("/")[0]) for t in rest.split()]
                        idx = [i - 1 if i > 0 else len(vertices) + i for i in idx]
                        for k in range(1, len(idx) - 1):
                            triangles.append((idx[0], idx[k], idx[k + 1]))
                            groups.append(group)
                except ValueError:
                    raise InputError(f"line {number}: cannot read {head!r} record", source=str(path)) from None
    except FileNotFoundError:
        raise InputError("file not found", source=str(path)) from None
    vertices, triangles = np.array(vertices, float).reshape(-1, 3), np.array(triangles, np.int64).reshape(-1, 3)
    if len(vertices) == 0:
        raise InputError("no vertices", source=str(path))
    if triangles.size and (triangles.min() < 0 or triangles.max() >= len(vertices)):
        raise InputError("a face refers to a vertex that does not exist", source=str(path))
    return vertices, triangles, groups


# ---------------------------------------------------------------------------------- graph helpers
def _mesh_edges(triangles):
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    e.sort(axis=1)
    return np.unique(e, axis=0)


def _welded_edges(vertices, triangles, split=False):
    """Mesh edges over vertices welded by position (glTF and OBJ exports split vertices at seams
    and hard edges), on each weld's first vertex, plus an edge from every duplicate to it
    (``split``: the two lists apart)."""
    span = max(float(np.ptp(vertices, axis=0).max()), 1e-12)
    key = np.round((vertices - vertices.min(axis=0)) / (1e-6 * span)).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    edges = first[_mesh_edges(inverse[triangles])] if len(triangles) else np.zeros((0, 2), np.int64)
    edges = edges[edges[:, 0] != edges[:, 1]]
    dup = np.flatnonzero(first[inverse] != np.arange(len(vertices)))
    if split:
        return edges.astype(np.int64), np.c_[dup, first[inverse[dup]]].astype(np.int64)
    return np.concatenate([edges, np.c_[dup, first[inverse[dup]]]]).astype(np.int64)


def _adjacency(n, edges, lengths=None):
    w = np.ones(len(edges)) if lengths is None else np.maximum(lengths, 1e-9)
    A = coo_matrix((np.concatenate([w, w]), (np.concatenate([edges[:, 0], edges[:, 1]]),
                                             np.concatenate([edges[:, 1], edges[:, 0]]))), shape=(n, n))
    return A.tocsr()


def _components(n, edges):
    return connected_components(_adjacency(n, edges), directed=False)[1]


def _touching_links(vertices, components, radius):
    """Edges between vertices of different raw components closer than ``radius`` (overlapping parts)."""
    pairs = cKDTree(vertices).query_pairs(radius, output_type="ndarray")
    return pairs[components[pairs[:, 0]] != components[pairs[:, 1]]] if len(pairs) else pairs.reshape(0, 2)


# ---------------------------------------------------------------------------------- 1. understand
def understand_mesh(vertices, triangles, face_groups=None, vertex_groups=None, up_hint=None, unit_hint=None,
                    source="mesh"):
    """Find the body, its unit, up axis and facing (see the module docstring).

    ``face_groups`` names each triangle's group (OBJ ``g``), ``vertex_groups`` maps group names
    to vertex indices (Blender); groups named ``helper-*``/``joint-*`` are left out.  ``up_hint``
    ('x', 'y', 'z', '-y', …) and ``unit_hint`` are what the file says; the geometry decides and a
    note records any disagreement.
    """
    vertices = np.asarray(vertices, float)
    triangles = np.asarray(triangles, np.int64).reshape(-1, 3)
    if len(triangles) == 0:
        raise InputError("the mesh has no faces: a body needs a closed surface to rig", source=source)
    if not np.all(np.isfinite(vertices)):
        raise InputError("the mesh has NaN or infinite vertex coordinates", source=source)
    V = len(vertices)
    left_out = []
    helper_face = np.zeros(len(triangles), bool)
    if face_groups is not None:
        names = np.asarray(face_groups, dtype=object)
        helper_face = np.array([str(g).startswith(HELPER_PREFIXES) for g in names], bool)
        for g in sorted({str(g) for g in names[helper_face]}):
            n = len(np.unique(triangles[names == g]))
            left_out.append({"what": f"group {g}", "vertices": int(n), "why": "helper geometry"})
    if vertex_groups:
        helper_v = np.zeros(V, bool)
        for g, idx in vertex_groups.items():
            if g.startswith(HELPER_PREFIXES) and len(idx):
                helper_v[np.asarray(idx, int)] = True
                left_out.append({"what": f"vertex group {g}", "vertices": len(idx), "why": "helper geometry"})
        helper_face |= helper_v[triangles].all(axis=1)
    kept = triangles[~helper_face]
    used = np.zeros(V, bool)
    used[kept.ravel()] = True
    if not used.any():
        raise InputError("every face belongs to helper geometry; no body left to rig", source=source)
    edges = _welded_edges(vertices, kept)
    components = _components(V, edges)
    lengths = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
    link_radius = 1.5 * float(np.median(lengths[lengths > 0]))
    links = _touching_links(vertices[used], components[used], link_radius)
    links = np.flatnonzero(used)[links]
    joined = _components(V, np.concatenate([edges, links]))
    sizes = np.bincount(joined[used], minlength=joined.max() + 1)
    main = int(np.argmax(sizes))
    body = used & (joined == main)
    for c in np.unique(joined[used & ~body]):
        left_out.append({"what": f"detached part {len(left_out)}", "vertices": int(sizes[c]),
                         "why": "not touching the body"})
    if len(np.unique(components[body])) > 1:  # overlapping parts: fit to the outer surface only
        inner = body & (inside_mesh(vertices, vertices, kept[body[kept].all(axis=1)]) > 1.0)
    else:
        inner = np.zeros(V, bool)
    frame = _mesh_frame(vertices[body], up_hint, unit_hint, source)
    world = frame.to_world(vertices)
    return MeshUnderstanding(world, triangles, body, frame, left_out, components,
                             np.concatenate([edges, links]), body & ~inner)


def _axis_name(axis, sign):
    return ("-" if sign < 0 else "") + "xyz"[axis]


def _mesh_frame(points, up_hint, unit_hint, source):
    ext = np.ptp(points, axis=0)
    centre = (points.min(0) + points.max(0)) / 2
    notes = []
    order = np.argsort(ext)
    depth_axis = int(order[0])
    # up vs left-right: a body is mirror-symmetric left-right, not top-bottom
    candidates = [int(a) for a in order[1:]]

    def asymmetry(a):
        c = (points[:, a] - centre[a]) / max(ext[a], 1e-12)
        h1 = np.histogram(c, bins=20, range=(-0.5, 0.5))[0]
        return np.abs(h1 - h1[::-1]).sum() / len(c)

    up_axis = max(candidates, key=asymmetry)
    side_axis = next(a for a in candidates if a != up_axis)
    # which way is up: the feet are the lowest 5 %, two separate blobs far apart in side_axis
    u = (points[:, up_axis] - centre[up_axis]) / ext[up_axis]
    spread = {s: np.std(points[s * u > 0.42, side_axis]) for s in (1, -1)}
    up_sign = 1 if spread[-1] > spread[1] else -1  # the feet end is the wider one (two feet, one head)
    if up_hint:
        hinted = (-1 if up_hint.startswith("-") else 1, "xyz".index(up_hint[-1].lower()))
        if hinted != (up_sign, up_axis):
            notes.append(f"the file says {up_hint} is up; the geometry says {_axis_name(up_axis, up_sign)}")
    height_raw = float(ext[up_axis])
    unit = None
    if unit_hint in UNITS and HEIGHT_RANGE[0] <= height_raw * UNITS[unit_hint] <= HEIGHT_RANGE[1]:
        unit = unit_hint
    else:
        for name, s in UNITS.items():
            if HEIGHT_RANGE[0] <= height_raw * s <= HEIGHT_RANGE[1]:
                unit = name
                break
        if unit is None:
            raise InputError(f"the mesh is {height_raw:g} units tall, which is no human height in m, cm, mm, dm "
                             "or inches", source=source)
        if unit_hint and unit_hint != unit:
            notes.append(f"the file says {unit_hint}; a human height needs {unit}")
    up = np.zeros(3)
    up[up_axis] = up_sign
    # facing: the feet reach forward of the shins
    low = up_sign * u < -0.45
    shins = (up_sign * u > -0.4) & (up_sign * u < -0.25)
    if not low.any() or not shins.any():
        raise InputError("the mesh does not look like a standing humanoid (no feet and legs found)", source=source)
    forward = np.sign(points[low, depth_axis].mean() - points[shins, depth_axis].mean()) or 1.0
    front = np.zeros(3)
    front[depth_axis] = forward
    left = np.cross(up, front)
    R = np.stack([left, -front, up])  # rows: world x (left), y (back), z (up)
    scale = UNITS[unit]
    rotated = scale * (points - centre) @ R.T
    shift = np.array([0.0, 0.0, -rotated[:, 2].min()])
    return MeshFrame(unit, scale, _axis_name(up_axis, up_sign), _axis_name(depth_axis, forward), R, centre,
                     shift, notes)


# ---------------------------------------------------------------------------------- 2. joints
def _slab_centre(points, z, half):
    sel = np.abs(points[:, 2] - z) < half
    return points[sel].mean(0) if sel.sum() >= 3 else None


def _line_fit(points):
    c = points.mean(0)
    d = np.linalg.svd(points - c)[2][0]
    return c, d * np.sign(d[2] or 1.0)


def _point_on_line_at_z(c, d, z):
    return c + d * (z - c[2]) / (d[2] if abs(d[2]) > 1e-6 else 1e-6)


def fit_joints(u, source="mesh"):
    """Joint centres (J×3, world) of the default skeleton's joints, measured on the body."""
    sk = default_skeleton()
    P = u.vertices
    body = u.surface
    B = P[body]
    H = float(B[:, 2].max())
    J = np.zeros((sk.n_joints, 3))
    idx = sk.joint_index
    # crotch: the lowest body surface near the mid-sagittal plane, above the knees
    mid = body & (np.abs(P[:, 0]) < 0.006 * H) & (P[:, 2] > 0.3 * H) & (P[:, 2] < 0.7 * H)
    if not mid.any():
        raise InputError("the mesh does not look like a humanoid: no crotch between the legs", source=source)
    zc = float(P[mid, 2].min())
    # legs: the parts below the crotch that reach the floor, one each side of the mid-sagittal plane
    below = body & (P[:, 2] < zc - 0.01 * H)
    keep = below[u.edges].all(axis=1) & (np.sign(P[u.edges[:, 0], 0]) == np.sign(P[u.edges[:, 1], 0]))
    labels = _components(len(P), u.edges[keep])
    legs = {}
    for lab in np.unique(labels[below]):
        m = below & (labels == lab)
        if P[m, 2].min() < 0.03 * H and m.sum() > 10:
            side = "l" if P[m, 0].mean() > 0 else "r"
            if side in legs:
                legs[side] |= m
            else:
                legs[side] = m
    if set(legs) != {"l", "r"}:
        raise InputError("the mesh does not look like a humanoid: two legs reaching the floor were not found",
                         source=source)
    z_hip = zc + 0.05 * H
    z_ankle = 0.045 * H
    half = 0.01 * H
    for s, m in legs.items():
        L = P[m]
        zs = np.linspace(0.09 * H, zc - 0.03 * H, 12)
        centres = np.array([c for c in (_slab_centre(L, z, half) for z in zs) if c is not None])
        c_up, d_up = _line_fit(centres[-5:])
        J[idx[f"{s}hip"]] = _point_on_line_at_z(c_up, d_up, z_hip)
        above = _slab_centre(L, z_ankle + 0.025 * H, half)  # just above the foot
        J[idx[f"{s}ankle"]] = [above[0], above[1], z_ankle]
        z_knee = 0.5 * (z_hip + z_ankle)
        J[idx[f"{s}knee"]] = _slab_centre(L, z_knee, half)
        foot = L[L[:, 2] < 0.06 * H]
        tip = foot[np.argmin(foot[:, 1])]
        front = foot[foot[:, 1] < tip[1] + 0.04 * H]
        J[idx[f"{s}toe"]] = [front[:, 0].mean(), tip[1] + 0.02 * H, front[:, 2].mean()]
    # arms: geodesic rings from each finger tip
    graph = _adjacency(len(P), u.edges, np.linalg.norm(P[u.edges[:, 0]] - P[u.edges[:, 1]], axis=1))
    torso_half = 0.1 * H
    for s, sign in (("l", 1.0), ("r", -1.0)):
        side = body & (sign * P[:, 0] > 0)
        tip = int(np.flatnonzero(side)[np.argmax(sign * P[side, 0])])
        if sign * P[tip, 0] < 1.5 * torso_half:
            raise InputError("the mesh does not look like a humanoid in a T- or A-pose: no arm reaches out "
                             "from the torso", source=source)
        J[[idx[f"{s}shoulder"], idx[f"{s}elbow"], idx[f"{s}wrist"], idx[f"{s}hand"]]] = \
            _fit_arm(P, body, graph, tip, H, source)
    # torso column
    column = body & (np.abs(P[:, 0]) < 0.09 * H)
    C = P[column]
    hips = 0.5 * (J[idx["lhip"]] + J[idx["rhip"]])
    z_pelvis = hips[2] + 0.035 * H
    J[idx["pelvis"]] = [0.0, _slab_centre(C, z_pelvis, half)[1], z_pelvis]
    z_spine = z_pelvis + 0.055 * H
    J[idx["spine"]] = [0.0, _slab_centre(C, z_spine, half)[1], z_spine]
    z_sh = 0.5 * (J[idx["lshoulder"], 2] + J[idx["rshoulder"], 2])
    zs = np.linspace(z_sh, 0.93 * H, 20)
    widths = [np.ptp(C[np.abs(C[:, 2] - z) < half, 0]) if (np.abs(C[:, 2] - z) < half).sum() > 3 else np.inf
              for z in zs]
    z_narrow = zs[int(np.argmin(widths))]
    z_neck = z_sh + 0.35 * (z_narrow - z_sh)
    J[idx["neck"]] = [0.0, _slab_centre(C, z_neck, half)[1], z_neck]
    top = B[B[:, 2] > H - 0.03 * H]
    J[idx["head_top"]] = [0.0, top[:, 1].mean(), 0.985 * H]
    return J


def _fit_arm(P, body, graph, tip, H, source):
    """Shoulder, elbow, wrist and hand centres from geodesic rings around the arm (see module doc)."""
    dist = dijkstra(graph, indices=tip, limit=0.6 * H)
    edge = float(np.median(graph.data))
    step = max(0.01 * H, 1.2 * edge)
    centres, radii, levels = [], [], []
    for k in range(int(0.6 * H / step)):
        ring = body & (dist >= k * step) & (dist < (k + 1) * step)
        if ring.sum() < 3:
            continue
        c = P[ring].mean(0)
        centres.append(c)
        radii.append(float(np.median(np.linalg.norm(P[ring] - c, axis=1))))
        levels.append(k * step)
    radii, levels = np.array(radii), np.array(levels)
    start = int(np.searchsorted(levels, 0.15 * H))
    if len(radii) <= start + 3:
        raise InputError("the mesh does not look like a humanoid: an arm could not be traced", source=source)
    armpit = None
    for k in range(start + 3, len(radii)):
        if radii[k] > ARMPIT_SPREAD * np.median(radii[start:k]):
            armpit = k
            break
    if armpit is None:
        raise InputError("the mesh does not look like a humanoid: no shoulder where the arm meets the torso",
                         source=source)
    centres = np.array(centres[:armpit])
    c, d = _line_fit(centres[max(start, int(0.6 * armpit)):])
    if abs(d[0]) < 0.3:
        raise InputError("the mesh does not look like a humanoid in a T- or A-pose: an upper arm hangs down",
                         source=source)
    side = np.sign(centres[0, 0])
    shoulder = c + d * (side * SHOULDER_HALF_WIDTH * H - c[0]) / d[0]
    beyond = (centres - shoulder) @ (centres[0] - shoulder) > 0
    polyline = np.concatenate([[P[tip]], centres[1:][beyond[1:]], [shoulder]])[::-1]  # shoulder → tip
    seg = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    fr = np.cumsum(ARM_RATIOS) / ARM_RATIOS.sum()
    elbow, wrist, hand = [np.array([np.interp(f * s[-1], s, polyline[:, i]) for i in range(3)]) for f in
                          (fr[0], fr[1], fr[1] + 0.6 * (1 - fr[1]))]
    arm = body & (dist < levels[armpit])
    return np.array([shoulder, elbow, _wrist_on_forearm(P[arm], elbow, wrist, H, edge), hand])


def _section(points, centre, axis, half, reach):
    """The points in the slab ``half`` thick either side of ``centre`` across ``axis``, within ``reach``."""
    return points[(np.abs((points - centre) @ axis) < half) & (np.linalg.norm(points - centre, axis=1) < reach)]


def _rms_radius(section, axis):
    across = section - section.mean(0)
    across -= np.outer(across @ axis, axis)
    return float(np.sqrt((across ** 2).sum(1).mean()))


def _wrist_on_forearm(arm, elbow, wrist, H, edge):
    """The wrist on the forearm's own axis, where the forearm ends and the hand begins to widen.

    The arm ratios put the wrist where the geodesic rings from the finger tip cross the hand, whose
    centres leave the forearm's line (on the MakeHuman hand by 20° and 3 cm, past the thumb's
    base).  The axis is fitted to the centres of cross-sections across the middle of the forearm,
    re-cut across the new axis until it settles; from the ratio's wrist back towards the elbow
    (at most 30 % of the forearm) the wrist is the first section no wider (RMS radius) than 1.1 ×
    the forearm's median, on the axis."""
    length = float(np.linalg.norm(wrist - elbow))
    axis = (wrist - elbow) / length
    half, reach = max(0.005 * H, 0.6 * edge), 0.06 * H
    for _ in range(4):
        sections = [sec for f in np.linspace(0.3, 0.8, 6)
                    if len(sec := _section(arm, elbow + f * length * axis, axis, half, reach)) >= 3]
        if len(sections) < 3:
            return wrist
        centres = np.array([sec.mean(0) for sec in sections])
        centre = centres.mean(0)
        d = np.linalg.svd(centres - centre)[2][0]
        axis = d * np.sign(d @ axis)
    forearm = np.median([_rms_radius(sec, axis) for sec in sections])
    start = (wrist - centre) @ axis
    for t in np.arange(0.0, -0.3 * length, -0.5 * half):
        c = centre + axis * (start + t)
        sec = _section(arm, c, axis, half, reach)
        if len(sec) >= 3 and _rms_radius(sec, axis) <= 1.1 * forearm:
            return c
    return centre + axis * start


# ---------------------------------------------------------------------------------- 3. rig
def subject_skeleton(joints):
    """The default skeleton with the mesh's lengths and girdle shape, T-pose (limbs along the
    default directions; pelvis→hips, spine→shoulders and the spine column from the mesh, made
    left-right symmetric), and its bone lengths."""
    sk = default_skeleton()
    idx = sk.joint_index
    lengths = np.zeros(sk.n_joints)
    lengths[1:] = np.linalg.norm(joints[1:] - joints[sk.parents[1:]], axis=1)
    offsets = sk.rest_directions * lengths[:, None]
    for a, parent in (("lhip", "pelvis"), ("lshoulder", "spine")):
        b = sk.joint_names[sk.joint_mirror[idx[a]]]
        o = 0.5 * ((joints[idx[a]] - joints[idx[parent]]) + (joints[idx[b]] - joints[idx[parent]]) * [-1, 1, 1])
        offsets[idx[a]], offsets[idx[b]] = o, o * [-1, 1, 1]
    offsets[idx["spine"]] = (joints[idx["spine"]] - joints[idx["pelvis"]]) * [0, 1, 1]  # the pelvis has no DOF
    for a in ("neck", "head_top"):
        offsets[idx[a]] = [0.0, 0.0, np.linalg.norm(joints[idx[a]] - joints[sk.parents[idx[a]]])]
    subject = sk.with_offsets(offsets)
    return subject, subject.default_lengths.copy()


def fit_bind_pose(skeleton, joints):
    """The pose θ_bind whose FK joints (eq. A.5) best match the measured joints (least squares;
    end sites weigh 0.3, a small ridge keeps DOFs that barely move a joint near zero; the root turns only about Z; the limits are not applied, the mesh's own shape may pass them)."""
    D = skeleton.n_dofs
    free = np.r_[0, 1, 2, 5, 6:D]
    x0 = np.zeros(D)
    x0[:3] = joints[0]

    leaf = np.array([0.3 if not c else 1.0 for c in skeleton.children])[:, None]  # end sites: see fit_rig

    def batch(x):
        poses = np.tile(x0, (len(x), 1))
        poses[:, free] = x
        fit = (leaf * (skeleton.joint_positions(poses) - joints)).reshape(len(x), -1)
        return np.c_[fit, BIND_RIDGE * (x - x0[free])]  # the smallest rotations that fit

    def jacobian(x, h=1e-6):  # forward differences, every column in one vectorised FK call
        return ((batch(x + h * np.eye(len(x))) - batch(x[None])) / h).T

    sol = least_squares(lambda x: batch(x[None])[0], x0[free], jac=jacobian, max_nfev=2000)
    pose = x0.copy()
    pose[free] = sol.x
    return pose


def _end_sites_on(skeleton, bind, measured):
    """End sites (hand, toe, head top) have no DOF: give their T-pose offsets the direction that
    puts them on the measured joints at the bind pose, o = R_parentᵀ (p_leaf − p_parent)."""
    fk = skeleton.forward_kinematics(bind)
    offsets = np.array([s.offset for s in skeleton.specs])
    for j, children in enumerate(skeleton.children):
        if not children:
            p = skeleton.parents[j]
            R = fk.bone_transforms[0, skeleton.bone_of_joint[p], :3, :3]
            offsets[j] = R.T @ (measured[j] - fk.joint_positions[0, p])
    subject = skeleton.with_offsets(offsets)
    return subject, subject.default_lengths.copy()


def _bone_segments(skeleton, joints):
    heads = joints[skeleton.bone_joints]
    tails = joints[[skeleton.children[j][0] for j in skeleton.bone_joints]]
    return heads, tails


def _segment_distance(points, heads, tails):
    """Distances (V×B) from points to bone segments and the axial parameter t (V×B)."""
    d = tails - heads
    t = np.clip(np.einsum("vbk,bk->vb", points[:, None] - heads[None], d) / np.maximum((d * d).sum(1), 1e-12),
                0.0, 1.0)
    closest = heads[None] + t[..., None] * d[None]
    return np.linalg.norm(points[:, None] - closest, axis=-1), t


def fallback_weights(u, skeleton, joints, smooth=0.025):
    """Weights (V×B) by geodesic Voronoi regions of the bones, smoothed over the mesh graph.

    Seeds are the vertices nearest a bone's middle; every other vertex takes the bone whose
    seeds are nearest along the surface (so a hand beside a thigh stays on the arm); the
    one-hot labels are then diffused over the graph for a blend zone of about ``smooth`` × stature
    at each joint.  Vertices outside the body follow the bone nearest their part's centre.
    """
    P = u.vertices
    heads, tails = _bone_segments(skeleton, joints)
    dist, t = _segment_distance(P, heads, tails)
    nearest = np.argmin(dist, axis=1)
    t_near = t[np.arange(len(P)), nearest]
    seeds = np.flatnonzero(u.body & (t_near > 0.15) & (t_near < 0.85))
    lengths = np.linalg.norm(P[u.edges[:, 0]] - P[u.edges[:, 1]], axis=1)
    graph = _adjacency(len(P), u.edges, lengths)
    _, _, src = dijkstra(graph, indices=seeds, min_only=True, return_predecessors=True)
    label = np.where(src >= 0, nearest[np.maximum(src, 0)], nearest)
    B = len(skeleton.bone_joints)
    W = np.zeros((len(P), B))
    W[np.arange(len(P)), label] = 1.0
    H = float(np.ptp(P[u.body, 2]))
    steps = int(np.clip((smooth * H / np.median(lengths[lengths > 0])) ** 2, 1, 400))
    A = _adjacency(len(P), u.edges)
    deg = np.asarray(A.sum(axis=1)).ravel()
    has = deg > 0
    for _ in range(steps):
        W[has] = 0.5 * W[has] + 0.5 * (A @ W)[has] / deg[has, None]
    loose = ~u.body
    if loose.any():
        for c in np.unique(u.components[loose]):
            m = loose & (u.components == c)
            W[m] = 0.0
            W[m, np.argmin(_segment_distance(P[m].mean(0)[None], heads, tails)[0][0])] = 1.0
    W[W < 1e-3] = 0.0
    _, seams = _welded_edges(P, u.triangles, split=True)
    W[seams[:, 0]] = W[seams[:, 1]]  # split vertices move as one
    return W / W.sum(axis=1, keepdims=True)


def heat_input(u):
    """The body alone, welded, for Blender's heat weights: points (N×3, world metres), triangles
    (M×3, degenerate ones dropped) and each vertex's point (V, −1 off the body).

    Heat weights solve one Laplace system over the whole mesh; helper geometry makes it fail
    (MakeHuman's ``joint-*`` cubes: "failed to find solution", every vertex unweighted) or leaves
    it unweighted (the ``helper-*`` proxies, a detached part: no bone in sight); split vertices
    would open seams.  In the model's frame the mesh is in metres whatever the file's unit."""
    body = np.flatnonzero(u.body)
    P = u.vertices[body]
    span = max(float(np.ptp(P, axis=0).max()), 1e-12)
    key = np.round((P - P.min(axis=0)) / (1e-6 * span)).astype(np.int64)
    _, first, weld = np.unique(key, axis=0, return_index=True, return_inverse=True)
    local = -np.ones(len(u.vertices), np.int64)
    local[body] = weld.ravel()
    tris = u.triangles[u.body[u.triangles].all(axis=1)]
    tris = local[tris]
    tris = tris[(tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 2] != tris[:, 0])]
    return P[first], tris, local


def with_body_weights(u, fallback, body_weights, members):
    """Weights (V×B): ``body_weights`` (N×B, on :func:`heat_input`'s points) on the body, the
    fallback's on what is not body (helpers, detached parts), normalised (a vertex left without
    weight keeps a zero row, for the caller to count)."""
    W = np.asarray(fallback, float).copy()
    on = members >= 0
    W[on] = np.asarray(body_weights, float)[members[on]]
    W[W < 1e-3] = 0.0
    total = W.sum(axis=1, keepdims=True)
    return W / np.where(total > 0, total, 1.0)


def unpose(vertices, weights, bone_transforms):
    """T-pose vertices from posed ones: v_T = (Σ_b w_vb T_b)⁻¹ v (inverse linear-blend skinning)."""
    M = np.einsum("vb,bij->vij", weights, bone_transforms)
    homo = np.c_[vertices, np.ones(len(vertices))]
    return np.linalg.solve(M, homo[..., None])[:, :3, 0]


def _rest_pose_names(skeleton, joints):
    idx = skeleton.joint_index
    out = {}
    for s in "lr":
        arm = joints[idx[f"{s}elbow"]] - joints[idx[f"{s}shoulder"]]
        down = float(np.degrees(np.arctan2(-arm[2], np.hypot(arm[0], arm[1]))))
        out[f"{s}arm"] = {"below_horizontal_deg": round(down, 1),
                          "pose": "T" if down < 15 else ("A" if 30 <= down <= 60 else "between")}
        leg = joints[idx[f"{s}ankle"]] - joints[idx[f"{s}hip"]]
        spread = float(np.degrees(np.arctan2(abs(leg[0]), -leg[2])))
        out[f"{s}leg"] = {"from_vertical_deg": round(spread, 1), "pose": "straight" if spread < 6 else "apart"}
    return out


def fit_rig(u, weights=None, source="mesh"):
    """Fit the skeleton, its bind pose and (unless given, e.g. Blender's heat weights) the fallback
    weights to an understood mesh; returns a :class:`RigFit`."""
    measured = fit_joints(u, source)
    skeleton, lengths = subject_skeleton(measured)
    bind = fit_bind_pose(skeleton, measured)
    skeleton, lengths = _end_sites_on(skeleton, bind, measured)
    fk = skeleton.forward_kinematics(bind, lengths)
    joints = fk.joint_positions[0]
    W = fallback_weights(u, skeleton, joints) if weights is None else np.asarray(weights, float)
    rest = unpose(u.vertices, W, fk.bone_transforms[0])
    keep = u.body
    remap = -np.ones(len(rest), np.int64)
    remap[keep] = np.arange(keep.sum())
    tris = u.triangles[keep[u.triangles].all(axis=1)]
    heads, tails = _bone_segments(skeleton, skeleton.rest_positions(lengths))
    mesh = BodyMesh(rest[keep], remap[tris], W[keep], list(skeleton.bone_names), heads, tails)
    return RigFit(skeleton, lengths, bind, joints, measured, W, mesh, _rest_pose_names(skeleton, joints), u)


def rig_mesh_data(vertices, triangles, face_groups=None, vertex_groups=None, up_hint=None, unit_hint=None,
                  weights=None, source="mesh"):
    """Understand and fit in one call (what the operator and the ``rig`` command use)."""
    u = understand_mesh(vertices, triangles, face_groups, vertex_groups, up_hint, unit_hint, source)
    return fit_rig(u, weights, source)


# ---------------------------------------------------------------------------------- 4. check
def cross_section_offsets(fit, joints=("lelbow", "relbow", "lwrist", "rwrist", "lknee", "rknee",
                                         "lankle", "rankle")):
    """Distance (m) from each named fitted joint to the centre of its limb's cross-section: the
    body vertices in a slab 1 % of the stature thick across the limb (the segment ending there) at the joint, on the
    two bones meeting there (their weights > 0.5) within 6 % of the stature, centre = their mean, offset measured across the axis.  Shoulders and hips sit where the limb
    meets the trunk, where no cross-section belongs to the limb alone."""
    sk, J, P, W = fit.skeleton, fit.joints, fit.understanding.vertices, fit.weights
    H = float(np.ptp(P[fit.understanding.body, 2]))
    e = fit.understanding.edges
    edge = float(np.median(np.linalg.norm(P[e[:, 0]] - P[e[:, 1]], axis=1)))
    out = {}
    for name in joints:
        j = sk.joint_index[name]
        parent = sk.parents[j]
        axis = J[j] - J[parent]
        axis /= np.linalg.norm(axis)
        on = fit.understanding.surface & (W[:, [sk.bone_of_joint[parent], sk.bone_of_joint[j]]].sum(1) > 0.5)
        along = (P - J[j]) @ axis
        half = max(0.005 * H, 0.6 * edge)
        ring = on & (np.abs(along) < half) & (np.linalg.norm(P - J[j], axis=1) < 0.06 * H)
        if ring.sum() < 3:  # the limb's end is buried in the next part: every vertex of the slab nearby
            ring = fit.understanding.body & (np.abs(along) < half) & (np.linalg.norm(P - J[j], axis=1) < 0.05 * H)
        off = P[ring].mean(0) - J[j]
        out[name] = float(np.linalg.norm(off - axis * (off @ axis)))
    return out


def inside_mesh(points, vertices, triangles, chunk=64):
    """Generalised winding number of each point (≈1 inside a closed surface, ½ on it, 0 outside)."""
    if len(points) > chunk:
        return np.concatenate([inside_mesh(points[i:i + chunk], vertices, triangles)
                               for i in range(0, len(points), chunk)])
    a = vertices[triangles[:, 0]][None] - points[:, None]
    b = vertices[triangles[:, 1]][None] - points[:, None]
    c = vertices[triangles[:, 2]][None] - points[:, None]
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    det = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
    den = la * lb * lc + np.einsum("pfi,pfi->pf", a, b) * lc + np.einsum("pfi,pfi->pf", b, c) * la \
        + np.einsum("pfi,pfi->pf", c, a) * lb
    return np.arctan2(det, den).sum(axis=1) / (2 * np.pi)


def check_rig(mesh, skeleton, bone_lengths, poses, worst=10):
    """Every vertex weighted; under each test pose no attached part coming loose and no vertex
    moving more than TEAR_RATIO mean edge lengths relative to its neighbours' mean displacement,
    and no seam (vertices split at one position) opening by as much.

    Returns a dict: ``unweighted``, per-pose ``tear_ratio`` (the worst vertex) and ``loose_parts``,
    ``worst_vertices`` [(vertex, pose, ratio)], and ``ok``.
    """
    V = mesh.n_vertices
    edges, seams = _welded_edges(mesh.rest_vertices, mesh.triangles, split=True)
    components = _components(V, np.concatenate([edges, seams]))
    unweighted = int(np.sum(mesh.weights.sum(1) <= 0))
    A = _adjacency(V, edges)
    deg = np.maximum(np.asarray(A.sum(axis=1)).ravel(), 1)
    rest = skin(mesh, skeleton, skeleton.forward_kinematics(np.zeros(skeleton.n_dofs), bone_lengths).bone_transforms)[0]
    el = np.linalg.norm(rest[edges[:, 0]] - rest[edges[:, 1]], axis=1)
    mean_len = np.bincount(edges.T.ravel(), np.r_[el, el], minlength=V) / deg
    mean_len[seams[:, 0]] = mean_len[seams[:, 1]]  # a split vertex: its weld's edges
    mean_len = np.maximum(mean_len, 1e-9)
    labels = np.unique(components)
    gap0 = _part_gaps(rest, components, labels)
    posed = skin(mesh, skeleton, skeleton.forward_kinematics(poses, bone_lengths).bone_transforms)
    ratios, loose, worst_list = [], [], []
    for p, X in enumerate(posed):
        disp = X - rest
        rel = np.linalg.norm(disp - (A @ disp) / deg[:, None], axis=1) / mean_len
        rel[seams[:, 0]] = np.linalg.norm(X[seams[:, 0]] - X[seams[:, 1]], axis=1) / mean_len[seams[:, 0]]  # opens?
        ratios.append(float(rel.max()))
        for v in np.argsort(rel)[-worst:]:
            worst_list.append((int(v), p, float(rel[v])))
        gaps = _part_gaps(X, components, labels)
        H = float(np.ptp(rest[:, 2]))
        loose.append(int(np.sum((gap0 < 0.01 * H) & (gaps > gap0 + 0.01 * H))))
    worst_list = sorted(worst_list, key=lambda w: -w[2])[:worst]
    ok = unweighted == 0 and max(ratios) <= TEAR_RATIO and sum(loose) == 0
    return {"unweighted": unweighted, "tear_ratio": ratios, "loose_parts": loose, "worst_vertices": worst_list,
            "ok": bool(ok)}


def _part_gaps(X, components, labels):
    """For each raw part, the distance from it to the nearest vertex of any other part (0 for one part)."""
    if len(labels) == 1:
        return np.zeros(1)
    out = np.zeros(len(labels))
    for i, c in enumerate(labels):
        m = components == c
        out[i] = cKDTree(X[~m]).query(X[m])[0].min()
    return out


# ---------------------------------------------------------------------------------- pictures
def _draw_views(img, origin, cell, points, weak, joints, parents, label):
    """Front (x) and side (−y, facing right) views of points, with a skeleton, into ``img``."""
    import cv2

    x0, y0 = origin
    low, high = points[:, 2].min(), points[:, 2].max()
    scale = 0.85 * cell / max(high - low, 1e-9)
    for view, (a, sign) in enumerate(((0, 1.0), (1, -1.0))):
        cx = x0 + view * cell + cell // 2
        centre = np.median(points[:, a])

        def px(q, cx=cx, a=a, sign=sign, centre=centre):
            return np.c_[cx + sign * (q[:, a] - centre) * scale, y0 + 0.93 * cell - (q[:, 2] - low) * scale].astype(int)

        for colour, m in (((205, 205, 205), weak), ((140, 140, 140), ~weak)):
            pts = px(points[m])
            ok = (pts[:, 0] >= 0) & (pts[:, 0] < img.shape[1]) & (pts[:, 1] >= 0) & (pts[:, 1] < img.shape[0])
            img[pts[ok, 1], pts[ok, 0]] = colour
        if joints is not None:
            q = px(joints)
            for j in range(1, len(parents)):
                cv2.line(img, tuple(map(int, q[parents[j]])), tuple(map(int, q[j])), (40, 120, 40), 2, cv2.LINE_AA)
            for j in range(len(parents)):
                cv2.circle(img, tuple(map(int, q[j])), 4, (30, 30, 220), -1, cv2.LINE_AA)
    cv2.putText(img, label, (x0 + 8, y0 + 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)


def _write_png(img, path):
    import cv2

    from .fileio import atomic_path

    ok, data = cv2.imencode(".png", img)
    if not ok:
        raise InputError("could not encode the picture", source=str(path))
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data.tobytes())
    return path


def fit_picture(fit, path, size=500):
    """Front and side views of the fit (joints and bones over the mesh's vertices) as a PNG."""
    u = fit.understanding
    img = np.full((size, 2 * size, 3), 255, np.uint8)
    _draw_views(img, (0, 0), size, u.vertices, ~u.body, fit.joints, fit.skeleton.parents, "front | side")
    return _write_png(img, path)


def pose_sheet(mesh, skeleton, bone_lengths, poses, path, cell=240, columns=4):
    """A contact sheet: each test pose skinned, front and side, with its skeleton, as a PNG."""
    fk = skeleton.forward_kinematics(poses, bone_lengths)
    posed = skin(mesh, skeleton, fk.bone_transforms)
    rows = -(-len(posed) // columns)
    img = np.full((rows * cell, columns * 2 * cell, 3), 255, np.uint8)
    weak = np.zeros(mesh.n_vertices, bool)
    for p, X in enumerate(posed):
        r, c = divmod(p, columns)
        _draw_views(img, (c * 2 * cell, r * cell), cell, X, weak, fk.joint_positions[p], skeleton.parents,
                    f"pose {p}")
    return _write_png(img, path)
