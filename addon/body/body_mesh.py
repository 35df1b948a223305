"""The default body mesh, generated from the skeleton: one tapered elliptic capsule per segment.

No external asset: every capsule is swept along its bone in the rest T-pose, with linear-blend
skinning weights that hand over to the parent bone near each joint, so elbows and knees bend
smoothly.  Hands and head carry their own part labels (skin colour in synthetic renders, targets
for part detectors).  Shapes scale with the bone lengths, so any subject size works.
"""

import numpy as np

from .skinning import BodyMesh

PART_NAMES = ["body", "head", "lhand", "rhand"]

# bone, from-joint, to-joint, start/end extension (m), radii (across x, across y) at start and end,
# fraction of the segment over which weights blend into the parent bone, part
_DEFAULT_CAPSULES = [
    ("pelvis", "pelvis", "spine", (0.07, 0.02), (0.155, 0.105), (0.15, 0.10), 0.0, "body"),
    ("spine", "spine", "neck", (-0.02, -0.05), (0.15, 0.10), (0.16, 0.095), 0.35, "body"),
    ("neck", "neck", "head_top", (0.02, -0.16), (0.05, 0.05), (0.05, 0.05), 0.5, "body"),
    ("neck", "neck", "head_top", (-0.05, 0.0), (0.08, 0.095), (0.08, 0.095), 0.0, "head"),
    ("lshoulder", "lshoulder", "lelbow", (0.02, 0.0), (0.05, 0.05), (0.04, 0.04), 0.3, "body"),
    ("lelbow", "lelbow", "lwrist", (0.0, 0.0), (0.04, 0.04), (0.03, 0.03), 0.3, "body"),
    ("lwrist", "lwrist", "lhand", (-0.01, 0.03), (0.022, 0.045), (0.016, 0.042), 0.3, "lhand"),
    ("lhip", "lhip", "lknee", (0.04, 0.0), (0.085, 0.085), (0.055, 0.055), 0.25, "body"),
    ("lknee", "lknee", "lankle", (0.0, 0.0), (0.055, 0.055), (0.04, 0.04), 0.3, "body"),
    ("lankle", "lankle", "ltoe", (0.04, 0.02), (0.04, 0.035), (0.04, 0.02), 0.3, "body"),
]


def _capsules(skeleton):
    """The left-side and middle capsules, plus the right side through the skeleton's mirror map."""
    def mirror(name):
        return skeleton.joint_names[skeleton.joint_mirror[skeleton.joint_index[name]]]

    out = list(_DEFAULT_CAPSULES)
    for c in _DEFAULT_CAPSULES:
        if mirror(c[0]) != c[0]:
            out.append((mirror(c[0]), mirror(c[1]), mirror(c[2]), *c[3:7], "rhand" if c[7] == "lhand" else c[7]))
    return out


def _frame(axis):
    """An orthonormal frame (u, v, axis) with u as close to world X as the axis allows."""
    ref = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = ref - axis * (ref @ axis)
    u /= np.linalg.norm(u)
    return u, np.cross(axis, u)


def capsule(start, end, r_start, r_end, segments=14, cap_rings=4, body_rings=8, match_width=False):
    """A closed tapered elliptic capsule between two points.

    ``match_width`` widens the polygonal rings by π / (n·sin(π/n)) so that their mean projected
    width (perimeter / π) equals the round capsule's diameter: a coarse tessellation then keeps
    the silhouette area instead of shrinking it (8 % at n = 6).
    Returns vertices (N×3) and outward-wound triangles (F×3).
    """
    start, end = np.asarray(start, float), np.asarray(end, float)
    axis = end - start
    length = np.linalg.norm(axis)
    axis = axis / length
    u, v = _frame(axis)
    rings = []  # (cap offset, radius scale, interpolation t along the body, which part)
    for k in range(1, cap_rings + 1):
        a = np.pi / 2 * k / cap_rings
        rings.append((-np.cos(a), np.sin(a), 0.0, "start"))
    for k in range(1, body_rings):
        rings.append((0.0, 1.0, k / body_rings, "body"))
    for k in range(cap_rings, 0, -1):
        a = np.pi / 2 * k / cap_rings
        rings.append((np.cos(a), np.sin(a), 1.0, "end"))
    angles = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    if match_width:
        widen = np.pi / (segments * np.sin(np.pi / segments))
        r_start, r_end = np.asarray(r_start) * widen, np.asarray(r_end) * widen
    verts = [start - axis * min(r_start)]
    for offset, scale, t, where in rings:
        rx = (1 - t) * r_start[0] + t * r_end[0]
        ry = (1 - t) * r_start[1] + t * r_end[1]
        cap = min(r_start) if where == "start" else min(r_end)
        centre_dist = t * length + (offset * cap if where != "body" else 0.0)
        centre = start + axis * centre_dist
        ring = centre + scale * (np.outer(np.cos(angles) * rx, u) + np.outer(np.sin(angles) * ry, v))
        verts.extend(ring)
    verts.append(end + axis * min(r_end))
    verts = np.array(verts)
    n_rings = len(rings)
    tris = []
    for s in range(segments):
        s1 = (s + 1) % segments
        tris.append((0, 1 + s1, 1 + s))
        for r in range(n_rings - 1):
            a, b = 1 + r * segments + s, 1 + r * segments + s1
            c, d = a + segments, b + segments
            tris.append((a, b, d))
            tris.append((a, d, c))
        last = 1 + (n_rings - 1) * segments
        tris.append((last + s, last + s1, len(verts) - 1))
    return verts, np.array(tris)


