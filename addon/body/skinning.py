"""One numpy description of a skinned body mesh and linear-blend skinning for P particles.

The default generated body and a user's mesh rigged in Blender both export to
:class:`BodyMesh`.  Rest vertices are in the body model's rest frame (pelvis at the origin,
T-pose); bone transforms from :meth:`Skeleton.forward_kinematics` map them to posed positions.
"""

from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .fileio import atomic_path


@dataclass
class BodyMesh:
    """Rest vertices (V×3), triangles (F×3), dense skinning weights (V×B, rows sum to 1).

    ``bone_names`` name the B columns (the skeleton's bones, in order); ``rest_bone_heads``
    and ``rest_bone_tails`` (B×3) are the rest bone frames the weights were made for;
    ``vertex_parts`` (V,) labels vertices by body part (``part_names``) for colouring and
    part detectors.
    """

    rest_vertices: np.ndarray
    triangles: np.ndarray
    weights: np.ndarray
    bone_names: list
    rest_bone_heads: np.ndarray
    rest_bone_tails: np.ndarray
    vertex_parts: np.ndarray = None
    part_names: list = field(default_factory=list)

    def __post_init__(self):
        self.rest_vertices = np.asarray(self.rest_vertices, dtype=float)
        self.triangles = np.asarray(self.triangles, dtype=np.int32)
        self.weights = np.asarray(self.weights, dtype=float)
        V = len(self.rest_vertices)
        if self.rest_vertices.ndim != 2 or self.rest_vertices.shape[1] != 3:
            raise InputError(f"rest vertices must be V×3, got {self.rest_vertices.shape}", source="body mesh")
        if self.triangles.ndim != 2 or self.triangles.shape[1] != 3 or (
                self.triangles.size and (self.triangles.min() < 0 or self.triangles.max() >= V)):
            raise InputError("triangles must be F×3 indices into the vertices", source="body mesh")
        if self.weights.shape != (V, len(self.bone_names)):
            raise InputError(f"weights must be V×B = {(V, len(self.bone_names))}, got {self.weights.shape}",
                             source="body mesh")
        sums = self.weights.sum(axis=1)
        if np.any(sums <= 0):
            raise InputError(f"{int(np.sum(sums <= 0))} vertices have no bone weight", source="body mesh")
        self.weights = self.weights / sums[:, None]
        if self.vertex_parts is None:
            self.vertex_parts = np.zeros(V, dtype=np.int32)
            self.part_names = self.part_names or ["body"]

    @property
    def n_vertices(self):
        return len(self.rest_vertices)

    def bind_to(self, skeleton):
        """Weight columns reordered to the skeleton's bone order (errors name unknown bones)."""
        missing = [b for b in self.bone_names if b not in skeleton.bone_names]
        if missing:
            raise InputError(f"mesh weights name bones the skeleton lacks: {', '.join(missing)}", source="body mesh")
        columns = np.zeros((self.n_vertices, len(skeleton.bone_names)))
        for i, name in enumerate(self.bone_names):
            columns[:, skeleton.bone_names.index(name)] = self.weights[:, i]
        return columns

    def save(self, path):
        """Write an ``.npz`` (numbers only, no pickles) through a temporary file."""
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, rest_vertices=self.rest_vertices, triangles=self.triangles,
                                    weights=self.weights, bone_names=np.array(self.bone_names),
                                    rest_bone_heads=self.rest_bone_heads, rest_bone_tails=self.rest_bone_tails,
                                    vertex_parts=self.vertex_parts, part_names=np.array(self.part_names))

    @classmethod
    def load(cls, path):
        try:
            with np.load(path, allow_pickle=False) as data:
                return cls(data["rest_vertices"], data["triangles"], data["weights"],
                           [str(b) for b in data["bone_names"]], data["rest_bone_heads"],
                           data["rest_bone_tails"], data["vertex_parts"], [str(p) for p in data["part_names"]])
        except FileNotFoundError:
            raise InputError("file not found", source=path) from None
        except KeyError as exc:
            raise InputError(f"missing array {exc.args[0]!r}", source=path) from None


