"""Body model: FK against a brute-force product of twist exponentials, mirror, limits, collision."""

import numpy as np
import pytest
from scipy.linalg import expm

from addon.body.errors import InputError
from addon.body.skeleton import Skeleton, default_skeleton, matrix_to_rotation_vector, rotation_vector_to_matrix


@pytest.fixture(scope="module")
def skeleton():
    return default_skeleton()


def twist_matrix(axis, point):
    """ξ̂ of eq. A.2 for a unit axis ω through point q: [[ω̂, −ω×q], [0, 0]]."""
    w = np.asarray(axis, float)
    what = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    xi = np.zeros((4, 4))
    xi[:3, :3] = what
    xi[:3, 3] = -np.cross(w, point)
    return xi


def brute_force_positions(skeleton, pose, lengths):
    """Joint positions from 4×4 matrix exponentials multiplied along each chain (eq. A.4–A.5)."""
    rest = skeleton.rest_positions(lengths)
    G = [None] * skeleton.n_joints
    root = np.eye(4)
    root[:3, :3] = expm(np.array([[0, -pose[5], pose[4]], [pose[5], 0, -pose[3]], [-pose[4], pose[3], 0]]))
    root[:3, 3] = pose[:3]
    G[0] = root
    positions = np.zeros((skeleton.n_joints, 3))
    positions[0] = pose[:3]
    for j in range(1, skeleton.n_joints):
        parent = G[skeleton.parents[j]]
        positions[j] = (parent @ np.append(rest[j], 1.0))[:3]
        g = parent.copy()
        for k in skeleton.joint_dofs(j):
            axis = np.eye(3)[skeleton.dof_axis[k - 6]]
            g = g @ expm(twist_matrix(axis, rest[j]) * pose[k])
        G[j] = g
    return positions, np.array([G[j] for j in skeleton.bone_joints])


def test_default_skeleton_has_thesis_sized_layout(skeleton):
    assert 23 <= skeleton.n_dofs <= 30
    assert skeleton.dof_names[:6] == ["root_tx", "root_ty", "root_tz", "root_rx", "root_ry", "root_rz"]
    rest = skeleton.rest_positions()
    height = rest[skeleton.joint_index["head_top"], 2] - rest[skeleton.joint_index["ltoe"], 2]
    assert 1.6 < height < 1.9
    assert set(skeleton.effectors) == {"head", "lhand", "rhand", "lfoot", "rfoot"}


@pytest.mark.slow
def test_fk_matches_brute_force_twist_products(skeleton):
    rng = np.random.default_rng(1)
    poses = skeleton.sample_poses(25, rng)
    poses[:, :3] = rng.normal(size=(25, 3))
    poses[:, 3:6] = rng.normal(scale=1.0, size=(25, 3))
    lengths = skeleton.default_lengths * rng.uniform(0.8, 1.2, size=(25, skeleton.n_joints))
    fk = skeleton.forward_kinematics(poses, lengths)
    for p in range(25):
        positions, transforms = brute_force_positions(skeleton, poses[p], lengths[p])
        np.testing.assert_allclose(fk.joint_positions[p], positions, atol=1e-9)
        np.testing.assert_allclose(fk.bone_transforms[p], transforms, atol=1e-9)


def test_bone_lengths_are_preserved_by_any_pose(skeleton):
    rng = np.random.default_rng(2)
    poses = skeleton.sample_poses(200, rng)
    lengths = skeleton.default_lengths * 1.1
    pos = skeleton.joint_positions(poses, lengths)
    seg = np.linalg.norm(pos[:, 1:] - pos[:, skeleton.parents[1:]], axis=-1)
    np.testing.assert_allclose(seg, np.broadcast_to(lengths[1:], seg.shape), atol=1e-12)


def test_bone_transform_maps_rest_segment_points(skeleton):
    rng = np.random.default_rng(3)
    poses = skeleton.sample_poses(10, rng)
    fk = skeleton.forward_kinematics(poses)
    rest = skeleton.rest_positions()
    for b, j in enumerate(skeleton.bone_joints):
        child = skeleton.children[j][0]
        moved = fk.bone_transforms[:, b, :3, :3] @ rest[child] + fk.bone_transforms[:, b, :3, 3]
        np.testing.assert_allclose(moved, fk.joint_positions[:, child], atol=1e-12)


