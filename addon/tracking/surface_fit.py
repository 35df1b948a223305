"""The subject's surface: the tracker's mesh moved onto the silhouettes' outlines at known poses.

The width factors of :mod:`addon.tracking.shape` (§3.7 extended to widths) scale whole
cross-sections; a body that is not the tracker's differs in more than that — where its neck
narrows, how far its buttocks, chest or feet reach, where its arm's surface lies about the joint
centre.  This is a documented extension beyond the thesis, after the consensus shape of Alldieck
et al. (*Video based reconstruction of 3D people models*, CVPR 2018): every vertex of the rest mesh
gets an offset along its rest normal, one number, so that at the given poses the model's outline
lies on the observed silhouettes' outlines in every view.

Per pose and view, the model's contour vertices (on its rendered outline, their normals across
the view ray) are matched to the nearest observed outline pixel in the direction of their
projected normal (within ``reach`` metres); each match asks the vertex, moved along its skinned
normal, to lie on that pixel's ray (a point-to-line distance, linear in the offset).  The offsets
solve these matches jointly with a Laplacian over the mesh (neighbours move alike, so a vertex
never on an outline follows its neighbours) and a small pull to zero, robustly (matches with large
residuals are down-weighted: a blob or a cut limb in one view cannot drag the surface), and the
whole is repeated with the outlines of the moved mesh.
"""

from dataclasses import replace

import cv2
import numpy as np
from scipy import ndimage, sparse
from scipy.sparse.linalg import spsolve

from ..body.errors import InputError
from ..body.skinning import BodyMesh, rest_fit, skin
from .shape import cross_factors, validate_widths

REACH = 0.10  # m: the farthest an observed outline is matched to a model contour vertex
MAX_OFFSET = 0.12  # m: the largest offset of a vertex along its normal
SMOOTHNESS = 0.5  # weight of the mesh Laplacian against the matches
ITERATIONS = 4
OUTLINE_TOLERANCE = 1.5  # pixels: how near the model's own outline a contour vertex projects
GRAZING = 0.75  # |cos| between a contour vertex's normal and its view ray, at most
ROBUST_SCALE = 0.01  # m: a match asking for a larger step is down-weighted


def baked_mesh(mesh, skeleton, bone_lengths, widths=None):
    """The mesh fitted to ``bone_lengths`` (and width factors, W of :data:`addon.tracking.shape.WIDTH_NAMES`)
    once, as its own rest mesh: rest vertices at the skeleton's rest pose at those lengths, so that
    :func:`rest_fit` at them is the identity."""
    cross = None if widths is None else cross_factors(skeleton.bone_names, validate_widths(widths))
    fit = rest_fit(mesh, skeleton, bone_lengths, cross)
    rest = skin(mesh, skeleton, fit[None])[0]
    positions = skeleton.rest_positions(bone_lengths)
    order = [skeleton.bone_names.index(name) for name in mesh.bone_names]
    joints = np.asarray(skeleton.bone_joints)[order]
    tails = [skeleton.children[j][0] for j in joints]
    return BodyMesh(rest, mesh.triangles, mesh.weights, list(mesh.bone_names), positions[joints], positions[tails],
                    mesh.vertex_parts, list(mesh.part_names))


def vertex_normals(vertices, triangles):
    """Area-weighted unit vertex normals (V×3) of vertices (V×3)."""
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    face = np.cross(b - a, c - a)
    normals = np.zeros_like(vertices, dtype=float)
    for k in range(3):
        np.add.at(normals, triangles[:, k], face)
    return normals / np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-12)


def graph_laplacian(n_vertices, triangles):
    """The uniform graph Laplacian (V×V sparse) of the mesh's edges: I − mean of the neighbours."""
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    edges = np.concatenate([edges, edges[:, ::-1]])
    adjacency = sparse.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])),
                                  shape=(n_vertices, n_vertices)).tocsr()
    adjacency.data[:] = 1.0
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    return sparse.identity(n_vertices) - sparse.diags(1.0 / np.maximum(degree, 1.0)) @ adjacency


