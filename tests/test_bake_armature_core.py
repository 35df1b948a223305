"""The retarget onto a user's rig, in numpy: rest-pose differences (A- against T-pose, rolls,
facing, size) drop out, limbs reach the scaled source, feet stay put where the source's rest, and
twist is spread along twist bones.  Figures are printed (mm in source metres, after scale)."""

import json

import numpy as np
import pytest
from rig_fixtures import mixamo_bones, proportional_bones, target_rig

from addon.body import procedural
from addon.body.bone_maps import match_bone_map, parse_user_map
from addon.body.errors import InputError
from addon.body.rig_retarget import (
    MEASURED_ROLES,
    RetargetSettings,
    TargetRig,
    contact_speed,
    joint_error,
    locked_goals,
    retarget_to_rig,
    rig_pose_matrices,
    solve_controls,
)
from addon.body.skeleton import default_skeleton, rotation_vector_to_matrix

SKELETON = default_skeleton()


@pytest.fixture(scope="module")
def walking():
    return procedural.walk(SKELETON, frames=90, fps=30.0, rng=np.random.default_rng(0))


@pytest.mark.parametrize("heading, scale", [(0.0, 1.0), (np.pi / 2, 1.3), (np.pi, 0.01)])
def test_rest_pose_rolls_facing_and_size_drop_out(walking, heading, scale):
    rig = target_rig(proportional_bones(SKELETON, scale=scale, heading=heading))
    motion = retarget_to_rig(SKELETON, None, walking, 30.0, rig, match_bone_map(rig.names),
                             RetargetSettings(foot_lock=False))
    assert motion.scale == pytest.approx(scale)
    errors = {r: 1000 * e / motion.scale for r, e in joint_error(motion).items()}
    print(f"A-pose rig at ×{scale}, heading {np.degrees(heading):.0f}°: worst joint {max(errors.values()):.4f} mm")
    assert max(errors.values()) < 0.1
    np.testing.assert_allclose(rig_pose_matrices(rig, motion.basis), motion.pose, atol=1e-9 * max(1.0, scale))


def test_own_proportions_limbs_reach_and_feet_hold():
    """A kick: the standing foot rests in the source (it must not slide on the rig), the kicking one
    moves (it must follow); the procedural walk's feet slide in the source, so none is locked."""
    kick = procedural.kick(SKELETON, frames=90, fps=30.0, rng=np.random.default_rng(0))
    rig = target_rig(mixamo_bones())
    motion = retarget_to_rig(SKELETON, None, kick, 30.0, rig, match_bone_map(rig.names))
    errors = {r: 1000 * e / motion.scale for r, e in joint_error(motion).items()}
    print("Mixamo fixture (own proportions), kick, mean mm:", {r: round(e, 1) for r, e in errors.items()})
    for end in ("lankle", "rankle", "lhip", "rhip"):
        assert errors[end] < 20.0
    walked = retarget_to_rig(SKELETON, None, procedural.walk(SKELETON, frames=90, rng=np.random.default_rng(0)), 30.0,
                             rig, match_bone_map(rig.names))
    assert not any(c.any() for c in walked.contacts.values())
    for foot in ("lankle", "rankle"):
        contacts = motion.contacts[foot]
        if not contacts.any():
            continue
        rig_speed = contact_speed(motion.rig_joints[foot], contacts, 30.0) / motion.scale
        source_speed = contact_speed(motion.source_joints[foot], contacts, 30.0) / motion.scale
        print(f"{foot}: {contacts.sum()} contact frames, rig {1000 * rig_speed.mean():.2f} mm/s, "
              f"source {1000 * source_speed.mean():.1f} mm/s")
        assert rig_speed.max() < 1e-3
        assert source_speed.mean() < 0.15
    assert sum(c.sum() for c in motion.contacts.values()) > 30


