"""Body meshes in Blender: the generated default body, a user's mesh rigged with automatic
weights, and both exported back to the one numpy :class:`BodyMesh` the pure side skins."""

import bpy
import numpy as np

from ..body.errors import InputError
from ..body.skinning import BodyMesh
from .armature import body_model_from_armature, standing_offset

PART_COLOURS = {"body": (0.55, 0.6, 0.7, 1.0), "head": (0.85, 0.62, 0.5, 1.0),
                "lhand": (0.85, 0.62, 0.5, 1.0), "rhand": (0.85, 0.62, 0.5, 1.0)}


def create_body_object(body_mesh, armature_obj, name="Articula Body Mesh", collection=None):
    """A mesh object for a :class:`BodyMesh`, skinned to the armature (vertex groups + modifier).

    Part labels become a face colour attribute (``articula_part``) and material slots, so
    Workbench can render skin-coloured hands and head.
    """
    skeleton, lengths = body_model_from_armature(armature_obj)
    h = standing_offset(skeleton, lengths)
    data = bpy.data.meshes.new(name)
    data.from_pydata((body_mesh.rest_vertices + h).tolist(), [], body_mesh.triangles.tolist())
    data.update()
    obj = bpy.data.objects.new(name, data)
    (collection or bpy.context.scene.collection).objects.link(obj)
    weights = body_mesh.bind_to(skeleton)
    for b, bone in enumerate(skeleton.bone_names):
        group = obj.vertex_groups.new(name=bone)
        for w in np.unique(weights[:, b][weights[:, b] > 0]):
            group.add(np.flatnonzero(weights[:, b] == w).tolist(), float(w), "REPLACE")
    face_parts = body_mesh.vertex_parts[body_mesh.triangles[:, 0]]
    for part in body_mesh.part_names:
        material = bpy.data.materials.get(f"Articula {part}") or bpy.data.materials.new(f"Articula {part}")
        material.diffuse_color = PART_COLOURS.get(part, PART_COLOURS["body"])
        data.materials.append(material)
    data.polygons.foreach_set("material_index", face_parts.astype(np.int32))
    obj.parent = armature_obj
    modifier = obj.modifiers.new("Armature", "ARMATURE")
    modifier.object = armature_obj
    return obj


def rig_mesh(mesh_obj, armature_obj):
    """Rig a user's mesh to the armature with Blender's automatic (heat) weights.

    Raises InputError when Blender cannot solve the weights for some vertices (Blender then
    leaves them unweighted); the check is done on the result, since the operator reports
    FINISHED either way.
    """
    if mesh_obj is None or mesh_obj.type != "MESH":
        raise InputError("select a mesh object to rig", source=getattr(mesh_obj, "name", mesh_obj))
    view_layer = bpy.context.view_layer
    for obj in view_layer.objects:
        obj.select_set(False)
    mesh_obj.select_set(True)
    armature_obj.select_set(True)
    view_layer.objects.active = armature_obj
    bpy.ops.object.parent_set(type="ARMATURE_AUTO")
    unweighted = sum(1 for v in mesh_obj.data.vertices if not any(g.weight > 0 for g in v.groups))
    if unweighted:
        raise InputError(f"automatic weights left {unweighted} of {len(mesh_obj.data.vertices)} vertices "
                         "unweighted (is the mesh closed and around the bones?)", source=mesh_obj.name)
    return mesh_obj


def body_mesh_from_object(mesh_obj, armature_obj):
    """Export a rigged mesh (the default body or the user's) to a :class:`BodyMesh`.

    Rest vertices are taken from the undeformed mesh in armature space and moved into the
    model's rest frame; triangles from Blender's loop triangulation; weights from the vertex
    groups named after bones (other groups are ignored), normalised per vertex.
    """
    skeleton, lengths = body_model_from_armature(armature_obj)
    data = mesh_obj.data
    coords = np.empty(len(data.vertices) * 3)
    data.vertices.foreach_get("co", coords)
    to_armature = np.array(armature_obj.matrix_world.inverted() @ mesh_obj.matrix_world)
    coords = coords.reshape(-1, 3) @ to_armature[:3, :3].T + to_armature[:3, 3]
    data.calc_loop_triangles()
    tris = np.empty(len(data.loop_triangles) * 3, dtype=np.int32)
    data.loop_triangles.foreach_get("vertices", tris)
    group_bone = {g.index: skeleton.bone_names.index(g.name) for g in mesh_obj.vertex_groups
                  if g.name in skeleton.bone_names}
    if not group_bone:
        raise InputError("the mesh has no vertex groups named after the armature's bones", source=mesh_obj.name)
    weights = np.zeros((len(data.vertices), len(skeleton.bone_names)))
    for v in data.vertices:
        for g in v.groups:
            if g.group in group_bone:
                weights[v.index, group_bone[g.group]] += g.weight
    unweighted = int(np.sum(weights.sum(axis=1) <= 0))
    if unweighted:
        raise InputError(f"{unweighted} vertices carry no bone weight", source=mesh_obj.name)
    rest = skeleton.rest_positions(lengths)
    heads = rest[skeleton.bone_joints]
    tails = rest[[skeleton.children[j][0] for j in skeleton.bone_joints]]
    material_parts = [m.name.removeprefix("Articula ") if m else "body" for m in data.materials] or ["body"]
    part_names = list(dict.fromkeys(material_parts))
    face_material = np.zeros(len(data.polygons), dtype=np.int32)
    data.polygons.foreach_get("material_index", face_material)
    vertex_parts = np.zeros(len(data.vertices), dtype=np.int32)
    if len(material_parts) > 1:
        for poly, mat in zip(data.polygons, face_material):
            vertex_parts[list(poly.vertices)] = part_names.index(material_parts[mat])
    return BodyMesh(coords - standing_offset(skeleton, lengths), tris.reshape(-1, 3), weights,
                    list(skeleton.bone_names), heads, tails, vertex_parts, part_names)


def evaluated_vertices(mesh_obj):
    """World positions (V×3) of the mesh after its modifiers (the armature deform)."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = mesh_obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        coords = np.empty(len(mesh.vertices) * 3)
        mesh.vertices.foreach_get("co", coords)
    finally:
        evaluated.to_mesh_clear()
    M = np.array(mesh_obj.matrix_world)
    return coords.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]