def model_mask(camera, vertices, triangles):
    """The mesh's silhouette (H×W bool) in one camera, triangle by triangle (``cv2.fillPoly``'s
    even-odd rule would cut the overlaps of the body's parts out)."""
    pixels, depth = camera.project_with_depth(vertices)
    mask = np.zeros((camera.height, camera.width), np.uint8)
    for triangle in np.round(pixels[triangles[np.all(depth[triangles] > 0, axis=1)]] * 4).astype(np.int32):
        cv2.fillConvexPoly(mask, triangle, 1, lineType=cv2.LINE_8, shift=2)
    return mask.astype(bool)


def outline(mask):
    """The foreground pixels (H×W bool) that touch the background (4-neighbourhood)."""
    return mask & ~ndimage.binary_erosion(mask, border_value=0)


def nearest_outline(observed):
    """Per pixel of an observed silhouette (H×W), the distance to its nearest outline pixel and that
    pixel's row and column (each H×W); None for a view without foreground."""
    edges = outline(observed)
    if not edges.any():
        return None
    distance, (rows, cols) = ndimage.distance_transform_edt(~edges, return_indices=True)
    return distance, rows, cols


def contour_matches(camera, vertices, normals, directions, triangles, nearest, reach=REACH):
    """The point-to-ray terms of one view: for every model contour vertex matched to an observed
    outline pixel (``nearest``: :func:`nearest_outline` of the view), ``(vertex index, a (3,), b (3,))``
    with the ray's residual a·s − b for an offset s along the vertex's skinned normal
    (``directions``, per metre of offset)."""
    none = np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3))
    if nearest is None:
        return none
    pixels, depth = camera.project_with_depth(vertices)
    centre = camera.center
    view = vertices - centre
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    ij = np.round(pixels[:, ::-1]).astype(int)
    inside = (ij[:, 0] >= 0) & (ij[:, 0] < camera.height) & (ij[:, 1] >= 0) & (ij[:, 1] < camera.width) & (depth > 0)
    # on the model's own outline: a vertex inside the silhouette of the other parts is not on it
    near = ndimage.distance_transform_edt(~outline(model_mask(camera, vertices, triangles)))
    on_outline = np.zeros(len(vertices), bool)
    on_outline[inside] = near[ij[inside, 0], ij[inside, 1]] <= OUTLINE_TOLERANCE
    candidates = np.flatnonzero(inside & on_outline & (np.abs(np.sum(normals * view, axis=1)) < GRAZING))
    if len(candidates) == 0:
        return none
    distance, rows, cols = nearest
    i, j = ij[candidates, 0], ij[candidates, 1]
    target = np.stack([cols[i, j], rows[i, j]], axis=1).astype(float)
    pixel_size = depth[candidates] / camera.K[0, 0]  # metres per pixel at the vertex
    shift = target - pixels[candidates]
    # the projected normal: the direction the vertex would move in the image
    ahead, _ = camera.project_with_depth(vertices[candidates] + 0.01 * normals[candidates])
    normal_2d = ahead - pixels[candidates]
    normal_2d /= np.maximum(np.linalg.norm(normal_2d, axis=1, keepdims=True), 1e-9)
    length = np.linalg.norm(shift, axis=1)
    aligned = (length < 1.0) | (np.abs(np.sum(shift * normal_2d, axis=1)) >= 0.7 * length)
    keep = aligned & (distance[i, j] * pixel_size <= reach)
    candidates, target = candidates[keep], target[keep]
    rays = camera.unproject(target, np.ones(len(target))) - centre
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    across = np.eye(3)[None] - rays[:, :, None] * rays[:, None, :]  # projection off the ray
    a = np.einsum("nij,nj->ni", across, directions[candidates])
    b = -np.einsum("nij,nj->ni", across, vertices[candidates] - centre)
    return candidates, a, b


