"""Rig Selected Mesh in Blender and the ``rig`` command: an OBJ in (Y up, with a detached extra
object), a rigged .blend, the fit picture and the report out; the rest pose reproduces the input;
the tracker's body file."""

import json

import numpy as np
import pytest

from addon.body import mesh_fit
from addon.body.body_mesh import capsule, default_body_mesh
from addon.body.errors import InputError
from addon.body.skeleton import default_skeleton
from addon.body.skinning import skin
from addon.body.tracker_body import decimate, load_tracker_body, save_tracker_body

bpy = pytest.importorskip("bpy")


def _write_obj(path, vertices, triangles, extra=True, helper=False):
    """The generated body (×1.1, A-pose) as an OBJ in Y-up metres, plus an icosphere-like ball
    1 m to its side as a second object; ``helper``: a helper-tights group inside the body object."""
    lines = ["o body"] + [f"v {x:.6f} {z:.6f} {-y:.6f}" for x, y, z in vertices]
    faces = [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in triangles]
    n = len(vertices)
    lines += faces
    if helper:  # a MakeHuman-style proxy in the body object: a ring of "tights" round the thighs
        ring, ring_tris = capsule([0.0, 0.0, 0.7], [0.0, 0.0, 0.8], (0.2, 0.2), (0.2, 0.2))
        lines += ["g helper-tights"] + [f"v {x:.6f} {z:.6f} {-y:.6f}" for x, y, z in ring]
        lines += [f"f {a + 1 + n} {b + 1 + n} {c + 1 + n}" for a, b, c in ring_tris]
        n += len(ring)
    if extra:
        ball, ball_tris = capsule([1.0, 0.0, 1.0], [1.0, 0.0, 1.01], (0.1, 0.1), (0.1, 0.1))
        lines += ["o Icosphere"] + [f"v {x:.6f} {z:.6f} {-y:.6f}" for x, y, z in ball]
        lines += [f"f {a + 1 + n} {b + 1 + n} {c + 1 + n}" for a, b, c in ball_tris]
    path.write_text("\n".join(lines) + "\n")
    return path


def _a_pose_body(scale=1.1):
    sk = default_skeleton()
    lengths = sk.default_lengths * scale
    mesh = default_body_mesh(sk, lengths)
    pose = np.zeros(sk.n_dofs)
    pose[sk.joint_dofs("lshoulder")[1]] = np.radians(45)
    pose[sk.joint_dofs("rshoulder")[1]] = np.radians(-45)
    return skin(mesh, sk, sk.forward_kinematics(pose, lengths).bone_transforms)[0], mesh.triangles


@pytest.mark.bpy
@pytest.mark.slow
def test_rig_command_on_an_obj(runner, tmp_path):
    vertices, triangles = _a_pose_body()
    obj = _write_obj(tmp_path / "character.obj", vertices, triangles, helper=True)
    done = runner("rig", obj, "--body", "--out", tmp_path / "out", timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads((tmp_path / "out" / "rig.json").read_text())
    assert (report["unit"], report["up_axis"], report["front_axis"]) == ("m", "z", "-y")
    assert report["rest_pose"]["larm"]["pose"] == "A" and report["check"]["ok"]
    # heat weights succeed: solved on the body alone, the ball and the proxy on the fallback's
    assert report["weights"] == "heat" and report["heat_problem"] is None, report["weights_why"]
    assert any(item["why"] == "not touching the body" for item in report["left_out"])  # the ball
    assert max(report["cross_section_offset_mm"].values()) < 20
    for name in ("fit.png", "poses.png", "rigged.blend", "body.npz"):
        assert (tmp_path / "out" / name).stat().st_size > 1000
    # in Blender: one Armature modifier, every vertex weighted, the rest pose is the input
    from addon.blender import commands
    from addon.blender.mesh import evaluated_vertices

    commands.open_blend(tmp_path / "out" / "rigged.blend")
    mesh_obj = bpy.data.objects["character"]
    helpers = bpy.data.objects[report["helpers_object"]]  # the proxy: its own hidden object, on the rig
    assert helpers.hide_render and len(helpers.data.vertices) == len(capsule([0, 0, 0], [0, 0, 1], (1, 1), (1, 1))[0])
    assert [m.object for m in helpers.modifiers if m.type == "ARMATURE"] == [m.object for m in mesh_obj.modifiers
                                                                                if m.type == "ARMATURE"]
    tights = mesh_obj.vertex_groups.get("helper-tights")
    assert tights is None or not any(g.group == tights.index for v in mesh_obj.data.vertices for g in v.groups)
    armatures = [m.object for m in mesh_obj.modifiers if m.type == "ARMATURE"]
    assert len(armatures) == 1 and mesh_obj.parent == armatures[0]
    assert all(any(g.weight > 0 for g in v.groups) for v in mesh_obj.data.vertices)
    coords = np.empty(len(mesh_obj.data.vertices) * 3)
    mesh_obj.data.vertices.foreach_get("co", coords)
    M = np.array(mesh_obj.matrix_world)
    original = coords.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]
    assert np.abs(evaluated_vertices(mesh_obj) - original).max() < 1e-4  # 0.1 mm
    skeleton, lengths, body = load_tracker_body(tmp_path / "out" / "body.npz")
    assert len(body.triangles) <= 2000
    np.testing.assert_allclose(lengths, [report["bone_lengths_m"][n] for n in skeleton.joint_names], atol=1e-4)


