"""Blender bridge: armature round trips, bulk keyframes, numpy skinning vs Blender's deform."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon.blender import armature as arm  # noqa: E402
from addon.blender import mesh as blender_mesh  # noqa: E402
from addon.body.body_mesh import default_body_mesh  # noqa: E402
from addon.body.errors import InputError  # noqa: E402
from addon.body.skeleton import default_skeleton  # noqa: E402
from addon.body.skinning import skin  # noqa: E402

pytestmark = pytest.mark.bpy


@pytest.fixture
def scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


@pytest.fixture
def skeleton():
    return default_skeleton()


def standing_poses(skeleton, n, seed, spread=0.8):
    rng = np.random.default_rng(seed)
    poses = skeleton.sample_poses(n, rng, spread=spread)
    poses[:, :3] = rng.normal([0, 0, 0.95], 0.3, size=(n, 3))
    poses[:, 3:5] = rng.normal(0, 0.3, size=(n, 2))
    return poses


def pose_bone_heads(obj, skeleton):
    bpy.context.view_layer.update()
    return np.array([obj.pose.bones[n].head for n in skeleton.bone_names])


def test_armature_rest_stands_on_the_floor_and_reads_back(scene, skeleton):
    lengths = skeleton.default_lengths * 1.07
    obj = arm.create_armature(skeleton, lengths)
    read_skeleton, read_lengths = arm.body_model_from_armature(obj)
    assert read_skeleton.dof_names == skeleton.dof_names
    np.testing.assert_allclose(read_lengths, lengths, atol=1e-6)
    bottom = min(min(b.head_local.z, b.tail_local.z) for b in obj.data.bones)
    assert abs(bottom) < 1e-6


def test_pose_vector_round_trip_through_blender(scene, skeleton):
    obj = arm.create_armature(skeleton)
    _, lengths = arm.body_model_from_armature(obj)
    for pose in standing_poses(skeleton, 12, seed=0):
        arm.set_pose(obj, pose)
        heads = pose_bone_heads(obj, skeleton)
        expected = skeleton.joint_positions(pose, lengths)[0, skeleton.bone_joints]
        np.testing.assert_allclose(heads, expected, atol=2e-6)  # Blender's pose matches FK (float32)
        back = arm.read_pose(obj)
        np.testing.assert_allclose(back, pose, atol=1e-5)


def test_baked_keyframes_replay_the_poses(scene, skeleton):
    obj = arm.create_armature(skeleton)
    poses = standing_poses(skeleton, 40, seed=1)
    action = arm.bake_poses(obj, poses, frame_start=10, action_name="take 1")
    assert obj.animation_data.action == action
    for k in (0, 17, 39):
        scene.frame_set(10 + k)
        np.testing.assert_allclose(arm.read_pose(obj), poses[k], atol=1e-5)
    with pytest.raises(InputError, match="30 entries"):
        arm.bake_poses(obj, np.zeros((3, 7)))


def test_numpy_skinning_matches_blender_deform_of_default_body(scene, skeleton):
    obj = arm.create_armature(skeleton)
    _, lengths = arm.body_model_from_armature(obj)
    body = default_body_mesh(skeleton, lengths)
    mesh_obj = blender_mesh.create_body_object(body, obj)
    exported = blender_mesh.body_mesh_from_object(mesh_obj, obj)
    np.testing.assert_allclose(exported.rest_vertices, body.rest_vertices, atol=1e-6)
    assert exported.part_names[:len(body.part_names)] == body.part_names
    worst = 0.0
    for pose in standing_poses(skeleton, 6, seed=2, spread=1.0):
        arm.set_pose(obj, pose)
        blender = blender_mesh.evaluated_vertices(mesh_obj)
        ours = skin(exported, skeleton, skeleton.forward_kinematics(pose, lengths).bone_transforms)[0]
        worst = max(worst, np.abs(blender - ours).max())
    assert worst < 1e-3  # metres: < 1 mm


def test_user_mesh_rigged_with_automatic_weights_skins_like_blender(scene, skeleton):
    obj = arm.create_armature(skeleton)
    _, lengths = arm.body_model_from_armature(obj)
    body = default_body_mesh(skeleton, lengths, segments=10)
    data = bpy.data.meshes.new("user body")
    data.from_pydata((body.rest_vertices + arm.standing_offset(skeleton, lengths)).tolist(), [],
                     body.triangles.tolist())
    user = bpy.data.objects.new("user body", data)
    scene.collection.objects.link(user)
    blender_mesh.rig_mesh(user, obj)
    exported = blender_mesh.body_mesh_from_object(user, obj)
    assert (exported.weights > 0).sum(axis=1).max() >= 2  # heat weights blend across joints
    worst = 0.0
    for pose in standing_poses(skeleton, 4, seed=3):
        arm.set_pose(obj, pose)
        blender = blender_mesh.evaluated_vertices(user)
        ours = skin(exported, skeleton, skeleton.forward_kinematics(pose, lengths).bone_transforms)[0]
        worst = max(worst, np.abs(blender - ours).max())
    assert worst < 1e-3


def test_bridge_rejects_non_armatures(scene):
    empty = bpy.data.objects.new("empty", None)
    with pytest.raises(InputError, match="armature"):
        arm.body_model_from_armature(empty)
