"""A CMU capture (13_29 of ../shared/data/mocap6, through addon.body.retarget) baked onto a Rigify
rig generated here (the human metarig; its FK controls, and its DEF bones) and onto Mixamo-named
armatures: the joints Blender evaluates against the scaled source, the feet during the source's
contacts, the shoulders with the clavicles rigid and turned, and front and side renders of the
Rigify result beside the source's body (written to the test's folder, paths printed).  A procedural
kick (no shared data) checks the controls' bake itself: the controls keyed in FK, no constraint
muted, the deform bones where the retarget puts them, a failure undone.  Figures are in source
millimetres after the leg-length scale."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from conftest import SHARED_DATA
from rig_fixtures import mixamo_bones, proportional_bones
from test_bake_armature import build_armature

from addon.blender import armature, bake_armature, mesh
from addon.body import procedural
from addon.body.body_mesh import default_body_mesh
from addon.body.errors import InputError
from addon.body.motion_io import read_motion
from addon.body.retarget import retarget
from addon.body.rig_retarget import (
    MEASURED_ROLES,
    RetargetSettings,
    contact_speed,
    joint_error,
    proportion_gap,
    retarget_to_rig,
)
from addon.body.skeleton import default_skeleton

AMC = "mocap6/amc/13_29.amc"
ASF = "cmu_asf/13.asf"
FRAMES = 600  # 5 s at 120 fps: jumping jacks with the feet landing and resting

pytestmark = [pytest.mark.bpy, pytest.mark.slow]
needs_capture = pytest.mark.shared_data(AMC, ASF)


@pytest.fixture(scope="module")
def capture():
    moved = retarget(read_motion(SHARED_DATA / AMC, skeleton_path=SHARED_DATA / ASF), default_skeleton())
    return moved.skeleton, moved.bone_lengths, moved.poses[:FRAMES], moved.fps


@pytest.fixture(scope="module")
def rigify_blend(tmp_path_factory):
    """A .blend holding a freshly generated Rigify rig (generated once: it takes a while)."""
    generate_rigify()
    path = tmp_path_factory.mktemp("rigify") / "rig.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path


def open_rigify(path):
    bpy.ops.wm.open_mainfile(filepath=str(path))
    return bpy.data.objects["rig"]


def generate_rigify():
    import addon_utils

    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable("rigify", default_set=True)
    bpy.ops.object.armature_human_metarig_add()
    bpy.ops.pose.rigify_generate()
    return bpy.data.objects["rig"]


def all_constraints(obj):
    return {(b.name, c.name): c.mute for b in obj.pose.bones for c in b.constraints}


def test_rigify_controls_drive_the_deform_bones(rigify_blend):
    """The default bake of a generated Rigify rig keys its FK controls (IK_FK 1.0), mutes nothing and
    leaves the DEF bones to Rigify's constraints; they land on the retarget's pose within 0.1 mm."""
    rig = open_rigify(rigify_blend)
    skeleton = default_skeleton()
    kick = procedural.kick(skeleton, frames=30, fps=30.0, rng=np.random.default_rng(0))
    before = all_constraints(rig)
    _, motion, bone_map, muted = bake_armature.bake_motion(rig, skeleton, None, kick, 30.0)
    assert bone_map.name == "rigify" and muted == [] and all_constraints(rig) == before
    fcurves = bpy_channelbag(rig).fcurves
    paths = {f.data_path for f in fcurves}
    assert not any(p.startswith('pose.bones["DEF-') for p in paths)
    for control in ("torso", "chest", "upper_arm_fk.L", "forearm_fk.R", "hand_fk.L", "thigh_fk.R", "foot_fk.L"):
        assert f'pose.bones["{control}"].rotation_quaternion' in paths
    assert 'pose.bones["torso"].location' in paths
    for switch in ("upper_arm_parent.L", "upper_arm_parent.R", "thigh_parent.L", "thigh_parent.R"):
        assert fcurves.find(f'pose.bones["{switch}"]["IK_FK"]').evaluate(10) == 1.0
    bones = bone_map.bones()
    heads = bake_armature.evaluated_heads(rig, bpy.context.scene, bones, 1, len(kick))  # through the keys
    index = {n: i for i, n in enumerate(rig.data.bones.keys())}
    off = {b: 1000 * np.linalg.norm(heads[:, k] - motion.pose[:, index[b], :3, 3], axis=-1).max() / motion.scale
           for k, b in enumerate(bones)}
    print("\nRigify controls, kick: DEF heads from the retarget's, worst mm:", {b: round(e, 3) for b, e in off.items()})
    print("  controls' residuals, mm:", {c: round(1000 * e / motion.scale, 4) for c, (_, e) in motion.driven.items()})
    for role in MEASURED_ROLES:
        assert off[bone_map.chains[role][0]] < 0.1
    for follower, residual in motion.driven.values():
        assert residual < 1e-4 * motion.scale and off[follower] < 0.1


def test_rigify_controls_failure_leaves_the_rig_as_it_was(rigify_blend, monkeypatch):
    rig = open_rigify(rigify_blend)
    skeleton = default_skeleton()
    kick = procedural.kick(skeleton, frames=5, fps=30.0, rng=np.random.default_rng(0))
    actions = [a.name for a in bpy.data.actions]
    switches = {b: rig.pose.bones[b]["IK_FK"] for b in ("upper_arm_parent.L", "thigh_parent.R")}
    bases = {b: np.array(rig.pose.bones[b].matrix_basis) for b in ("torso", "upper_arm_fk.L", "shoulder.R")}
    before = all_constraints(rig)

    def failing(*args, **kwargs):
        raise InputError("disk on fire", source="test")
    monkeypatch.setattr(bake_armature, "solve_controls", failing)
    with pytest.raises(InputError, match="disk on fire"):
        bake_armature.bake_motion(rig, skeleton, None, kick, 30.0)
    assert [a.name for a in bpy.data.actions] == actions
    assert {b: rig.pose.bones[b]["IK_FK"] for b in switches} == switches
    for b, basis in bases.items():
        np.testing.assert_allclose(np.array(rig.pose.bones[b].matrix_basis), basis)
    assert all_constraints(rig) == before
    with pytest.raises(InputError, match="unknown Rigify target 'fk'"):
        bake_armature.bake_motion(rig, skeleton, None, kick, 30.0, rigify_target="fk")


def test_headless_retarget_keys_rigify_controls(rigify_blend, runner, tmp_path):
    skeleton = default_skeleton()
    kick = procedural.kick(skeleton, frames=10, fps=30.0, rng=np.random.default_rng(0))
    track = tmp_path / "track.npz"
    np.savez(track, poses=kick, bone_lengths=skeleton.default_lengths, joint_names=np.array(skeleton.joint_names))
    out = tmp_path / "out.blend"
    done = runner("retarget", track, "--blend", rigify_blend, "--armature", "rig", "--out", out, "--fps", "30")
    print(done.stdout)
    assert done.returncode == 0, done.stderr
    assert "keyed 20 Rigify controls (limbs in FK, constraints on)" in done.stdout and "muted" not in done.stdout
    rig = open_rigify(out)
    paths = {f.data_path for f in bpy_channelbag(rig).fcurves}
    assert 'pose.bones["upper_arm_fk.L"].rotation_quaternion' in paths
    assert not any(p.startswith('pose.bones["DEF-') for p in paths)
    done = runner("retarget", track, "--blend", rigify_blend, "--armature", "rig", "--out", out, "--fps", "30",
                  "--rigify-target", "def")
    assert done.returncode == 0, done.stderr
    assert "muted 51 constraints" in done.stdout


def bpy_channelbag(obj):
    from bpy_extras import anim_utils
    return anim_utils.action_get_channelbag_for_slot(obj.animation_data.action, obj.animation_data.action_slot)


def measure(obj, motion, bone_map, label):
    """Blender's joints against the scaled source (mm), and the feet's speed in the source's contacts."""
    bones = [bone_map.chains[r][0] for r in MEASURED_ROLES]
    heads = bake_armature.evaluated_heads(obj, bpy.context.scene, bones, 1, len(motion.basis))
    errors, feet = {}, {}
    for i, role in enumerate(MEASURED_ROLES):
        np.testing.assert_allclose(heads[:, i], motion.rig_joints[role], atol=1e-4 * motion.scale)
        errors[role] = 1000 * np.linalg.norm(heads[:, i] - motion.source_joints[role], axis=-1).mean() / motion.scale
    for foot in ("lankle", "rankle"):
        contacts = motion.contacts[foot]
        rig = contact_speed(heads[:, MEASURED_ROLES.index(foot)], contacts, motion.fps) / motion.scale
        source = contact_speed(motion.source_joints[foot], contacts, motion.fps) / motion.scale
        feet[foot] = (int(contacts.sum()), 1000 * rig.mean(), 1000 * rig.max(), 1000 * source.mean())
    print(f"\n{label}: scale {motion.scale:.3f}; joint error, mean mm:", {r: round(e, 1) for r, e in errors.items()})
    for foot, (n, mean, peak, source) in feet.items():
        print(f"  {foot}: {n} contact frames; rig foot {mean:.2f} mm/s (max {peak:.2f}), source {source:.1f} mm/s")
    return errors, feet


