"""Rig Selected Mesh, the pure core (addon/body/mesh_fit.py): understanding a humanoid mesh,
fitting the skeleton to it, weights, the skinning check and bad input."""

import numpy as np
import pytest

from addon.body import mesh_fit as mf
from addon.body import procedural
from addon.body.body_mesh import capsule, default_body_mesh
from addon.body.errors import InputError
from addon.body.motion_io import read_motion
from addon.body.retarget import retarget
from addon.body.skeleton import default_skeleton
from addon.body.skinning import skin
from tests.conftest import SHARED_DATA

LIMB_JOINTS = ("lelbow", "relbow", "lwrist", "rwrist", "lknee", "rknee", "lankle", "rankle")


def _generated(scale=1.0, a_pose=False):
    """The generated default body at a size, optionally posed into an A-pose (arms 45° down)."""
    sk = default_skeleton()
    lengths = sk.default_lengths * scale
    mesh = default_body_mesh(sk, lengths)
    pose = np.zeros(sk.n_dofs)
    if a_pose:
        pose[sk.joint_dofs("lshoulder")[1]] = np.radians(45)
        pose[sk.joint_dofs("rshoulder")[1]] = np.radians(-45)
    fk = sk.forward_kinematics(pose, lengths)
    return skin(mesh, sk, fk.bone_transforms)[0], mesh.triangles, fk.joint_positions[0]


def _test_poses(cmu=False):
    """Ten test poses: procedural frames (walk, wave, punch, crouch, kick, arm circles, and, without
    CMU, jump, clap, sit, run), or the last four from the CMU capture 13_29 of ../shared/data/mocap6."""
    sk = default_skeleton()
    rng = np.random.default_rng(0)
    moves = [(procedural.walk, 10), (procedural.wave, 20), (procedural.punch, 30), (procedural.crouch, 45),
             (procedural.kick, 40), (procedural.arm_circles, 30)]
    if not cmu:
        moves += [(procedural.jump, 30), (procedural.clap, 40), (procedural.sit, 60), (procedural.run, 20)]
    poses = [fn(sk, rng=rng)[k] for fn, k in moves]
    if cmu:
        motion = read_motion(SHARED_DATA / "mocap6" / "amc" / "13_29.amc", SHARED_DATA / "cmu_asf" / "13.asf")
        captured = retarget(motion, sk).poses
        poses += [captured[min(k, len(captured) - 1)] for k in (100, 400, 800, 1200)]
    poses = np.array(poses)
    poses[:, :3] = 0.0
    return poses


@pytest.fixture(scope="module")
def makehuman():
    v, f, groups = mf.read_obj(SHARED_DATA / "meshes" / "makehuman_base.obj")
    return mf.rig_mesh_data(v, f, face_groups=groups, up_hint="y", source="makehuman_base.obj")


@pytest.mark.slow
@pytest.mark.shared_data("meshes/makehuman_base.obj")
def test_makehuman_is_understood(makehuman):
    u = makehuman.understanding
    assert (u.frame.unit, u.frame.up_axis, u.frame.front_axis) == ("dm", "y", "z")
    assert 1.6 < np.ptp(u.vertices[u.body, 2]) < 1.75  # 16.66 dm
    left = {item["what"] for item in u.left_out}
    assert {"group helper-tights", "group helper-l-eye", "group joint-pelvis"} <= left
    assert all(makehuman.rest_pose[f"{s}arm"]["pose"] == "A" for s in "lr")