def default_body_mesh(skeleton, bone_lengths=None, segments=14, cap_rings=4, body_rings=8, match_width=False):
    """Generate the default body for a skeleton with the default joint names.

    ``bone_lengths`` scale the body to a subject; radii scale with the overall size.  About
    3400 vertices at the default tessellation (``segments`` around each capsule, ``cap_rings`` per
    end cap, ``body_rings`` along it); :func:`tracking_body_mesh` is the coarser likelihood model.
    """
    rest = skeleton.rest_positions(bone_lengths)
    lengths = skeleton.default_lengths if bone_lengths is None else np.asarray(bone_lengths, float)
    size = float(np.sum(lengths) / np.sum(skeleton.default_lengths))
    bones = skeleton.bone_names
    index = skeleton.joint_index
    vertices, triangles, weights, parts = [], [], [], []
    offset = 0
    for bone, a, b, (ext0, ext1), r0, r1, blend, part in _capsules(skeleton):
        pa, pb = rest[index[a]], rest[index[b]]
        if np.linalg.norm(pb - pa) < 0.01:  # a collapsed segment (e.g. a spine pivot at the pelvis)
            pb = pa + np.array([0.0, 0.0, 0.1 * size])
        axis = (pb - pa) / np.linalg.norm(pb - pa)
        start, end = pa - axis * ext0 * size, pb + axis * ext1 * size
        v, f = capsule(start, end, np.array(r0) * size, np.array(r1) * size, segments=segments,
                       cap_rings=cap_rings, body_rings=body_rings, match_width=match_width)
        w = np.zeros((len(v), len(bones)))
        own = bones.index(bone)
        parent_joint = skeleton.parents[index[bone]]
        # axial parameter relative to the joint itself (the capsule may start before it)
        along = np.clip(((v - pa) @ axis) / np.linalg.norm(pb - pa), 0.0, 1.0)
        if blend > 0 and parent_joint >= 0:
            share = 0.5 * np.clip(1.0 - along / blend, 0.0, 1.0)
            w[:, bones.index(skeleton.joint_names[parent_joint])] = share
            w[:, own] = 1.0 - share
        else:
            w[:, own] = 1.0
        vertices.append(v)
        triangles.append(f + offset)
        weights.append(w)
        parts.append(np.full(len(v), PART_NAMES.index(part), dtype=np.int32))
        offset += len(v)
    heads = rest[skeleton.bone_joints]
    tails = rest[[skeleton.children[j][0] for j in skeleton.bone_joints]]
    return BodyMesh(np.concatenate(vertices), np.concatenate(triangles), np.concatenate(weights), list(bones),
                    heads, tails, np.concatenate(parts), list(PART_NAMES))


def tracking_body_mesh(skeleton, bone_lengths=None):
    """The default body at the tessellation the tracker's likelihood renders (960 triangles: 6
    segments, 2 cap rings, 2 body rings, rings widened to the round capsule's mean width).

    Through a 4-camera ring at 320×240 its silhouettes match the 6720-triangle default body's to a
    median IoU of 0.96 over random poses within the joint limits (tests/test_render.py; 8
    segments without widening: 1280 triangles, also 0.96), at a seventh of the triangles: on
    llvmpipe the cost of a silhouette grows with the triangles drawn (≈ 0.1 µs each).
    """
    return default_body_mesh(skeleton, bone_lengths, segments=6, cap_rings=2, body_rings=2, match_width=True)