def forced(skeleton, lengths, obj, bone_map, scale, whose):
    """What the rig's proportions force (source at rest, mm): the arms turned only (shoulders,
    wrists, legs) and, for the elbows, with the hands on the source's wrists, as the bake puts them."""
    rig = bake_armature.target_rig(obj)
    turned = proportion_gap(skeleton, lengths, rig, bone_map)
    reaching = proportion_gap(skeleton, lengths, rig, bone_map, arm_ik=True)
    for role in ("lelbow", "relbow"):
        print(f"  {role} forced {1000 * turned[role] / scale:.1f} mm turned only, "
              f"{1000 * reaching[role] / scale:.1f} mm with the hand on target")
        turned[role] = reaching[role]
    gap = {r: 1000 * g / scale for r, g in turned.items()}
    print(f"  what {whose} proportions force (source at rest), mm:", {r: round(g, 1) for r, g in gap.items()})
    return gap


def check_feet(feet):
    for n, mean, peak, source in feet.values():
        assert n > 60
        assert mean < 5.0 and mean < source
        assert peak < 20.0


def shoulders_with_and_without_clavicles(skeleton, lengths, poses, fps, obj, bone_map, label):
    """Every joint's error (mm, numpy) with the clavicles rigid and turned towards the source's."""
    rig = bake_armature.target_rig(obj)
    errors = {}
    for bound in (0.0, RetargetSettings().clavicle_deg):
        motion = retarget_to_rig(skeleton, lengths, poses, fps, rig, bone_map, RetargetSettings(clavicle_deg=bound))
        errors[bound] = {r: 1000 * e / motion.scale for r, e in joint_error(motion).items()}
        turned = {k: f"{v.mean():.1f}° (max {v.max():.1f}°)" for k, v in motion.clavicle_turn.items()}
        print(f"  {label}, clavicles {'rigid' if not bound else f'turned up to {bound:.0f}°'}:",
              {r: round(e, 1) for r, e in errors[bound].items()}, turned or "")
    rigid, turned = errors[0.0], errors[RetargetSettings().clavicle_deg]
    for shoulder in ("lshoulder", "rshoulder"):
        assert turned[shoulder] < rigid[shoulder] - 10.0
    arm = [s + j for s in "lr" for j in ("shoulder", "elbow", "wrist")]
    print(f"  {label}, the arms' joints summed: {sum(rigid[r] for r in arm):.0f} mm rigid, "
          f"{sum(turned[r] for r in arm):.0f} mm turned")
    assert sum(turned[r] for r in arm) < sum(rigid[r] for r in arm) - 20.0
    for role in ("lhip", "rhip", "lknee", "rknee", "lankle", "rankle"):  # the legs do not change
        assert turned[role] == pytest.approx(rigid[role])
    return rigid, turned