def rest_fit(mesh, skeleton, bone_lengths=None, cross=None):
    """Affine maps (B×4×4, or P×B×4×4 for per-pose lengths or cross factors) that carry the mesh's
    rest geometry onto the skeleton's rest pose at ``bone_lengths``, so that skinning with
    transforms from :meth:`Skeleton.forward_kinematics` at those lengths keeps every part on its bone.

    About its rest head, each bone's geometry is stretched along the bone by the ratio of its
    lengths and across it by the ratio of the whole skeletons (as the default body scales its
    radii with the subject's size), then moved to the bone's new head.  Lengths the mesh was
    made for give the identity.  ``cross`` (B×2 or P×B×2, the skeleton's bone order) further
    scales each bone's cross-section radially about its axis: along its lateral axis (the rest
    x made perpendicular to the bone; y for bones along x) and the third axis (the subject's
    widths, :mod:`addon.tracking.shape`); skinning blends the bones' maps, so a vertex moves by
    its weighted factors.
    """
    order = [skeleton.bone_names.index(name) for name in mesh.bone_names if name in skeleton.bone_names]
    kept = [i for i, name in enumerate(mesh.bone_names) if name in skeleton.bone_names]
    rest = skeleton.rest_positions(bone_lengths)
    heads_new = rest[..., skeleton.bone_joints, :]
    tails_new = rest[..., [skeleton.children[j][0] for j in skeleton.bone_joints], :]
    B = len(skeleton.bone_joints)
    heads, tails = np.zeros((B, 3)), np.zeros((B, 3))
    heads[order], tails[order] = mesh.rest_bone_heads[kept], mesh.rest_bone_tails[kept]
    known = np.zeros(B, dtype=bool)
    known[order] = True
    old = np.linalg.norm(tails - heads, axis=-1)
    new = np.linalg.norm(tails_new - heads_new, axis=-1)
    axis = (tails - heads) / np.maximum(old, 1e-9)[:, None]
    along = np.where(known & (old > 1e-6), new / np.maximum(old, 1e-9), 1.0)  # …×B
    # the body's size ratio, over the bones the mesh has
    size = new[..., known].sum(-1, keepdims=True) / old[known].sum() if known.any() else 1.0
    across = np.broadcast_to(size, along.shape)
    S = across[..., None, None] * np.eye(3) + (along - across)[..., None, None] * (axis[:, :, None] * axis[:, None, :])
    if cross is not None:
        S = S + _cross_section(axis, across, np.asarray(cross, dtype=float))
    A = np.zeros(S.shape[:-2] + (4, 4))
    A[..., :3, :3] = S
    A[..., :3, 3] = np.where(known[:, None], heads_new - np.einsum("...ij,...j->...i", S, heads), 0.0)
    A[..., ~known, :3, :3] = np.eye(3)
    A[..., 3, 3] = 1.0
    return A


def lateral_axes(axes):
    """Unit vectors (N×3) across each unit axis (N×3): the rest frame's x made perpendicular to it
    (the body's left–right for the torso), y for axes along x (the arms)."""
    axes = np.asarray(axes, dtype=float)
    reference = np.where(np.abs(axes[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    lateral = reference - axes * np.sum(reference * axes, axis=1, keepdims=True)
    return lateral / np.maximum(np.linalg.norm(lateral, axis=1, keepdims=True), 1e-12)


def _cross_section(axis, across, cross):
    """The change (…×B×3×3) of the rest-fit maps that scales each bone's cross-section by ``cross``
    (…×B×2: along the lateral axis, along the third) on top of ``across`` (:func:`rest_fit`)."""
    lateral = lateral_axes(axis)
    third = np.cross(axis, lateral)
    outer_lateral = lateral[:, :, None] * lateral[:, None, :]
    outer_third = third[:, :, None] * third[:, None, :]
    return across[..., None, None] * ((cross[..., 0] - 1.0)[..., None, None] * outer_lateral
                                      + (cross[..., 1] - 1.0)[..., None, None] * outer_third)


def skin(mesh, skeleton, bone_transforms, chunk=256, dtype=float):
    """Linear-blend skinning of the mesh for P poses: (P×B×4×4) transforms → (P×V×3) vertices.

    Each vertex moves by the weighted sum of its bones' transforms, v' = Σ_b w_vb T_b v
    = Σ_{b,j} (w_vb v_j) T_b[:, j] with v homogeneous: one matrix product (V×4B)·(4B×3P), done
    in chunks of particles.  ``dtype=np.float32`` (what a renderer takes) is quicker.
    """
    weights = mesh.bind_to(skeleton).astype(dtype)
    T = np.asarray(bone_transforms, dtype=dtype)
    if T.ndim == 3:
        T = T[None]
    B = weights.shape[1]
    if T.shape[1:] != (B, 4, 4):
        raise InputError(f"bone transforms must be P×{B}×4×4, got {T.shape}", source="skinning")
    V = mesh.n_vertices
    homogeneous = np.concatenate([mesh.rest_vertices, np.ones((V, 1))], axis=1).astype(dtype)
    blend = (weights[:, :, None] * homogeneous[:, None, :]).reshape(V, 4 * B)  # (w_vb v_j) over (b, j)
    out = np.empty((T.shape[0], V, 3), dtype=dtype)
    for start in range(0, T.shape[0], chunk):
        part = T[start:start + chunk, :, :3, :]  # p×B×3×4
        p = part.shape[0]
        columns = part.transpose(1, 3, 0, 2).reshape(4 * B, 3 * p)  # (b, j) × (pose, coordinate)
        out[start:start + p] = (blend @ columns).reshape(V, p, 3).transpose(1, 0, 2)
    return out
