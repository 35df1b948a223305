"""Baking onto the user's armature in Blender: a Mixamo-named rig built here (centimetres under an
object scale of 0.01, A-pose, random rolls), the keys Blender evaluates equal to the numpy retarget,
feet held in the source's contacts, a failed or unmatched bake leaving the scene as it was, the
user map saved with the scene, the operator and the headless ``retarget`` command."""

import json

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from rig_fixtures import mixamo_bones, proportional_bones

import addon.ui
from addon.blender import armature, bake_armature
from addon.body import procedural
from addon.body.errors import InputError
from addon.body.rig_retarget import MEASURED_ROLES, contact_speed, joint_error
from addon.body.skeleton import default_skeleton

pytestmark = pytest.mark.bpy
SKELETON = default_skeleton()


def build_armature(bones, name="Character", unit=1.0, collection=None):
    """An armature object from (name, parent, head, tail, roll) bones, lengths in 1/``unit`` of the
    object's units (``unit`` 0.01: centimetre bones under an object scale of 0.01, as Mixamo's)."""
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    (collection or bpy.context.scene.collection).objects.link(obj)
    obj.scale = (unit, unit, unit)
    bpy.context.view_layer.update()
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    edit = {}
    for bone_name, parent, head, tail, roll in bones:
        bone = data.edit_bones.new(bone_name)
        bone.head, bone.tail, bone.roll = head / unit, tail / unit, roll
        if parent:
            bone.parent = edit[parent]
            bone.use_connect = bool(np.allclose(edit[parent].tail, bone.head))
        edit[bone_name] = bone
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj


@pytest.fixture
def kick():
    return procedural.kick(SKELETON, frames=60, fps=30.0, rng=np.random.default_rng(0))


@pytest.fixture
def scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


def heads_of(obj, motion, bone_map, scene):
    bones = [bone_map.chains[r][0] for r in MEASURED_ROLES]
    return bake_armature.evaluated_heads(obj, scene, bones, 1, len(motion.basis))


@pytest.mark.parametrize("own_proportions", [False, True])
def test_mixamo_rig_follows_the_source(scene, kick, own_proportions):
    bones = mixamo_bones() if own_proportions else proportional_bones(SKELETON)
    obj = build_armature(bones, unit=0.01)
    _, motion, bone_map, muted = bake_armature.bake_motion(obj, SKELETON, None, kick, 30.0)
    assert bone_map.name == "mixamo" and not muted
    assert motion.scale == pytest.approx(100.0, rel=0.2)  # centimetre bones
    heads = heads_of(obj, motion, bone_map, scene)
    errors = {}
    for i, role in enumerate(MEASURED_ROLES):
        np.testing.assert_allclose(heads[:, i], motion.rig_joints[role], atol=1e-3)  # 0.01 mm in cm units
        errors[role] = 10 * np.linalg.norm(heads[:, i] - motion.source_joints[role], axis=-1).mean() / motion.scale * 100
    label = "own proportions" if own_proportions else "the source's proportions"
    print(f"Mixamo rig, {label}, kick: mean mm", {r: round(e, 1) for r, e in errors.items()})
    for role in ("lhip", "rhip", "lankle", "rankle") if own_proportions else MEASURED_ROLES:
        assert errors[role] < 20.0
    for foot in ("lankle", "rankle"):
        contacts = motion.contacts[foot]
        if contacts.any():
            speed = contact_speed(heads[:, MEASURED_ROLES.index(foot)], contacts, 30.0) / motion.scale
            print(f"{foot}: {contacts.sum()} contact frames, rig foot {1000 * speed.mean():.2f} mm/s")
            assert speed.max() < 0.005
    assert sum(c.sum() for c in motion.contacts.values()) > 30
    fcurves = bpy_channelbag(obj).fcurves
    assert fcurves.find('pose.bones["mixamorig:Hips"].location', index=0) is not None
    assert len(fcurves.find('pose.bones["mixamorig:LeftArm"].rotation_quaternion', index=0).keyframe_points) == 60