def test_hands_follow_on_a_rig_of_other_proportions():
    """Arm IK puts the wrists on the scaled source's (Mixamo fixture: a longer torso, shorter forearms
    than the body model, clavicles held rigid); without it they stay where the rig's arm lengths and
    shoulders leave them."""
    circles = procedural.arm_circles(SKELETON, frames=90, fps=30.0, rng=np.random.default_rng(0))
    rig = target_rig(mixamo_bones())
    bone_map = match_bone_map(rig.names)
    errors = {}
    for arm_ik in (False, True):
        motion = retarget_to_rig(SKELETON, None, circles, 30.0, rig, bone_map,
                                 RetargetSettings(arm_ik=arm_ik, clavicle_deg=0.0))
        errors[arm_ik] = {r: 1000 * e / motion.scale for r, e in joint_error(motion).items()}
        print(f"arm circles on the Mixamo fixture, arm IK {'on' if arm_ik else 'off'}, mean mm:",
              {r: round(e, 1) for r, e in errors[arm_ik].items()})
    for wrist in ("lwrist", "rwrist"):
        assert errors[True][wrist] < 20.0 < errors[False][wrist]
    for role in ("lhip", "rhip", "lankle", "rankle"):  # the legs do not change
        assert errors[True][role] == pytest.approx(errors[False][role])


@pytest.mark.parametrize("make", [procedural.kick, procedural.arm_circles])
def test_clavicles_bring_the_shoulders_to_the_sources(make):
    """The Mixamo fixture's shoulders sit 6.5 cm from the scaled source's on rigid clavicles; turned
    towards the source's (at most ``clavicle_deg``) they come within 2 cm, the turn never past the
    bound, and a bound of 0 keeps them rigid on the spine."""
    motion_in = make(SKELETON, frames=60, fps=30.0, rng=np.random.default_rng(0))
    rig = target_rig(mixamo_bones())
    bone_map = match_bone_map(rig.names)
    errors, turns = {}, {}
    for bound in (0.0, 15.0, 30.0):
        motion = retarget_to_rig(SKELETON, None, motion_in, 30.0, rig, bone_map, RetargetSettings(clavicle_deg=bound))
        errors[bound] = {r: 1000 * e / motion.scale for r, e in joint_error(motion).items()}
        turns[bound] = motion.clavicle_turn
        print(f"{make.__name__}, clavicles up to {bound:.0f}°: shoulders {errors[bound]['lshoulder']:.1f} / "
              f"{errors[bound]['rshoulder']:.1f} mm, elbows {errors[bound]['lelbow']:.1f} / "
              f"{errors[bound]['relbow']:.1f} mm; turned",
              {k: f"{v.min():.1f}–{v.max():.1f}°" for k, v in motion.clavicle_turn.items()})
    assert turns[0.0] == {}
    for bound in (15.0, 30.0):
        assert all(t.max() <= bound + 1e-9 for t in turns[bound].values())
    for shoulder in ("lshoulder", "rshoulder"):
        assert errors[0.0][shoulder] > 40.0
        assert errors[30.0][shoulder] < errors[15.0][shoulder] < errors[0.0][shoulder]
        assert errors[30.0][shoulder] < 20.0
    for role in ("lankle", "rankle", "lhip", "rhip"):  # the legs do not change
        assert errors[30.0][role] == pytest.approx(errors[0.0][role])


