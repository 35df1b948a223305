"""Body meshes in Blender: the generated default body, a user's mesh rigged with automatic
weights, and both exported back to the one numpy :class:`BodyMesh` the pure side skins."""

import json

import bpy
import numpy as np

from ..body import mesh_fit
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


def parent_with_heat_weights(mesh_obj, armature_obj):
    """Parent the mesh to the armature with Blender's automatic (heat) weights; the operator reports
    FINISHED even where it left vertices unweighted, so callers check the weights."""
    view_layer = bpy.context.view_layer
    for obj in view_layer.objects:
        obj.select_set(False)
    mesh_obj.select_set(True)
    armature_obj.select_set(True)
    view_layer.objects.active = armature_obj
    bpy.ops.object.parent_set(type="ARMATURE_AUTO")


def heat_weights(fit):
    """Blender's heat weights for a fitted rig, solved on a temporary copy of the body alone
    (welded, in the model's frame: metres; :func:`mesh_fit.heat_input`) against a temporary
    armature at the fitted joints, then put on every vertex (the fallback's weights off the body).
    Returns (weights V×B, problem): the problem names what failed, with the weights ``None``."""
    from .armature import build_bones

    points, triangles, members = mesh_fit.heat_input(fit.understanding)
    data = bpy.data.meshes.new("Articula heat copy")
    data.from_pydata(points.tolist(), [], triangles.tolist())
    data.update()
    collection = bpy.context.scene.collection
    mesh_obj = bpy.data.objects.new(data.name, data)
    armature_obj = bpy.data.objects.new("Articula heat armature", bpy.data.armatures.new("Articula heat armature"))
    collection.objects.link(mesh_obj)
    collection.objects.link(armature_obj)
    try:
        build_bones(armature_obj, fit.skeleton, fit.joints)
        parent_with_heat_weights(mesh_obj, armature_obj)
        body = _read_weights(mesh_obj, fit.skeleton)
    finally:
        armature_data = armature_obj.data
        bpy.data.objects.remove(mesh_obj)
        bpy.data.objects.remove(armature_obj)
        bpy.data.meshes.remove(data)
        bpy.data.armatures.remove(armature_data)
    W = mesh_fit.with_body_weights(fit.understanding, fit.weights, body, members)
    unweighted = int(np.sum(W[members >= 0].sum(axis=1) <= 0))
    if unweighted:
        return None, f"heat weights left {unweighted} of {int((members >= 0).sum())} body vertices unweighted"
    return W, None


def rig_mesh(mesh_obj, armature_obj):
    """Rig a user's mesh to the armature with Blender's automatic (heat) weights.

    Raises InputError when Blender cannot solve the weights for some vertices (Blender then
    leaves them unweighted); the check is done on the result, since the operator reports
    FINISHED either way.
    """
    if mesh_obj is None or mesh_obj.type != "MESH":
        raise InputError("select a mesh object to rig", source=getattr(mesh_obj, "name", mesh_obj))
    parent_with_heat_weights(mesh_obj, armature_obj)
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


# ---------------------------------------------------------------------------------- Rig Selected Mesh
TOPOLOGY_MODIFIERS = {"SUBSURF", "MULTIRES", "DECIMATE", "REMESH", "BOOLEAN", "MIRROR", "ARRAY", "SOLIDIFY",
                      "BEVEL", "SCREW", "SKIN", "TRIANGULATE", "WELD", "EDGE_SPLIT", "WIREFRAME", "BUILD",
                      "MASK", "NODES", "EXPLODE", "OCEAN", "PARTICLE_INSTANCE", "FLUID", "CLOTH"}
BIND_POSE_PROP = "articula_bind_pose"
HEAT_TIMEOUT_VERTICES = 60000  # above this, heat weights take minutes: straight to the fallback