def test_knee_flexion_moves_the_foot_backwards(skeleton):
    pose = skeleton.rest_pose()
    pose[skeleton.dof_index("lknee_rx")] = np.pi / 2
    pos = skeleton.joint_positions(pose)[0]
    knee, ankle = pos[skeleton.joint_index["lknee"]], pos[skeleton.joint_index["lankle"]]
    np.testing.assert_allclose(ankle - knee, [0, 0.41, 0], atol=1e-12)  # +Y is behind a subject facing -Y


def test_mirror_is_an_involution_and_reflects_joints(skeleton):
    rng = np.random.default_rng(4)
    poses = skeleton.sample_poses(100, rng)
    poses[:, :3] = rng.normal(size=(100, 3))
    mirrored = skeleton.mirror_poses(poses)
    np.testing.assert_allclose(skeleton.mirror_poses(mirrored), poses)
    np.testing.assert_allclose(skeleton.joint_positions(mirrored),
                               skeleton.mirror_points(skeleton.joint_positions(poses)), atol=1e-12)
    assert skeleton.within_limits(mirrored).all()
    left = skeleton.dof_index("lshoulder_ry")
    assert skeleton.mirror_permutation[left] == skeleton.dof_index("rshoulder_ry")


def test_limits_detect_and_clip(skeleton):
    pose = skeleton.rest_pose()
    pose[skeleton.dof_index("lknee_rx")] = -0.3  # hyperextension
    assert not skeleton.within_limits(pose)[0]
    clipped = skeleton.clip_to_limits(pose)
    assert skeleton.within_limits(clipped)[0]
    assert clipped[skeleton.dof_index("lknee_rx")] == 0.0
    sampled = skeleton.sample_poses(500, np.random.default_rng(5))
    assert skeleton.within_limits(sampled).all()


def test_collision_depth_grows_when_hand_enters_torso(skeleton):
    rest = skeleton.rest_pose()
    assert skeleton.collision_depth(skeleton.joint_positions(rest))[0] == 0.0
    depths = []
    for flex in (0.0, 1.0, 1.6, 2.2):
        pose = rest.copy()
        pose[skeleton.dof_index("lshoulder_rz")] = -np.pi / 2  # arm straight forward
        pose[skeleton.dof_index("lelbow_rz")] = -flex  # forearm folds inwards
        pose[skeleton.dof_index("lshoulder_ry")] = 0.0
        depths.append(skeleton.collision_depth(skeleton.joint_positions(pose))[0])
    assert depths[0] == 0.0
    assert depths[-1] > 0.05
    assert np.all(np.diff(depths) >= 0)


def test_rotation_vector_round_trip():
    rng = np.random.default_rng(6)
    vectors = rng.normal(size=(50, 3))
    vectors *= (np.pi * 0.99 / np.maximum(np.linalg.norm(vectors, axis=1), np.pi))[:, None]
    R = rotation_vector_to_matrix(vectors)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(matrix_to_rotation_vector(R), vectors, atol=1e-9)
    np.testing.assert_allclose(rotation_vector_to_matrix(np.zeros(3)), np.eye(3))


def test_serialisation_round_trip_and_bad_input(skeleton):
    clone = Skeleton.from_dict(skeleton.to_dict())
    pose = skeleton.sample_poses(3, np.random.default_rng(7))
    np.testing.assert_allclose(clone.joint_positions(pose), skeleton.joint_positions(pose))
    with pytest.raises(InputError, match="30 entries"):
        skeleton.joint_positions(np.zeros(12))
    with pytest.raises(InputError, match="NaN"):
        skeleton.joint_positions(np.full(30, np.nan))
    broken = skeleton.to_dict()
    del broken["joints"][3]["offset"]
    with pytest.raises(InputError, match="offset"):
        Skeleton.from_dict(broken)


def test_pose_from_world_rotations_inverts_fk(skeleton):
    rng = np.random.default_rng(8)
    poses = skeleton.sample_poses(40, rng)
    poses[:, 3:6] = rng.normal(scale=0.8, size=(40, 3))
    poses[:, :3] = rng.normal(size=(40, 3))
    fk = skeleton.forward_kinematics(poses)
    world = np.broadcast_to(np.eye(3), (40, skeleton.n_joints, 3, 3)).copy()
    world[:, skeleton.bone_joints] = fk.bone_transforms[:, :, :3, :3]
    recovered = skeleton.pose_from_world_rotations(fk.joint_positions[:, 0], world)
    np.testing.assert_allclose(skeleton.joint_positions(recovered), fk.joint_positions, atol=1e-9)