def test_without_ik_segments_point_where_the_sources_do(walking):
    rig = target_rig(mixamo_bones())
    motion = retarget_to_rig(SKELETON, None, walking, 30.0, rig, match_bone_map(rig.names),
                             RetargetSettings(leg_ik=False, arm_ik=False))
    fk = SKELETON.joint_positions(walking)
    index = SKELETON.joint_index
    for upper, lower in (("lshoulder", "lelbow"), ("rhip", "rknee"), ("lknee", "lankle")):
        rig_dir = motion.rig_joints[lower] - motion.rig_joints[upper]
        src_dir = (fk[:, index[lower]] - fk[:, index[upper]]) @ motion.turn.T
        cos = np.sum(rig_dir * src_dir, axis=-1) / np.linalg.norm(rig_dir, axis=-1) / np.linalg.norm(src_dir, axis=-1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.01


def test_twist_is_spread_along_twist_bones():
    poses = np.zeros((3, SKELETON.n_dofs))
    poses[:, SKELETON.dof_index("lshoulder_rx")] = np.radians([0.0, 40.0, 80.0])  # twist of the upper arm
    rig = target_rig(proportional_bones(SKELETON, twist_bones=True, prefix=""))
    user = parse_user_map(json.dumps({"lshoulder": ["LeftArm", "LeftArmTwist"], "rshoulder": ["RightArm", "RightArmTwist"],
                                      "lhip": ["LeftUpLeg", "LeftUpLegTwist"], "rhip": ["RightUpLeg", "RightUpLegTwist"]}),
                          rig.names)
    motion = retarget_to_rig(SKELETON, None, poses, 30.0, rig, match_bone_map(rig.names, user),
                             RetargetSettings(foot_lock=False))
    first, twist = rig.index["LeftArm"], rig.index["LeftArmTwist"]
    from scipy.spatial.transform import Rotation
    world = motion.pose[:, :, :3, :3] @ np.swapaxes(rig.rest[:, :3, :3], -1, -2)  # rotations from rest
    between = Rotation.from_matrix(np.swapaxes(world[:, first], -1, -2) @ world[:, twist])
    print("upper-arm twist 0/40/80° → twist bone turns on the first by", np.degrees(between.magnitude()).round(2))
    np.testing.assert_allclose(np.degrees(between.magnitude()), [0.0, 20.0, 40.0], atol=0.01)
    axis = rig.heads[twist] - rig.heads[first]
    np.testing.assert_allclose(np.abs(between.as_rotvec()[1:] @ axis / np.linalg.norm(axis)), np.radians([20, 40]), atol=1e-4)
    assert max(joint_error(motion).values()) < 1e-4


def test_locked_goals_hold_the_contact_and_ease_back():
    goals = np.zeros((20, 3))
    goals[:, 0] = np.linspace(0.0, 0.19, 20)
    contacts = np.zeros(20, dtype=bool)
    contacts[5:10] = True
    held = locked_goals(goals, contacts, ease=3)
    np.testing.assert_allclose(held[5:10], np.tile(goals[5:10].mean(axis=0), (5, 1)))
    np.testing.assert_allclose(held[:2], goals[:2])
    np.testing.assert_allclose(held[13:], goals[13:])
    assert np.all(np.abs(np.diff(held[:, 0])) < 0.03)


def test_every_measured_role_is_reported(walking):
    rig = target_rig(mixamo_bones())
    motion = retarget_to_rig(SKELETON, None, walking[:5], 30.0, rig, match_bone_map(rig.names))
    assert set(joint_error(motion)) == set(MEASURED_ROLES)
    assert motion.keyed.sum() == len(rig.names)
    assert motion.moved[rig.index["mixamorig:Hips"]] and not motion.moved[rig.index["mixamorig:LeftForeArm"]]


def test_a_chain_without_direction_is_refused(walking):
    bones = [list(b) for b in mixamo_bones()]
    feet = {b[0]: b for b in bones}
    feet["mixamorig:LeftToeBase"][2] = feet["mixamorig:LeftFoot"][2].copy()  # the toe starts at the ankle
    feet["mixamorig:LeftToeBase"][3] = feet["mixamorig:LeftFoot"][2] + [0, -0.1, 0]
    rig = target_rig([tuple(b) for b in bones])
    with pytest.raises(InputError, match="'lankle' chain .*LeftFoot.* start and end coincide"):
        retarget_to_rig(SKELETON, None, walking[:3], 30.0, rig, match_bone_map(rig.names))


def _interpolating_rig():
    """Two controls, each copied by a deform bone with an offset; the second control hangs from a
    mechanism bone that turns by half the first control's rotation (as Rigify's neck follows its
    chest), so the parent does not move rigidly with the carrier; the second is connected (its
    location unused)."""
    heads = np.array([[0, 0, 1.0], [0.1, 0, 1.05], [0, 0, 1.3], [0, 0, 1.3], [0.05, 0.02, 1.35]])
    rest = np.broadcast_to(np.eye(4), (5, 4, 4)).copy()
    rest[:, :3, 3] = heads
    rest[4, :3, :3] = rotation_vector_to_matrix(np.array([0.3, 0.0, 0.2]))
    return TargetRig(["ctrl_a", "def_a", "mch_b", "ctrl_b", "def_b"], [-1, -1, -1, 2, -1], rest,
                     heads + [0, 0.1, 0], [False] * 5)


def _evaluate_interpolating(rig, log):
    from scipy.spatial.transform import Rotation
    L = rig.rest

    def evaluate(bases, bones, frames):
        log.append(len(frames))
        a = L[0] @ bases["ctrl_a"][frames]
        delta = a @ np.linalg.inv(L[0])
        half = np.broadcast_to(np.eye(4), delta.shape).copy()
        half[:, :3, :3] = rotation_vector_to_matrix(0.5 * Rotation.from_matrix(delta[:, :3, :3]).as_rotvec())
        head = L[2, :3, 3]
        half[:, :3, 3] = (delta[:, :3, :3] @ head + delta[:, :3, 3]) - half[:, :3, :3] @ head
        poses = {"ctrl_a": a, "def_a": a @ np.linalg.inv(L[0]) @ L[1], "mch_b": half @ L[2]}
        b = bases["ctrl_b"][frames].copy() if "ctrl_b" in bases else np.eye(4)[None]
        b[:, :3, 3] = 0.0  # connected: its location is not used, as in Blender
        poses["ctrl_b"] = poses["mch_b"] @ np.linalg.inv(L[2]) @ L[3] @ b
        poses["def_b"] = poses["ctrl_b"] @ np.linalg.inv(L[3]) @ L[4]
        return np.stack([poses[b] for b in bones], axis=1)
    return evaluate


def test_solve_controls_reaches_the_deform_bones_through_an_interpolating_parent():
    rig = _interpolating_rig()
    rng = np.random.default_rng(0)
    T = 20
    truth = {name: np.broadcast_to(np.eye(4), (T, 4, 4)).copy() for name in ("ctrl_a", "ctrl_b")}
    for basis in truth.values():
        basis[:, :3, :3] = rotation_vector_to_matrix(rng.normal(0, 0.6, (T, 3)))
    truth["ctrl_a"][:, :3, 3] = rng.normal(0, 0.05, (T, 3))
    log = []
    evaluate = _evaluate_interpolating(rig, log)
    desired = np.broadcast_to(np.eye(4), (T, 5, 4, 4)).copy()
    desired[:, [1, 4]] = evaluate(truth, ["def_a", "def_b"], np.arange(T))
    log.clear()
    controls = [("ctrl_a", "def_a", None), ("ctrl_b", "def_b", "ctrl_a")]
    bases, errors, passes = solve_controls(rig, controls, desired, evaluate, tolerance=1e-9)
    print(f"interpolating parent: {passes} passes, frames evaluated per pass {log[1:]}, worst "
          f"{max(e.max() for e in errors.values()):.1e}")
    assert max(e.max() for e in errors.values()) < 1e-9
    assert passes == 2  # the carrier's move predicts the half-turning parent only in part: the
    # second pass measures it where the first pass put the carrier
    assert log == [1, T, T]
    for name, basis in truth.items():
        np.testing.assert_allclose(bases[name], basis, atol=1e-8)
    rigid = [("ctrl_a", "def_a", None)]
    _, errors, passes = solve_controls(rig, rigid, desired, evaluate, tolerance=1e-9)
    assert passes == 1 and errors["def_a"].max() < 1e-9  # a rigid follower settles in one pass
    log.clear()
    desired[:5, 4, :3, 3] += 1.0  # out of reach on five frames: they alone are evaluated again
    _, errors, passes = solve_controls(rig, controls, desired, evaluate, tolerance=1e-9, passes=4)
    assert passes == 4 and log == [1, T, T, 5, 5]
    assert errors["def_b"][5:].max() < 1e-9 < errors["def_b"][:5].min()