def survey(mesh_obj):
    """What a mesh already carries: parent armature, Armature and topology-changing modifiers,
    vertex groups, shape keys (plain data for the report and the checks)."""
    parent = mesh_obj.parent
    keys = mesh_obj.data.shape_keys
    return {"object": mesh_obj.name,
            "parent_armature": parent.name if parent is not None and parent.type == "ARMATURE" else None,
            "armature_modifiers": [m.name for m in mesh_obj.modifiers if m.type == "ARMATURE"],
            "topology_modifiers": [f"{m.name} ({m.type})" for m in mesh_obj.modifiers if m.type in TOPOLOGY_MODIFIERS],
            "vertex_groups": len(mesh_obj.vertex_groups),
            "shape_keys": [k.name for k in keys.key_blocks] if keys else []}


def mesh_arrays(mesh_obj):
    """World-space vertices (V×3), triangles (F×3) and vertex groups {name: indices} of a mesh object."""
    data = mesh_obj.data
    coords = np.empty(len(data.vertices) * 3)
    data.vertices.foreach_get("co", coords)
    M = np.array(mesh_obj.matrix_world)
    coords = coords.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]
    data.calc_loop_triangles()
    tris = np.empty(len(data.loop_triangles) * 3, dtype=np.int64)
    data.loop_triangles.foreach_get("vertices", tris)
    groups = {g.name: [] for g in mesh_obj.vertex_groups}
    names = {g.index: g.name for g in mesh_obj.vertex_groups}
    for v in data.vertices:
        for g in v.groups:
            if g.weight > 0 and g.group in names:
                groups[names[g.group]].append(v.index)
    return coords, tris.reshape(-1, 3), groups


def check_rig_target(selected, active):
    """The one mesh to rig, or an InputError naming what is wrong (scene untouched)."""
    meshes = [obj for obj in selected if obj.type == "MESH"]
    if active is not None and active.type == "MESH" and active not in meshes:
        meshes.append(active)
    if not meshes:
        raise InputError("select a mesh object to rig", source="selection")
    if len(meshes) > 1:
        raise InputError(f"{len(meshes)} meshes are selected; select the one body mesh to rig",
                         source=", ".join(sorted(m.name for m in meshes)))
    obj = meshes[0]
    info = survey(obj)
    if info["topology_modifiers"]:
        raise InputError("modifiers that change the topology come before any armature: apply or remove "
                         + ", ".join(info["topology_modifiers"]), source=obj.name)
    if len(obj.data.polygons) == 0:
        raise InputError("the mesh has no faces: a body needs a surface to rig", source=obj.name)
    return obj


def _file_frame_matrix(frame):
    """4×4 map from the model's world frame (metres, Z up) to the mesh's world coordinates."""
    A = np.eye(4)
    A[:3, :3] = frame.rotation.T / frame.scale
    A[:3, 3] = frame.centre - frame.rotation.T @ frame.shift / frame.scale
    return A


def create_bind_armature(fit, name="Articula Rig", collection=None):
    """An armature whose rest pose is the mesh's own (bones at the fitted joints at θ_bind),
    placed over the mesh through the frame's map; the skeleton and θ_bind travel with it."""
    from mathutils import Matrix

    from .armature import SKELETON_PROP, build_bones

    skeleton, joints = fit.skeleton, fit.joints
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    (collection or bpy.context.scene.collection).objects.link(obj)
    obj.matrix_world = Matrix(_file_frame_matrix(fit.understanding.frame).tolist())
    obj[SKELETON_PROP] = json.dumps(skeleton.to_dict())
    obj[BIND_POSE_PROP] = json.dumps([float(x) for x in fit.bind_pose])
    build_bones(obj, skeleton, joints)
    return obj