@pytest.mark.slow
@pytest.mark.shared_data("meshes/makehuman_base.obj")
def test_makehuman_joints_inside_and_rest_pose_reproduced(makehuman, tmp_path):
    u = makehuman.understanding
    tris = u.triangles[u.body[u.triangles].all(axis=1)]
    assert np.all(mf.inside_mesh(makehuman.joints, u.vertices, tris) > 0.5)
    offsets = mf.cross_section_offsets(makehuman)
    # elbows, wrists, knees and ankles within 2 cm of their cross-section's centre (measured 6.2,
    # 4.7, 7.1, 19.5 mm); the wrist sits on the forearm's own axis, where the hand begins to widen
    assert max(offsets[j] for j in LIMB_JOINTS) < 0.02
    assert max(offsets["lwrist"], offsets["rwrist"]) < 0.01
    sk, lengths = makehuman.skeleton, makehuman.bone_lengths
    again = skin(makehuman.body_mesh, sk, sk.forward_kinematics(makehuman.bind_pose, lengths).bone_transforms)[0]
    assert np.abs(again - u.vertices[u.body]).max() < 1e-4  # 0.1 mm
    picture = mf.fit_picture(makehuman, tmp_path / "fit.png")
    assert picture.stat().st_size > 1000


@pytest.mark.slow
@pytest.mark.shared_data("meshes/makehuman_base.obj", "mocap6/amc/13_29.amc", "cmu_asf/13.asf")
def test_makehuman_holds_under_procedural_and_cmu_poses(makehuman, tmp_path):
    """No tearing (the worst vertex moves 1.3 edge lengths from its neighbours' mean; a rigid
    motion allows 2) and no part coming loose; the contact sheet is written for a look."""
    poses = _test_poses(cmu=True)
    result = mf.check_rig(makehuman.body_mesh, makehuman.skeleton, makehuman.bone_lengths, poses)
    assert result["ok"], result
    assert max(result["tear_ratio"]) < mf.TEAR_RATIO
    sheet = mf.pose_sheet(makehuman.body_mesh, makehuman.skeleton, makehuman.bone_lengths, poses,
                          tmp_path / "makehuman_poses.png")
    assert sheet.stat().st_size > 10000


@pytest.mark.slow
@pytest.mark.parametrize("scale,a_pose", [(0.9, False), (1.1, False), (1.0, True)])
def test_generated_body_fit(scale, a_pose):
    vertices, triangles, truth = _generated(scale, a_pose)
    fit = mf.rig_mesh_data(vertices, triangles, up_hint="z", unit_hint="m")
    u = fit.understanding
    assert u.frame.unit == "m" and u.frame.up_axis == "z" and u.frame.front_axis == "-y"
    assert fit.rest_pose["larm"]["pose"] == ("A" if a_pose else "T")
    assert np.all(mf.inside_mesh(fit.joints, u.vertices, u.triangles) > 0.5)
    offsets = mf.cross_section_offsets(fit)
    assert max(offsets[j] for j in LIMB_JOINTS) < 0.02
    # against the generated body's own joints (both frames feet-down and centred the same way)
    world_truth = u.frame.to_world(truth)
    for name in ("lelbow", "rknee", "lshoulder"):
        j = fit.skeleton.joint_index[name]
        assert np.linalg.norm(fit.joints[j] - world_truth[j]) < 0.05
    sk, lengths = fit.skeleton, fit.bone_lengths
    again = skin(fit.body_mesh, sk, sk.forward_kinematics(fit.bind_pose, lengths).bone_transforms)[0]
    assert np.abs(again - u.vertices[u.body]).max() < 1e-4


@pytest.mark.slow
def test_generated_body_holds_under_test_poses():
    vertices, triangles, _ = _generated(1.0, True)
    fit = mf.rig_mesh_data(vertices, triangles)
    result = mf.check_rig(fit.body_mesh, fit.skeleton, fit.bone_lengths, _test_poses())
    assert result["ok"], result
    assert len(result["worst_vertices"]) == 10