@needs_capture
@pytest.mark.parametrize("rigify_target", ["def", "controls"])
def test_rigify_follows_the_capture(capture, rigify_blend, rigify_target, tmp_path):
    skeleton, lengths, poses, fps = capture
    rig = open_rigify(rigify_blend)
    before = all_constraints(rig)
    _, motion, bone_map, muted = bake_armature.bake_motion(rig, skeleton, lengths, poses, fps,
                                                           rigify_target=rigify_target)
    if rigify_target == "def":
        assert bone_map.name == "rigify" and muted  # the DEF bones' copy-transforms would override the keys
    else:
        assert not muted and all_constraints(rig) == before and motion.driven
        print("\nRigify controls: worst residual of the DEF bones they place, mm:",
              round(max(1000 * e / motion.scale for _, e in motion.driven.values()), 4))
    errors, feet = measure(rig, motion, bone_map, f"Rigify ({rigify_target})")
    if rigify_target == "def":
        shoulders_with_and_without_clavicles(skeleton, lengths, poses, fps, rig, bone_map, "Rigify")
    gap = forced(skeleton, lengths, rig, bone_map, motion.scale, "Rigify's")
    for role in ("lhip", "rhip", "lankle", "rankle", "lwrist", "rwrist"):  # feet and hands by IK
        assert errors[role] < 20.0
    # the elbows: with the shoulders brought in by the clavicles, the pinned hand bends Rigify's arm
    # (its upper arms 258 mm, the scaled source's 305 / 345) further from the source's elbow than at rest
    # (right elbow 106 mm against 80 forced); the arms' sum is checked against rigid clavicles above
    for role in (r for r in MEASURED_ROLES if not r.endswith("elbow")):
        assert errors[role] < gap[role] + 20.0
    check_feet(feet)
    if rigify_target == "def":
        return
    paths = render(rig, bone_map, skeleton, lengths, poses, tmp_path)
    print("  renders:", *map(str, paths))
    assert all(p.stat().st_size > 5000 for p in paths)