def _clear_old_rig(mesh_obj):
    """Drop the old parent (keeping the world transform), Armature modifiers and weight groups
    (MakeHuman's helper-*/joint-* groups stay: they are data, not weights)."""
    world = mesh_obj.matrix_world.copy()
    mesh_obj.parent = None
    mesh_obj.matrix_world = world
    for modifier in [m for m in mesh_obj.modifiers if m.type == "ARMATURE"]:
        mesh_obj.modifiers.remove(modifier)
    for group in [g for g in mesh_obj.vertex_groups if not g.name.startswith(mesh_fit.HELPER_PREFIXES)]:
        mesh_obj.vertex_groups.remove(group)


def _write_weights(mesh_obj, skeleton, weights):
    for b, bone in enumerate(skeleton.bone_names):
        group = mesh_obj.vertex_groups.get(bone) or mesh_obj.vertex_groups.new(name=bone)
        column = weights[:, b]
        for w in np.unique(np.round(column[column > 0], 4)):
            group.add(np.flatnonzero(np.round(column, 4) == w).tolist(), float(w), "REPLACE")


def _read_weights(mesh_obj, skeleton):
    W = np.zeros((len(mesh_obj.data.vertices), len(skeleton.bone_names)))
    index = {g.index: skeleton.bone_names.index(g.name) for g in mesh_obj.vertex_groups
             if g.name in skeleton.bone_names}
    for v in mesh_obj.data.vertices:
        for g in v.groups:
            if g.group in index:
                W[v.index, index[g.group]] += g.weight
    return W


def rig_selected(mesh_obj, method="heat", test_poses=None, name="Articula Rig"):
    """Rig a mesh from scratch: understand it, fit the skeleton (pure side), replace any old rig,
    bind it to a new armature at its own pose with heat weights (:func:`heat_weights`) or, when
    those leave body vertices unweighted or fail the check, the fallback weights.  Returns
    (armature, fit, report); the report's ``weights`` and ``weights_why`` say which and why."""
    vertices, triangles, groups = mesh_arrays(mesh_obj)
    u = mesh_fit.understand_mesh(vertices, triangles, vertex_groups=groups, up_hint="z", source=mesh_obj.name)
    fit = mesh_fit.fit_rig(u, source=mesh_obj.name)
    before = survey(mesh_obj)
    armature_obj = create_bind_armature(fit, name=name, collection=mesh_obj.users_collection[0])
    _clear_old_rig(mesh_obj)
    weights_used, heat_problem = "fallback", None
    if method == "heat" and int(u.body.sum()) > HEAT_TIMEOUT_VERTICES:
        heat_problem = f"heat weights not tried: over {HEAT_TIMEOUT_VERTICES} body vertices take minutes"
    elif method == "heat":
        W, heat_problem = heat_weights(fit)
        if W is not None:
            heat = mesh_fit.fit_rig(u, weights=W, source=mesh_obj.name)
            result = mesh_fit.check_rig(heat.body_mesh, heat.skeleton, heat.bone_lengths, test_poses) \
                if test_poses is not None else {"ok": True}
            if result["ok"]:
                fit, weights_used = heat, "heat"
            else:
                heat_problem = f"heat weights tear under the test poses (worst {max(result['tear_ratio']):.1f})"
    _write_weights(mesh_obj, fit.skeleton, fit.weights)
    world = mesh_obj.matrix_world.copy()
    mesh_obj.parent = armature_obj
    mesh_obj.matrix_world = world
    modifier = mesh_obj.modifiers.new("Armature", "ARMATURE")
    modifier.object = armature_obj
    off_body = int((~u.body).sum())
    if weights_used == "heat":
        why = ("Blender's heat weights, solved on the body alone" + (f"; the {off_body} vertices off the body "
               "(helper geometry, detached parts) take the nearest-bone fallback's" if off_body else "")
               + "; they passed the check")
    else:
        why = "the nearest-bone fallback: " + (heat_problem or "asked for")
    report = {"before": before, "weights": weights_used, "heat_problem": heat_problem, "weights_why": why,
              **fit.report()}
    helpers = _separate_helpers(mesh_obj, groups, u.body)
    if helpers is not None:
        report["helpers_object"] = helpers.name
    return armature_obj, fit, report