def bpy_channelbag(obj):
    from bpy_extras import anim_utils
    return anim_utils.action_get_channelbag_for_slot(obj.animation_data.action, obj.animation_data.action_slot)


def test_euler_bones_keep_their_mode(scene, kick):
    obj = build_armature(proportional_bones(SKELETON))
    obj.pose.bones["mixamorig:LeftForeArm"].rotation_mode = "YXZ"
    _, motion, _, _ = bake_armature.bake_motion(obj, SKELETON, None, kick[:20], 30.0)
    assert obj.pose.bones["mixamorig:LeftForeArm"].rotation_mode == "YXZ"
    heads = bake_armature.evaluated_heads(obj, scene, ["mixamorig:LeftHand"], 1, 20)
    np.testing.assert_allclose(heads[:, 0], motion.rig_joints["lwrist"], atol=1e-5)


def test_unmatched_armature_is_refused_and_scene_unchanged(scene, kick):
    obj = build_armature([("Bone", None, np.zeros(3), np.array([0, 0, 1.0]), 0.0)], name="Stick")
    before = (len(bpy.data.actions), obj.animation_data)
    with pytest.raises(InputError, match="Stick, bone names: its bones match no known rig.*mixamo: no Hips"):
        bake_armature.bake_motion(obj, SKELETON, None, kick, 30.0)
    assert (len(bpy.data.actions), obj.animation_data) == before


def test_rigify_controls_asked_of_another_rig_are_refused(scene, kick):
    obj = build_armature(proportional_bones(SKELETON))
    before = (len(bpy.data.actions), obj.animation_data)
    with pytest.raises(InputError, match="Character, Rigify target: cannot key Rigify controls: it has no torso"):
        bake_armature.bake_motion(obj, SKELETON, None, kick, 30.0, rigify_target="controls")
    assert (len(bpy.data.actions), obj.animation_data) == before
    _, motion, _, _ = bake_armature.bake_motion(obj, SKELETON, None, kick[:5], 30.0, rigify_target="def")
    assert not motion.driven


def test_failure_while_writing_restores_the_armature(scene, kick, monkeypatch):
    obj = build_armature(proportional_bones(SKELETON))
    old = bpy.data.actions.new("user's action")
    obj.animation_data_create()
    obj.animation_data.action = old
    pose_bone = obj.pose.bones["mixamorig:LeftArm"]
    pose_bone.rotation_mode = "AXIS_ANGLE"
    pose_bone.constraints.new("COPY_ROTATION")
    calls = []

    def failing(mode, R):
        calls.append(mode)
        if len(calls) > 3:
            raise InputError("disk on fire", source="test")
        return real(mode, R)
    real = bake_armature._rotation_channels
    monkeypatch.setattr(bake_armature, "_rotation_channels", failing)
    with pytest.raises(InputError, match="disk on fire"):
        bake_armature.bake_motion(obj, SKELETON, None, kick, 30.0)
    assert [a.name for a in bpy.data.actions] == ["user's action"]
    assert obj.animation_data.action == old and not old.use_fake_user
    assert pose_bone.rotation_mode == "AXIS_ANGLE" and not pose_bone.constraints[0].mute


def test_user_map_saved_with_the_scene(scene, kick):
    bones = [(name.replace("mixamorig:", "my_"), parent and parent.replace("mixamorig:", "my_"), h, t, r)
             for name, parent, h, t, r in proportional_bones(SKELETON)]
    obj = build_armature(bones)
    with pytest.raises(InputError, match="match no known rig"):
        bake_armature.bone_map_of(obj)
    roles = {"pelvis": "Hips", "spine": "Spine", "neck": "Neck", "lshoulder": "LeftArm", "lelbow": "LeftForeArm",
             "lwrist": "LeftHand", "lhip": "LeftUpLeg", "lknee": "LeftLeg", "lankle": "LeftFoot"}
    user = {role: "my_" + bone for role, bone in roles.items()}
    user.update({"r" + role[1:]: "my_" + bone.replace("Left", "Right") for role, bone in roles.items()
                 if role[0] == "l"})
    bpy.data.texts.new(bake_armature.MAP_TEXT).from_string(json.dumps(user))
    _, motion, bone_map, _ = bake_armature.bake_motion(obj, SKELETON, None, kick[:10], 30.0)
    assert bone_map.name == "user map"
    assert max(joint_error(motion).values()) < 5e-3  # the foot lock holds a contact's mean
    obj[bake_armature.MAP_PROP] = json.dumps({"pelvis": "nope"})
    with pytest.raises(InputError, match="articula_bone_map.*pelvis: the armature has no bone 'nope'"):
        bake_armature.bone_map_of(obj)