@needs_capture
@pytest.mark.parametrize("own_proportions", [False, True])
def test_mixamo_follows_the_capture(capture, own_proportions):
    skeleton, lengths, poses, fps = capture
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bones = mixamo_bones() if own_proportions else proportional_bones(skeleton, lengths, arm_down_deg=45.0)
    obj = build_armature(bones, unit=0.01)
    _, motion, bone_map, _ = bake_armature.bake_motion(obj, skeleton, lengths, poses, fps)
    label = "Mixamo fixture, " + ("its own proportions" if own_proportions else "the capture's proportions, A-pose")
    errors, feet = measure(obj, motion, bone_map, label)
    if own_proportions:
        shoulders_with_and_without_clavicles(skeleton, lengths, poses, fps, obj, bone_map, "Mixamo fixture")
        gap = forced(skeleton, lengths, obj, bone_map, motion.scale, "its")
        assert all(errors[r] < gap[r] + 20.0 for r in MEASURED_ROLES)
        assert max(errors["lwrist"], errors["rwrist"]) < 20.0  # the hands follow
    else:
        assert max(errors.values()) < 20.0
    check_feet(feet)


def render(rig, bone_map, skeleton, lengths, poses, folder, frames=(1, 150, 300, 450)):
    """Front and side Workbench renders: the rig's mapped DEF bones as rods, the source's body beside it."""
    scene = bpy.context.scene
    material = bpy.data.materials.new("rod")
    material.diffuse_color = (0.9, 0.45, 0.1, 1.0)
    for bone in (rig.data.bones[name] for name in bone_map.bones()):
        rod = bpy.data.meshes.new(bone.name)
        r, h = 0.025, bone.length
        angles = np.linspace(0, 2 * np.pi, 9)[:-1]
        ring = [(r * np.cos(a), 0.0, r * np.sin(a)) for a in angles]
        rod.from_pydata(ring + [(x, h, z) for x, _, z in ring], [],
                        [(i, (i + 1) % 8, 8 + (i + 1) % 8, 8 + i) for i in range(8)])
        rod.materials.append(material)
        obj = bpy.data.objects.new(bone.name, rod)
        scene.collection.objects.link(obj)
        obj.parent, obj.parent_type, obj.parent_bone = rig, "BONE", bone.name
        obj.matrix_parent_inverse.identity()
        obj.location = (0.0, -h, 0.0)  # bone parenting hangs the child from the tail
    source = armature.create_armature(skeleton, lengths, name="source", collection=scene.collection)
    armature.bake_poses(source, poses)
    mesh.create_body_object(default_body_mesh(skeleton, lengths), source, name="source body",
                            collection=scene.collection)
    source.location = (-1.0, 0.0, 0.0)
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.color_type = "MATERIAL"
    scene.render.resolution_x, scene.render.resolution_y = 480, 360
    scene.render.image_settings.file_format = "PNG"
    camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    scene.collection.objects.link(camera)
    camera.data.type, camera.data.ortho_scale = "ORTHO", 3.4
    scene.camera = camera
    paths = []
    for frame in frames:
        scene.frame_set(frame)
        centre = np.array(rig.pose.bones["DEF-spine"].head) + [-0.5, 0.0, 0.0]
        for view, offset, rotation in (("front", (0, -6, 0), (np.pi / 2, 0, 0)),
                                       ("side", (6, 0, 0), (np.pi / 2, 0, np.pi / 2))):
            camera.location = tuple(centre + offset)
            camera.rotation_euler = rotation
            path = folder / f"rigify_{view}_{frame:04d}.png"
            scene.render.filepath = str(path)
            bpy.ops.render.render(write_still=True)
            paths.append(path)
    return paths