def _bent_arm(bend_deg=20.0, n=4000, seed=0):
    """Points on a forearm (a tube along +x tapering from 35 to 22 mm, elbow at 0, wrist at 0.25 m)
    and a flat 0.18 × 0.09 × 0.03 m hand with a thumb, bent down at the wrist; and the bend."""
    rng = np.random.default_rng(seed)
    x, a = rng.uniform(0, 0.25, n), rng.uniform(0, 2 * np.pi, n)
    r = 0.035 - 0.013 * x / 0.25
    forearm = np.c_[x, r * np.cos(a), r * np.sin(a)]
    k = n // 4
    faces = np.c_[rng.uniform(0, 0.18, n), rng.uniform(-0.045, 0.045, n), np.where(rng.integers(0, 2, n), 0.015, -0.015)]
    sides = np.c_[rng.uniform(0, 0.18, k), np.where(rng.integers(0, 2, k), 0.045, -0.045), rng.uniform(-0.015, 0.015, k)]
    t, b = rng.uniform(0, 0.07, k), rng.uniform(0, 2 * np.pi, k)
    thumb = np.c_[0.01 + 0.6 * t, -0.045 - 0.8 * t + 0.012 * np.cos(b), 0.012 * np.sin(b)]
    c, s = np.cos(np.radians(bend_deg)), np.sin(np.radians(bend_deg))
    bend = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    hand = np.concatenate([faces, sides, thumb]) @ bend.T + [0.25, 0.0, 0.0]
    return np.concatenate([forearm, hand]), bend


def test_wrist_moves_onto_the_forearm_axis():
    """A ratio wrist 3 cm into a bent hand and 1 cm aside (as the rings across a hand put it) comes
    back onto the forearm's axis, where the forearm ends."""
    points, bend = _bent_arm()
    ratio_wrist = np.array([0.25, 0.01, 0.0]) + bend @ [0.03, 0.0, 0.0]
    wrist = mf._wrist_on_forearm(points, np.array([0.0, 0.003, 0.004]), ratio_wrist, 1.7, 0.01)
    print(f"ratio wrist {1000 * np.hypot(*ratio_wrist[1:]):.1f} mm off the axis; fitted {1000 * np.hypot(*wrist[1:]):.1f} "
          f"mm off it, {1000 * (wrist[0] - 0.25):+.1f} mm along it from the forearm's end")
    assert np.hypot(*wrist[1:]) < 0.005
    assert abs(wrist[0] - 0.25) < 0.015


def test_check_finds_a_torn_vertex():
    """One vertex put on a far bone moves many edge lengths away from its neighbours."""
    sk = default_skeleton()
    mesh = default_body_mesh(sk)
    pose = np.zeros(sk.n_dofs)
    pose[sk.joint_dofs("lelbow")[0]] = np.radians(-90)
    clean = mf.check_rig(mesh, sk, sk.default_lengths, pose[None])
    near_elbow = np.argmin(np.linalg.norm(mesh.rest_vertices - sk.rest_positions()[sk.joint_index["lwrist"]], axis=1))
    mesh.weights[near_elbow] = 0.0
    mesh.weights[near_elbow, sk.bone_names.index("rknee")] = 1.0
    torn = mf.check_rig(mesh, sk, sk.default_lengths, pose[None])
    assert clean["tear_ratio"][0] < mf.TEAR_RATIO < torn["tear_ratio"][0]
    assert torn["worst_vertices"][0][0] == near_elbow and not torn["ok"]


def test_no_faces_is_refused():
    with pytest.raises(InputError, match="no faces"):
        mf.understand_mesh(np.random.default_rng(0).normal(size=(10, 3)), np.zeros((0, 3), int))


def test_a_non_humanoid_is_refused():
    v, f = capsule([0, 0, 0], [0, 0, 1.7], (0.3, 0.3), (0.3, 0.3))
    with pytest.raises(InputError, match="humanoid"):
        mf.rig_mesh_data(v, f)


def test_read_obj_names_the_bad_line(tmp_path):
    path = tmp_path / "bad.obj"
    path.write_text("v 0 0 0\nv 1 0 x\n")
    with pytest.raises(InputError, match="line 2"):
        mf.read_obj(path)
    with pytest.raises(InputError, match="not found"):
        mf.read_obj(tmp_path / "missing.obj")