@pytest.mark.bpy
@pytest.mark.slow
@pytest.mark.shared_data("meshes/makehuman_base.obj")
def test_makehuman_gets_heat_weights(shared_data):
    """MakeHuman's joint-* cubes made Blender's heat solve fail for every vertex ("failed to find
    solution") and its helper proxies stay unweighted; solved on the body alone, heat weights
    succeed and pass the check, and the rest pose is the input."""
    from addon.blender import commands, mesh
    from addon.body.tracker_body import check_poses

    commands.reset_scene()
    mesh_obj, _ = mesh.load_mesh_file(shared_data / "meshes" / "makehuman_base.obj")
    poses = check_poses()
    _, fit, report = mesh.rig_selected(mesh_obj, method="heat", test_poses=poses)
    assert report["weights"] == "heat" and report["heat_problem"] is None, report["weights_why"]
    fallback = mesh_fit.fit_rig(fit.understanding)
    body = fit.understanding.body
    change = np.abs(fit.weights[body] - fallback.weights[body]).sum(axis=1)
    print(f"\nheat against fallback weights on the body: mean L1 {change.mean():.3f}, "
          f"{100 * np.mean(change > 0.1):.0f} % of the vertices differ by over 0.1")
    assert change.max() > 0.1  # the weights are Blender's, not the fallback's
    check = mesh_fit.check_rig(fit.body_mesh, fit.skeleton, fit.bone_lengths, poses)
    assert check["ok"] and check["unweighted"] == 0, check
    offsets = mesh_fit.cross_section_offsets(fit)
    print("cross-section offsets, mm:", {k: round(1000 * v, 1) for k, v in offsets.items()})
    assert max(offsets.values()) < 0.02
    sk = fit.skeleton
    again = skin(fit.body_mesh, sk, sk.forward_kinematics(fit.bind_pose, fit.bone_lengths).bone_transforms)[0]
    assert np.abs(again - fit.understanding.vertices[body]).max() < 1e-4


def test_heat_input_is_the_body_alone_welded():
    """The heat copy: body vertices only, split vertices welded (one point each), no degenerate face."""
    vertices, triangles = _a_pose_body(1.0)
    ball, ball_tris = capsule([1.0, 0.0, 1.0], [1.0, 0.0, 1.01], (0.1, 0.1), (0.1, 0.1))
    split = len(vertices) + len(ball) + np.arange(3)  # three vertices of a face split off at one position
    face = triangles[0]
    all_vertices = np.concatenate([vertices, ball, vertices[face]])
    all_tris = np.concatenate([triangles[1:], ball_tris + len(vertices), [face], [split]])
    u = mesh_fit.understand_mesh(all_vertices, all_tris)
    points, tris, members = mesh_fit.heat_input(u)
    assert np.all(members[len(vertices):len(vertices) + len(ball)] == -1)  # the ball is left out
    assert len(points) == len(np.unique(np.round(vertices, 9), axis=0))
    np.testing.assert_array_equal(members[split], members[face])
    assert np.all((tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 2] != tris[:, 0]))
    weights = np.eye(3)[np.arange(len(points)) % 3]
    W = mesh_fit.with_body_weights(u, np.full((len(all_vertices), 3), 1 / 3), weights, members)
    np.testing.assert_allclose(W[: len(vertices)], weights[members[: len(vertices)]])
    np.testing.assert_allclose(W[len(vertices):len(vertices) + len(ball)], 1 / 3)


def test_tracker_body_round_trip_and_decimation(tmp_path):
    vertices, triangles = _a_pose_body(1.0)
    fit = mesh_fit.rig_mesh_data(vertices, triangles)
    small = decimate(fit.body_mesh, 800)
    assert 0 < len(small.triangles) <= 800
    # the decimated body keeps the silhouette's extent within a few centimetres
    assert np.abs(np.ptp(small.rest_vertices, axis=0) - np.ptp(fit.body_mesh.rest_vertices, axis=0)).max() < 0.06
    path = save_tracker_body(fit, tmp_path / "body.npz")
    skeleton, lengths, body = load_tracker_body(path)
    np.testing.assert_allclose(lengths, fit.bone_lengths)
    assert skeleton.dof_names == fit.skeleton.dof_names and set(body.part_names) >= {"head", "lhand"}
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="not a tracker body"):
        load_tracker_body(tmp_path / "bad.npz")


@pytest.mark.bpy
@pytest.mark.slow
def test_rig_command_on_a_glb_with_an_extra_object(runner, tmp_path):
    """A GLB (vertices split at every hard edge by the exporter, welded again for the fit) with an
    extra icosphere: the sphere is left out, the check passes, one Armature modifier deforms the
    mesh.  (Replacing an old parent armature is covered by test_ui_operators.py.)"""
    from addon.blender import commands

    commands.reset_scene()
    vertices, triangles = _a_pose_body(0.95)
    data = bpy.data.meshes.new("character")
    data.from_pydata(vertices.tolist(), [], triangles.tolist())
    bpy.context.scene.collection.objects.link(bpy.data.objects.new("character", data))
    bpy.ops.mesh.primitive_ico_sphere_add(radius=0.1, location=(1.0, 0.0, 1.0))
    glb = tmp_path / "character.glb"
    bpy.ops.export_scene.gltf(filepath=str(glb), export_format="GLB")
    done = runner("rig", glb, "--weights", "fallback", "--out", tmp_path / "out", timeout=1200)
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads((tmp_path / "out" / "rig.json").read_text())
    assert any(name.startswith("Icosphere") for name in report["other_objects_left_out"])
    assert report["unit"] == "m" and report["rest_pose"]["larm"]["pose"] == "A" and report["check"]["ok"]
    commands.open_blend(tmp_path / "out" / "rigged.blend")
    rigged = bpy.data.objects["character"]
    modifiers = [m.object for m in rigged.modifiers if m.type == "ARMATURE"]
    assert modifiers == [rigged.parent] and modifiers[0].name == report["armature"]