def _separate_helpers(mesh_obj, groups, body):
    """Move helper geometry (MakeHuman's helper-* proxies: tights, skirt, hair…, not on the body) into
    its own hidden object that keeps its weights and modifier, so it follows the rig but is not
    drawn over the body; None when there is none."""
    helper = np.zeros(len(mesh_obj.data.vertices), bool)
    for name, indices in groups.items():
        if name.startswith(mesh_fit.HELPER_PREFIXES) and indices:
            helper[np.asarray(indices, int)] = True
    helper &= ~body
    if not helper.any() or helper.all():
        return None
    helpers = mesh_obj.copy()
    helpers.data = mesh_obj.data.copy()
    helpers.name = helpers.data.name = f"{mesh_obj.name} helpers"
    for collection in mesh_obj.users_collection:
        collection.objects.link(helpers)
    _delete_vertices(helpers.data, ~helper)
    _delete_vertices(mesh_obj.data, helper)
    helpers.hide_render = True
    helpers.hide_set(True)
    return helpers


def _delete_vertices(data, doomed):
    """Remove the vertices flagged in ``doomed`` (and their faces) from a mesh datablock; the
    others keep their order, weights and attributes."""
    import bmesh

    bm = bmesh.new()
    try:
        bm.from_mesh(data)
        bm.verts.ensure_lookup_table()
        bmesh.ops.delete(bm, geom=[bm.verts[i] for i in np.flatnonzero(doomed)], context="VERTS")
        bm.to_mesh(data)
    finally:
        bm.free()
    data.update()


def load_mesh_file(path, object_name=None):
    """Bring a character into the open scene: an OBJ (read by the pure reader, kept whole, its
    helper groups as vertex groups), a glTF/GLB (Blender's importer) or a .blend (opened).
    Returns the body mesh object (``object_name``, or the mesh with most vertices) and the
    other meshes' names, which are left out."""
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise InputError("file not found", source=path)
    suffix = path.suffix.lower()
    if suffix == ".obj":
        vertices, triangles, groups = mesh_fit.read_obj(path)
        data = bpy.data.meshes.new(path.stem)
        data.from_pydata(vertices.tolist(), [], triangles.tolist())
        data.update()
        obj = bpy.data.objects.new(path.stem, data)
        bpy.context.scene.collection.objects.link(obj)
        obj.rotation_euler = (np.pi / 2, 0.0, 0.0)  # OBJ is Y up, as Blender's own importer turns it
        bpy.context.view_layer.update()
        names = np.asarray(groups, dtype=object)
        for g in sorted({str(x) for x in names if str(x).startswith(mesh_fit.HELPER_PREFIXES)}):
            obj.vertex_groups.new(name=g).add(np.unique(triangles[names == g]).tolist(), 1.0, "REPLACE")
        candidates = [obj]
    elif suffix in (".gltf", ".glb"):
        before = set(bpy.data.objects)
        try:
            bpy.ops.import_scene.gltf(filepath=str(path))
        except RuntimeError as exc:
            raise InputError(f"Blender could not import it: {exc}", source=path) from None
        candidates = [o for o in bpy.data.objects if o not in before and o.type == "MESH"]
    elif suffix == ".blend":
        bpy.ops.wm.open_mainfile(filepath=str(path))
        candidates = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    else:
        raise InputError(f"unknown mesh format {suffix!r}: use .obj, .gltf, .glb or .blend", source=path)
    if object_name:
        chosen = [o for o in candidates if o.name == object_name]
        if not chosen:
            raise InputError(f"no mesh named {object_name!r}; meshes: "
                             + ", ".join(sorted(o.name for o in candidates)), source=path)
        body = chosen[0]
    elif not candidates:
        raise InputError("the file holds no mesh", source=path)
    else:
        body = max(candidates, key=lambda o: len(o.data.vertices))
    return body, sorted(o.name for o in candidates if o is not body)