def surface_mesh(mesh, skeleton, bone_lengths, offsets=None, widths=None):
    """The mesh baked at ``bone_lengths`` (and width factors, :func:`baked_mesh`) with every rest vertex
    moved by its offset (V, metres; None: none) along its rest normal."""
    base = baked_mesh(mesh, skeleton, bone_lengths, widths)
    if offsets is None:
        return base
    offsets = np.asarray(offsets, dtype=float)
    if offsets.shape != (base.n_vertices,) or not np.all(np.isfinite(offsets)):
        raise InputError(f"expected {base.n_vertices} finite surface offsets, got shape {offsets.shape}",
                         source="surface fit")
    return _moved(base, vertex_normals(base.rest_vertices, base.triangles), offsets)


def _moved(base, normals, offsets):
    """``base`` with every rest vertex moved by its offset along its normal (rest frame)."""
    return replace(base, rest_vertices=base.rest_vertices + offsets[:, None] * normals)


def fit_surface(mesh, skeleton, bone_lengths, poses, silhouettes, rig, widths=None, reach=REACH,
                smoothness=SMOOTHNESS, iterations=ITERATIONS, max_offset=MAX_OFFSET):
    """Offsets (V, metres) along the rest normals of ``mesh`` baked at ``bone_lengths`` (and width
    factors) that put its outlines onto those of ``silhouettes`` (K×C×H×W, the views of ``rig``) at
    the known ``poses`` (K×D), and the matches found per view in the last pass (C,):
    :func:`surface_mesh` draws the result."""
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    silhouettes = np.asarray(silhouettes).astype(bool)
    if silhouettes.ndim != 4 or len(silhouettes) != len(poses) or silhouettes.shape[1] != len(rig):
        raise InputError(f"expected {len(poses)}×{len(rig)}×H×W silhouettes for {len(poses)} poses, "
                         f"got {silhouettes.shape}", source="surface fit")
    base = baked_mesh(mesh, skeleton, bone_lengths, widths)
    triangles = base.triangles
    rest_normals = vertex_normals(base.rest_vertices, triangles)
    transforms = skeleton.forward_kinematics(poses, bone_lengths).bone_transforms
    linear = transforms.copy()
    linear[..., :3, 3] = 0.0
    # the skinned normal per metre of offset, per pose (the offset moves a vertex linearly)
    directions = skin(replace(base, rest_vertices=rest_normals), skeleton, linear)
    V = base.n_vertices
    laplacian = graph_laplacian(V, triangles)
    regulariser = smoothness * (laplacian.T @ laplacian) + 0.05 * sparse.identity(V)
    nearest = [[nearest_outline(view) for view in frame] for frame in silhouettes]  # fixed: once, not per pass
    offsets = np.zeros(V)
    counts = np.zeros(len(rig), int)
    for _ in range(iterations):
        posed = skin(_moved(base, rest_normals, offsets), skeleton, transforms)
        H, g = np.zeros(V), np.zeros(V)
        counts[:] = 0
        for k in range(len(poses)):
            normals = vertex_normals(posed[k], triangles)
            for c, camera in enumerate(rig):
                index, a, b = contour_matches(camera, posed[k], normals, directions[k], triangles, nearest[k][c],
                                              reach)
                # the step ds of a match solves a·ds ≈ b; steps beyond ROBUST_SCALE count less (Huber weights)
                aa, ab = np.sum(a * a, axis=1), np.sum(a * b, axis=1)
                weight = 1.0 / np.maximum(1.0, np.abs(ab / np.maximum(aa, 1e-12)) / ROBUST_SCALE)
                np.add.at(H, index, weight * aa)
                np.add.at(g, index, weight * ab)
                counts[c] += len(index)
        # the matches at the current offsets plus the step, the regulariser on the whole offsets
        offsets = np.clip(spsolve((sparse.diags(H) + regulariser).tocsc(), H * offsets + g), -max_offset, max_offset)
    return offsets, counts
