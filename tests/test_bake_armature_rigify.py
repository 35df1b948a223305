"""A CMU capture (13_29 of ../shared/data/mocap6, through addon.body.retarget) baked onto a Rigify
rig generated here (the human metarig, its DEF bones) and onto Mixamo-named armatures: the joints
Blender evaluates against the scaled source, the feet during the source's contacts, and front and
side renders of the Rigify result beside the source's body (written to the test's folder, paths
printed).  Figures are in source millimetres after the leg-length scale."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from conftest import SHARED_DATA
from rig_fixtures import mixamo_bones, proportional_bones
from test_bake_armature import build_armature

from addon.blender import armature, bake_armature, mesh
from addon.body.body_mesh import default_body_mesh
from addon.body.motion_io import read_motion
from addon.body.retarget import retarget
from addon.body.rig_retarget import MEASURED_ROLES, contact_speed, proportion_gap
from addon.body.skeleton import default_skeleton

AMC = "mocap6/amc/13_29.amc"
ASF = "cmu_asf/13.asf"
FRAMES = 600  # 5 s at 120 fps: jumping jacks with the feet landing and resting

pytestmark = [pytest.mark.bpy, pytest.mark.slow, pytest.mark.shared_data(AMC, ASF)]


@pytest.fixture(scope="module")
def capture():
    moved = retarget(read_motion(SHARED_DATA / AMC, skeleton_path=SHARED_DATA / ASF), default_skeleton())
    return moved.skeleton, moved.bone_lengths, moved.poses[:FRAMES], moved.fps


def generate_rigify():
    import addon_utils

    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable("rigify", default_set=True)
    bpy.ops.object.armature_human_metarig_add()
    bpy.ops.pose.rigify_generate()
    return bpy.data.objects["rig"]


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


def test_rigify_follows_the_capture(capture, tmp_path):
    skeleton, lengths, poses, fps = capture
    rig = generate_rigify()
    _, motion, bone_map, muted = bake_armature.bake_motion(rig, skeleton, lengths, poses, fps)
    assert bone_map.name == "rigify" and muted  # the DEF bones' copy-transforms would override the keys
    errors, feet = measure(rig, motion, bone_map, "Rigify (DEF bones)")
    gap = forced(skeleton, lengths, rig, bone_map, motion.scale, "Rigify's")
    for role in ("lhip", "rhip", "lankle", "rankle", "lwrist", "rwrist"):  # feet and hands by IK
        assert errors[role] < 20.0
    for role in MEASURED_ROLES:
        assert errors[role] < gap[role] + 20.0
    check_feet(feet)
    paths = render(rig, bone_map, skeleton, lengths, poses, tmp_path)
    print("  renders:", *map(str, paths))
    assert all(p.stat().st_size > 5000 for p in paths)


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
