"""The rigged character as the tracker's body: its fitted mesh, weights and bone lengths made
into the :class:`BodyMesh` the likelihood renders (decimated by vertex clustering where it is
finer than the tracker needs), with the fitted skeleton, saved to and loaded from one ``.npz``.

Tracking then compares silhouettes of the character's own shape (thesis §3.5, the model
projection of eq. 3.12), and bone-length estimation starts from the fitted lengths.
"""

import json

import numpy as np

from . import procedural
from .body_mesh import PART_NAMES
from .errors import InputError
from .fileio import atomic_path, load_npz
from .skeleton import Skeleton, default_skeleton
from .skinning import BodyMesh

TRACKER_TRIANGLES = 2000  # the default tracking body has 960; a silhouette costs ≈ 0.1 µs a triangle


def _parts(mesh):
    """Part labels from the dominant bone: head (neck), hands (wrists), the rest body."""
    dominant = np.array(mesh.bone_names)[mesh.weights.argmax(axis=1)]
    parts = np.zeros(mesh.n_vertices, dtype=np.int32)
    for bone, part in (("neck", "head"), ("lwrist", "lhand"), ("rwrist", "rhand")):
        parts[dominant == bone] = PART_NAMES.index(part)
    return parts


def decimate(mesh, max_triangles=TRACKER_TRIANGLES):
    """Vertex clustering on a grid in the rest pose: each cell's vertices merge into their mean
    (weights averaged), collapsed and repeated triangles drop; the cell is the smallest (by
    bisection) that leaves at most ``max_triangles``."""
    if len(mesh.triangles) <= max_triangles:
        return mesh
    V = mesh.rest_vertices
    low = V.min(axis=0)

    def cluster(cell):
        keys = np.floor((V - low) / cell).astype(np.int64)
        _, label = np.unique(keys, axis=0, return_inverse=True)
        label = label.ravel()
        tris = label[mesh.triangles]
        tris = tris[(tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])]
        tris = np.unique(np.sort(tris, axis=1), axis=0) if len(tris) else tris
        return label, tris

    lo, hi = 1e-4, float(np.ptp(V, axis=0).max())
    for _ in range(30):
        mid = np.sqrt(lo * hi)
        if len(cluster(mid)[1]) > max_triangles:
            lo = mid
        else:
            hi = mid
    label, _ = cluster(hi)
    # keep the winding: remap the original triangles, not the sorted ones
    tris = label[mesh.triangles]
    tris = tris[(tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])]
    _, first = np.unique(np.sort(tris, axis=1), axis=0, return_index=True)
    tris = tris[np.sort(first)]
    n = label.max() + 1
    count = np.bincount(label, minlength=n)[:, None]
    rest = np.stack([np.bincount(label, V[:, k], minlength=n) for k in range(3)], axis=1) / count
    weights = np.stack([np.bincount(label, mesh.weights[:, b], minlength=n) for b in range(mesh.weights.shape[1])],
                       axis=1) / count
    out = BodyMesh(rest, tris, weights, list(mesh.bone_names), mesh.rest_bone_heads, mesh.rest_bone_tails)
    out.vertex_parts, out.part_names = _parts(out), list(PART_NAMES)
    return out


def tracker_body(fit, max_triangles=TRACKER_TRIANGLES):
    """The fitted character's :class:`BodyMesh` for the tracker (decimated), with part labels."""
    mesh = decimate(fit.body_mesh, max_triangles)
    if mesh is fit.body_mesh:
        mesh = BodyMesh(mesh.rest_vertices, mesh.triangles, mesh.weights, list(mesh.bone_names),
                        mesh.rest_bone_heads, mesh.rest_bone_tails, _parts(mesh), list(PART_NAMES))
    return mesh


def save_tracker_body(fit, path, max_triangles=TRACKER_TRIANGLES):
    """Write the tracker's body (mesh, fitted skeleton, bone lengths) as one ``.npz``, atomically."""
    return save_body(path, fit.skeleton, fit.bone_lengths, tracker_body(fit, max_triangles))


def save_body(path, skeleton, bone_lengths, mesh):
    """Write a tracker body (``track --body``'s file: the mesh, its skeleton, bone lengths) atomically."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, rest_vertices=mesh.rest_vertices, triangles=mesh.triangles, weights=mesh.weights,
                            bone_names=np.array(mesh.bone_names), rest_bone_heads=mesh.rest_bone_heads,
                            rest_bone_tails=mesh.rest_bone_tails, vertex_parts=mesh.vertex_parts,
                            part_names=np.array(mesh.part_names), bone_lengths=np.asarray(bone_lengths, float),
                            skeleton=np.array(json.dumps(skeleton.to_dict())))
    return path


def load_tracker_body(path):
    """``(skeleton, bone_lengths, mesh)`` from :func:`save_tracker_body`'s file; errors name the file."""
    try:
        data = load_npz(path)  # sizes checked before allocation, never unpickled
    except InputError as error:
        raise InputError(f"not a tracker body file ({error.problem})", source=str(path)) from None
    try:
        skeleton = Skeleton.from_dict(json.loads(str(data["skeleton"])), source=str(path))
        mesh = BodyMesh(data["rest_vertices"], data["triangles"], data["weights"],
                        [str(b) for b in data["bone_names"]], data["rest_bone_heads"], data["rest_bone_tails"],
                        data["vertex_parts"], [str(p) for p in data["part_names"]])
        lengths = np.asarray(data["bone_lengths"], float)
    except KeyError as exc:
        raise InputError(f"not a tracker body file: missing array {exc.args[0]!r} (write it with rig --body)",
                         source=str(path)) from None
    except (ValueError, OSError) as exc:
        raise InputError(f"not a tracker body file ({exc})", source=str(path)) from None
    if skeleton.dof_names != default_skeleton().dof_names:
        raise InputError("the body's skeleton is not the Articula body model's", source=str(path))
    if lengths.shape != (skeleton.n_joints,):
        raise InputError(f"bone lengths have {lengths.shape} entries, the skeleton {skeleton.n_joints} joints",
                         source=str(path))
    mesh.bind_to(skeleton)
    return skeleton, lengths, mesh


def check_poses(seed=0):
    """Ten procedural test poses (root at the origin) for the rig check and its contact sheet."""
    sk = default_skeleton()
    rng = np.random.default_rng(seed)
    moves = [(procedural.walk, 10), (procedural.wave, 20), (procedural.punch, 30), (procedural.crouch, 45),
             (procedural.kick, 40), (procedural.arm_circles, 30), (procedural.jump, 30), (procedural.clap, 40),
             (procedural.sit, 60), (procedural.run, 20)]
    poses = np.array([fn(sk, rng=rng)[k] for fn, k in moves])
    poses[:, :3] = 0.0
    return poses