@pytest.fixture
def registered():
    addon.ui.register()
    yield
    addon.ui.unregister()


def test_operator_bakes_an_articula_armature_action(scene, kick, registered):
    source = armature.create_armature(SKELETON, name="Tracked")
    armature.bake_poses(source, kick)
    scene.frame_start, scene.frame_end = 1, len(kick)
    target = build_armature(proportional_bones(SKELETON), unit=0.01)
    bpy.context.view_layer.objects.active = target
    assert bpy.ops.articula.bake_to_armature() == {"FINISHED"}
    assert target.animation_data.action.name == "Tracked on Character"
    first = target.animation_data.action
    assert bpy.ops.articula.bake_to_armature() == {"FINISHED"}
    assert first.use_fake_user and target.animation_data.action != first  # the earlier bake is kept
    assert source.animation_data.action.name != target.animation_data.action.name
    stick = build_armature([("Bone", None, np.zeros(3), np.array([0, 0, 1.0]), 0.0)], name="Stick")
    bpy.context.view_layer.objects.active = stick
    actions = len(bpy.data.actions)
    with pytest.raises(RuntimeError, match="match no known rig"):
        bpy.ops.articula.bake_to_armature()
    assert len(bpy.data.actions) == actions
    bpy.context.view_layer.objects.active = target
    with pytest.raises(RuntimeError, match="cannot key Rigify controls: it has no torso"):
        bpy.ops.articula.bake_to_armature(rigify_target="CONTROLS")
    assert len(bpy.data.actions) == actions
    assert bpy.ops.articula.save_bone_map() == {"FINISHED"}
    saved = json.loads(bpy.data.texts[bake_armature.MAP_TEXT].as_string())
    assert saved["lshoulder"] == ["mixamorig:LeftArm"]


@pytest.mark.slow
def test_headless_retarget_command(runner, tmp_path, kick):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    build_armature(mixamo_bones(), unit=0.01)
    blend = tmp_path / "character.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    track = tmp_path / "track.npz"
    np.savez(track, poses=kick, bone_lengths=SKELETON.default_lengths, joint_names=np.array(SKELETON.joint_names))
    out = tmp_path / "out.blend"
    done = runner("retarget", track, "--blend", blend, "--armature", "Character", "--out", out, "--fps", "30")
    assert done.returncode == 0, done.stderr
    print(done.stdout)
    assert "60 frames baked on 'Character'" in done.stdout and "mixamo map" in done.stdout
    assert out.is_file()
    bad = runner("retarget", track, "--blend", blend, "--armature", "Nobody", "--out", tmp_path / "x.blend", "--fps", "30")
    assert bad.returncode == 2 and "no armature object 'Nobody'" in bad.stderr
    build_armature([("Bone", None, np.zeros(3), np.array([0, 0, 1.0]), 0.0)], name="Stick")
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    stick = runner("retarget", track, "--blend", blend, "--armature", "Stick", "--out", tmp_path / "x.blend", "--fps", "30")
    assert stick.returncode == 2 and "Stick, bone names: its bones match no known rig" in stick.stderr
    assert "rigify: no DEF-spine" in stick.stderr and "mixamo: no Hips" in stick.stderr
    controls = runner("retarget", track, "--blend", blend, "--armature", "Character", "--out", tmp_path / "x.blend",
                      "--fps", "30", "--rigify-target", "controls")
    assert controls.returncode == 2 and "cannot key Rigify controls" in controls.stderr
    assert not (tmp_path / "x.blend").exists()
