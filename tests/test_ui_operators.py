"""The add-on's operators, run headless through ``bpy.ops`` with real inputs.

The UI is registered in-process under the repository's package name (``addon``); the
extension test installs its copy in a subprocess, so the class names cannot clash.  In
background mode an operator that reports an ERROR makes ``bpy.ops`` raise ``RuntimeError``
with the message; the scene must then be as it was.  Undo cannot be exercised headless.
"""

import json
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import addon.ui  # noqa: E402
from addon.blender import armature as blender_armature  # noqa: E402
from addon.blender import commands as blender_commands  # noqa: E402
from addon.blender import mesh as blender_mesh  # noqa: E402
from addon.body.body_mesh import default_body_mesh  # noqa: E402
from addon.body.calibration_io import FORMATS, UNITS, read_calibration  # noqa: E402
from addon.body.skeleton import default_skeleton  # noqa: E402
from addon.ui import operators, panels  # noqa: E402
from ui_layout import FakeLayout  # noqa: E402
from conftest import SHARED_DATA

pytestmark = pytest.mark.bpy

FIXTURES = Path(__file__).resolve().parent / "fixtures"
CALIBRATION = FIXTURES / "calibration"
CMU_ASF = SHARED_DATA / "cmu_asf" / "13.asf"
CMU_AMC = SHARED_DATA / "mocap6" / "amc" / "13_30.amc"
OPERATORS = ("add_default_body", "rig_selected_mesh", "import_motion", "import_calibration", "export_calibration",
             "attach_footage", "add_synthetic_take")


@pytest.fixture(scope="module", autouse=True)
def registered():
    addon.ui.register()
    yield
    addon.ui.unregister()


@pytest.fixture
def scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    # Registered classes survive a factory reset in-process; re-register if that ever changes.
    if not hasattr(bpy.types, "ARTICULA_PT_setup"):
        addon.ui.register()
    return bpy.context.scene


def object_names():
    return sorted(obj.name for obj in bpy.data.objects)


def data_counts():
    return {name: len(getattr(bpy.data, name)) for name in blender_commands.ROLLBACK_COLLECTIONS}


def assert_rigs_equal(a, b):
    assert [c.name for c in a] == [c.name for c in b]
    for ca, cb in zip(a, b):
        assert (ca.width, ca.height) == (cb.width, cb.height)
        np.testing.assert_allclose(ca.K, cb.K, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(ca.R, cb.R, atol=1e-6)
        np.testing.assert_allclose(ca.t, cb.t, atol=1e-6)
        np.testing.assert_allclose(np.resize(ca.dist, 5) * (np.arange(5) < ca.dist.size),
                                   np.resize(cb.dist, 5) * (np.arange(5) < cb.dist.size), atol=1e-9)


def highest_bone_tip(obj):
    return max(max(bone.head_local[2], bone.tail_local[2]) for bone in obj.data.bones)


# ---------------------------------------------------------------- registration


def test_operators_panel_and_menus_are_registered(scene):
    for name in OPERATORS:
        op = getattr(bpy.ops.articula, name)
        assert op.idname() == f"ARTICULA_OT_{name}"
        rna = op.get_rna_type()
        assert {"REGISTER", "UNDO"} <= set(getattr(operators, f"ARTICULA_OT_{name}").bl_options), name
        assert rna.name
    panel = bpy.types.ARTICULA_PT_setup
    assert panel.bl_parent_id == "ARTICULA_PT_motion_analysis" and panel.bl_label == "Setup"
    assert operators.menu_import in bpy.types.TOPBAR_MT_file_import._dyn_ui_initialize()
    assert operators.menu_export in bpy.types.TOPBAR_MT_file_export._dyn_ui_initialize()


# ---------------------------------------------------------------- body


def test_add_default_body(scene):
    assert bpy.ops.articula.add_default_body() == {"FINISHED"}
    armatures = [obj for obj in scene.objects if obj.type == "ARMATURE"]
    meshes = [obj for obj in scene.objects if obj.type == "MESH"]
    assert len(armatures) == 1 and len(meshes) == 1
    arm = armatures[0]
    assert len(arm.data.bones) == 15 and blender_armature.SKELETON_PROP in arm
    assert tuple(arm.location) == (0.0, 0.0, 0.0)
    body = meshes[0]
    assert body.parent == arm and body.modifiers["Armature"].object == arm
    assert {g.name for g in body.vertex_groups} == set(default_skeleton().bone_names)
    assert bpy.context.view_layer.objects.active == arm
    assert panels.armature_summary(arm) == f"{arm.name}: {default_skeleton().n_dofs} DOFs, 15 bones"
    assert panels.armature_summary(body) is None


def test_add_default_body_height_scale(scene):
    bpy.ops.articula.add_default_body(with_mesh=False)
    bpy.ops.articula.add_default_body(height_scale=1.15, with_mesh=False)
    plain, tall = sorted((obj for obj in scene.objects if obj.type == "ARMATURE"), key=lambda o: o.name)
    assert len(scene.objects) == 2
    _, plain_lengths = blender_armature.body_model_from_armature(plain)
    _, tall_lengths = blender_armature.body_model_from_armature(tall)
    np.testing.assert_allclose(tall_lengths, 1.15 * plain_lengths, rtol=1e-5, atol=1e-6)
    assert highest_bone_tip(tall) == pytest.approx(1.15 * highest_bone_tip(plain), rel=1e-4)
    bpy.ops.articula.add_default_body(height_scale=1.5, with_mesh=False)  # clamped to the 0.8-1.2 range
    _, clamped = blender_armature.body_model_from_armature(bpy.context.active_object)
    np.testing.assert_allclose(clamped, 1.2 * plain_lengths, rtol=1e-5, atol=1e-6)


# ---------------------------------------------------------------- rigging


def user_mesh(scene, skeleton=None, lengths=None):
    skeleton = skeleton or default_skeleton()
    lengths = skeleton.default_lengths if lengths is None else lengths
    body = default_body_mesh(skeleton, lengths, segments=8)
    data = bpy.data.meshes.new("user body")
    data.from_pydata((body.rest_vertices + blender_armature.standing_offset(skeleton, lengths)).tolist(), [],
                     body.triangles.tolist())
    obj = bpy.data.objects.new("user body", data)
    scene.collection.objects.link(obj)
    for other in scene.objects:
        other.select_set(False)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    return obj


def assert_rigged(obj, arm):
    assert obj.parent == arm
    assert any(m.type == "ARMATURE" and m.object == arm for m in obj.modifiers)
    assert all(any(g.weight > 0 for g in v.groups) for v in obj.data.vertices)


def test_rig_selected_mesh_fits_a_new_armature(scene):
    """The operator fits the armature to the mesh (1.1× the default body, lifted off the origin):
    the rig's bones sit on the mesh's joints, not the default body's."""
    skeleton = default_skeleton()
    obj = user_mesh(scene, lengths=skeleton.default_lengths * 1.1)
    obj.location = (0.5, 0.3, 0.0)
    assert bpy.ops.articula.rig_selected_mesh(weights="FALLBACK") == {"FINISHED"}
    armatures = [o for o in scene.objects if o.type == "ARMATURE"]
    assert len(armatures) == 1 and len(armatures[0].data.bones) == 15
    assert_rigged(obj, armatures[0])
    M = np.array(armatures[0].matrix_world)
    elbow = M[:3, :3] @ np.array(armatures[0].data.bones["lelbow"].head_local) + M[:3, 3]
    truth = skeleton.rest_positions(skeleton.default_lengths * 1.1)[skeleton.joint_index["lelbow"]] \
        + blender_armature.standing_offset(skeleton, skeleton.default_lengths * 1.1) + (0.5, 0.3, 0.0)
    assert np.linalg.norm(elbow - truth) < 0.03


def test_rig_selected_mesh_replaces_an_old_rig(scene):
    bpy.ops.articula.add_default_body(with_mesh=False)
    old = bpy.context.active_object
    obj = user_mesh(scene)
    old.select_set(True)
    bpy.context.view_layer.objects.active = old
    bpy.ops.object.parent_set(type="ARMATURE_NAME")  # parent, modifier and groups of the old armature
    assert obj.vertex_groups and any(m.type == "ARMATURE" for m in obj.modifiers)
    for other in scene.objects:
        other.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.articula.rig_selected_mesh(weights="FALLBACK") == {"FINISHED"}
    new = bpy.context.active_object
    assert new is not old and obj.parent == new
    assert [m.object for m in obj.modifiers if m.type == "ARMATURE"] == [new]  # never deforms twice


def test_rig_selected_mesh_needs_an_active_mesh(scene):
    bpy.ops.articula.add_default_body(with_mesh=False)  # leaves the armature active
    with pytest.raises(RuntimeError, match="poll"):
        bpy.ops.articula.rig_selected_mesh()


@pytest.mark.parametrize("case,message", [("two meshes", "2 meshes are selected"), ("no faces", "no faces"),
                                          ("subsurf", "change the topology"), ("a box", "humanoid")])
def test_rig_selected_mesh_refuses_bad_input_and_leaves_the_scene(scene, case, message):
    obj = user_mesh(scene)
    if case == "two meshes":
        other = user_mesh(scene)
        obj.select_set(True)
        other.select_set(True)
    elif case == "no faces":
        data = bpy.data.meshes.new("points")
        data.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 2)], [(0, 1), (1, 2)], [])
        points = bpy.data.objects.new("points", data)
        scene.collection.objects.link(points)
        obj.select_set(False)
        points.select_set(True)
        bpy.context.view_layer.objects.active = points
    elif case == "subsurf":
        obj.modifiers.new("Subdivision", "SUBSURF")
    else:
        bpy.ops.mesh.primitive_cube_add(size=1.7)
    before = (object_names(), data_counts(), [len(o.modifiers) for o in scene.objects])
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.articula.rig_selected_mesh(weights="FALLBACK")
    assert (object_names(), data_counts(), [len(o.modifiers) for o in scene.objects]) == before


def test_keeping_the_users_armature_is_the_bake_features_job(scene):
    obj = user_mesh(scene)
    before = (object_names(), data_counts())
    assert bpy.ops.articula.rig_selected_mesh(existing="KEEP") == {"CANCELLED"}
    assert (object_names(), data_counts()) == before and obj.parent is None


# ---------------------------------------------------------------- motion


needs_cmu = pytest.mark.shared_data("cmu_asf/13.asf", "mocap6/amc/13_30.amc")


@pytest.mark.slow
@needs_cmu
def test_import_motion_asf_amc(scene):
    result = bpy.ops.articula.import_motion(filepath=str(CMU_AMC), asf_filepath=str(CMU_ASF))
    assert result == {"FINISHED"}
    arm = scene.objects[CMU_AMC.stem]
    assert arm.type == "ARMATURE" and len(arm.data.bones) == 15
    assert arm.animation_data.action is not None
    frames = scene.frame_end - scene.frame_start + 1
    assert scene.frame_start == 1 and frames > 100
    assert scene.render.fps / scene.render.fps_base == pytest.approx(120.0)
    body = scene.objects[f"{CMU_AMC.stem} body"]
    assert body.type == "MESH" and body.parent == arm
    assert bpy.context.view_layer.objects.active == arm


@pytest.mark.slow
@needs_cmu
def test_import_motion_without_mesh_at_another_rate(scene):
    bpy.ops.articula.import_motion(filepath=str(CMU_AMC), asf_filepath=str(CMU_ASF), with_mesh=False,
                                   amc_fps=60.0, units="inch")
    assert [o.type for o in scene.objects] == ["ARMATURE"]
    assert scene.render.fps / scene.render.fps_base == pytest.approx(60.0)


def test_find_asf_beside_the_amc(tmp_path):
    from addon.body.motion_io import find_asf

    amc = tmp_path / "13_30.amc"
    amc.write_text("")
    assert find_asf(amc) is None
    (tmp_path / "other.asf").write_text("")
    assert find_asf(amc) == tmp_path / "other.asf"  # the folder's only ASF
    (tmp_path / "13.asf").write_text("")
    assert find_asf(amc) == tmp_path / "13.asf"  # the CMU subject's
    (tmp_path / "13_30.asf").write_text("")
    assert find_asf(amc) == tmp_path / "13_30.asf"


def test_amc_without_a_skeleton_is_refused(scene, tmp_path):
    amc = tmp_path / "lonely.amc"
    amc.write_text(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\n")
    with pytest.raises(RuntimeError, match="ASF skeleton"):
        bpy.ops.articula.import_motion(filepath=str(amc))
    assert len(bpy.data.objects) == 0


@pytest.mark.parametrize("name, text, needle", [
    ("broken.bvh", "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n", "broken.bvh"),
    ("chain.bvh", None, "its skeleton is not a human one"),  # a valid BVH that is not a body
    ("motion.fbx", "", "unknown motion file type"),
])
def test_bad_motion_file_is_cancelled_and_adds_nothing(scene, tmp_path, name, text, needle):
    bpy.ops.articula.add_default_body()
    before = (object_names(), data_counts(), scene.frame_end)
    if text is None:
        path = FIXTURES / "motion" / name
    else:
        path = tmp_path / name
        path.write_text(text)
    with pytest.raises(RuntimeError, match=needle):
        bpy.ops.articula.import_motion(filepath=str(path))
    assert (object_names(), data_counts(), scene.frame_end) == before


# ---------------------------------------------------------------- calibration


def test_import_calibration_creates_the_files_cameras(scene):
    path = CALIBRATION / "rig.yml"
    expected = read_calibration(path)
    assert bpy.ops.articula.import_calibration(filepath=str(path)) == {"FINISHED"}
    cameras = sorted(o.name for o in scene.objects if o.type == "CAMERA")
    assert len(cameras) == len(expected) and cameras == sorted(c.name for c in expected)
    assert scene.camera is not None


def test_import_calibration_easymocap_folder_with_explicit_format(scene):
    folder = CALIBRATION / "easymocap"
    expected = read_calibration(folder, format="easymocap", units="m")
    bpy.ops.articula.import_calibration(filepath=str(folder) + "/", format="easymocap", units="m")
    assert sorted(o.name for o in scene.objects if o.type == "CAMERA") == sorted(c.name for c in expected)


@pytest.mark.parametrize("source, format", [("Calib.toml", "pose2sim"), ("rig.yml", "opencv-yaml"),
                                            ("rig.yml", "qualisys")])
def test_export_calibration_reads_back_equal(scene, tmp_path, source, format):
    original = read_calibration(CALIBRATION / source)
    bpy.ops.articula.import_calibration(filepath=str(CALIBRATION / source))
    target = tmp_path / f"out{operators.CALIBRATION_EXTENSIONS[format]}"
    assert bpy.ops.articula.export_calibration(filepath=str(target), format=format) == {"FINISHED"}
    assert_rigs_equal(read_calibration(target, format=format), original)


def test_export_calibration_selected_only(scene, tmp_path):
    bpy.ops.articula.import_calibration(filepath=str(CALIBRATION / "Calib.toml"))
    original = read_calibration(CALIBRATION / "Calib.toml")
    picked = original[1].name
    for obj in scene.objects:
        obj.select_set(obj.name == picked)
    target = tmp_path / "one.toml"
    bpy.ops.articula.export_calibration(filepath=str(target), format="pose2sim", selected_only=True)
    back = read_calibration(target)
    assert [c.name for c in back] == [picked]


def test_export_calibration_errors_write_nothing(scene, tmp_path):
    target = tmp_path / "none.toml"
    with pytest.raises(RuntimeError, match="no cameras"):
        bpy.ops.articula.export_calibration(filepath=str(target), format="pose2sim")
    bpy.ops.articula.import_calibration(filepath=str(CALIBRATION / "rig.yml"))  # k3 != 0
    with pytest.raises(RuntimeError, match="k3"):
        bpy.ops.articula.export_calibration(filepath=str(target), format="pose2sim")
    for obj in scene.objects:
        obj.select_set(False)
    with pytest.raises(RuntimeError, match="none selected"):
        bpy.ops.articula.export_calibration(filepath=str(target), format="opencv-yaml", selected_only=True)
    assert list(tmp_path.iterdir()) == []


def test_bad_calibration_file_is_cancelled_and_adds_nothing(scene, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[cam01]\nname = \"cam01\"\nsize = [1920, 1080]\n")
    before = (object_names(), data_counts())
    with pytest.raises(RuntimeError, match="bad.toml"):
        bpy.ops.articula.import_calibration(filepath=str(bad))
    with pytest.raises(RuntimeError, match="not found"):
        bpy.ops.articula.import_calibration(filepath=str(tmp_path / "missing.yml"))
    assert (object_names(), data_counts()) == before


@pytest.mark.parametrize("path, format, expected", [
    ("/x/rig.yml", "pose2sim", "/x/rig.toml"),
    ("/x/rig.toml", "qualisys", "/x/rig.qca.txt"),
    ("/x/rig.qca.txt", "opencv-json", "/x/rig.json"),
    ("/x/rig.yaml", "anipose", "/x/rig.toml"),
    ("/x/rig", "opencv-yaml", "/x/rig.yml"),
    ("/x/", "opencv-yaml", "/x/"),
])
def test_export_file_name_follows_the_format(path, format, expected):
    assert operators.calibration_filepath(path, format) == expected


def test_calibration_lists_are_the_format_registry():
    assert [item[0] for item in operators._FORMAT_ITEMS] == list(FORMATS)
    assert [item[1] for item in operators._FORMAT_ITEMS] == [f.label for f in FORMATS.values()]
    assert [item[0] for item in operators.CALIBRATION_UNITS] == ["AUTO", *UNITS]
    assert set(operators._CALIBRATION_GLOB.split(";")) == {p for f in FORMATS.values() for p in f.patterns}


def test_summary_of_an_unreadable_skeleton(scene):
    bpy.ops.articula.add_default_body(with_mesh=False)
    arm = bpy.context.active_object
    arm[blender_armature.SKELETON_PROP] = json.dumps({"joints": "nonsense"})
    assert panels.armature_summary(arm) == f"{arm.name}: ? DOFs, 15 bones"


# ---------------------------------------------------------------- motion: BVH written by write_bvh


def test_import_motion_bvh_keeps_frames_rate_and_subject_size(scene, tmp_path):
    from addon.body.motion_io import write_bvh
    from addon.body.procedural import walk

    skeleton = default_skeleton()
    lengths = skeleton.default_lengths * 1.1
    poses = walk(skeleton, frames=40, fps=25.0, speed=1.0, heading=0.0, bone_lengths=lengths)
    path = write_bvh(tmp_path / "walk.bvh", skeleton, poses, bone_lengths=lengths, fps=25.0, units="cm")
    assert bpy.ops.articula.import_motion(filepath=str(path), units="cm") == {"FINISHED"}
    arm = scene.objects["walk"]
    assert len(arm.data.bones) == 15 and arm.animation_data.action is not None
    assert (scene.frame_start, scene.frame_end) == (1, 40)
    assert scene.render.fps / scene.render.fps_base == pytest.approx(25.0)
    _, imported = blender_armature.body_model_from_armature(arm)
    np.testing.assert_allclose(imported, lengths, atol=1e-4)
    scene.frame_set(20)
    np.testing.assert_allclose(blender_armature.read_pose(arm)[:3], poses[19, :3], atol=1e-3)


# ---------------------------------------------------------------- Track: runs headless, a stop changes nothing


def tracking_scene(scene, folder, frames=4):
    """Three 160×120 cameras with capsule silhouettes of a walk in ``folder``, an armature at its first
    pose carrying an earlier action, a timeline marker and an NLA track: everything a stop must keep."""
    import cv2

    from addon.blender import cameras, timeline
    from addon.body.cameras import default_ring
    from addon.body.intervals import Interval
    from addon.body.procedural import walk
    from addon.tracking.render import CapsuleRenderer

    skeleton = default_skeleton()
    rig = default_ring(3, width=160, height_px=120)
    truth = walk(skeleton, frames=frames, fps=30)
    masks = CapsuleRenderer(skeleton, rig)(truth, skeleton.default_lengths)
    for c, name in enumerate(rig.names):
        (folder / name).mkdir(parents=True)
        for t in range(frames):
            cv2.imwrite(str(folder / name / f"{t + 1:06d}.png"), masks[t, c].astype(np.uint8) * 255)
    cameras.create_rig(scene, rig)
    arm = blender_armature.create_armature(skeleton, name="Subject", collection=scene.collection)
    blender_armature.bake_poses(arm, truth, frame_start=1, action_name="earlier motion")
    timeline.write_markers(scene, [Interval("walk", 0, frames)], prefix="action:")
    timeline.write_nla_strips(arm, [Interval("walk", 0, frames)], "earlier strips")
    scene.frame_start, scene.frame_end = 1, frames
    scene.frame_set(1)
    bpy.context.view_layer.objects.active = arm
    return arm, truth


def scene_state(scene):
    """Everything a cancelled operator must leave as it was: objects, actions with every key, markers,
    NLA tracks and strips, active actions, custom properties of objects and pose bones, bone colours."""
    def keys(action):
        curves = [c for layer in action.layers for strip in layer.strips for bag in strip.channelbags
                  for c in bag.fcurves]
        return sorted((c.data_path, c.array_index, tuple(round(v, 6) for k in c.keyframe_points for v in k.co))
                      for c in curves)

    objects = {}
    for obj in bpy.data.objects:
        data = obj.animation_data
        objects[obj.name] = {
            "type": obj.type, "props": {k: str(v) for k, v in obj.items()},
            "action": data.action.name if data and data.action else None,
            "nla": [(t.name, [(s.name, s.frame_start, s.frame_end) for s in t.strips]) for t in data.nla_tracks]
            if data else [],
            "bones": {b.name: (dict(b.items()), b.color.palette) for b in obj.pose.bones}
            if obj.pose else {}}
    return {"objects": objects, "actions": {a.name: keys(a) for a in bpy.data.actions},
            "markers": sorted((m.name, m.frame) for m in scene.timeline_markers),
            "frames": (scene.frame_start, scene.frame_end, scene.frame_current)}


def baked_error_mm(scene, arm, truth):
    """Mean joint error (mm) of the armature's baked frames 1… against the true poses."""
    skeleton = default_skeleton()
    tracked = []
    for frame in range(1, len(truth) + 1):
        scene.frame_set(frame)
        tracked.append(blender_armature.read_pose(arm))
    return 1000 * np.linalg.norm(skeleton.joint_positions(np.array(tracked)) - skeleton.joint_positions(truth),
                                 axis=-1).mean()


def test_track_operator_runs_synchronously_in_background(scene, tmp_path):
    arm, truth = tracking_scene(scene, tmp_path / "sil")
    assert bpy.ops.articula.track(silhouettes=str(tmp_path / "sil"), preset="HPF", evaluations=150,
                                  output=str(tmp_path / "out")) == {"FINISHED"}
    assert arm.animation_data.action.name == "Subject track"
    assert baked_error_mm(scene, arm, truth) < 80.0
    assert {b.color.palette for b in arm.pose.bones} == {"CUSTOM"}  # the scene's display is on by default
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["frames"] == 4
    assert ("action:walk", 1) in [(m.name, m.frame) for m in scene.timeline_markers]


def test_track_operator_fuses_a_keypoint_file_and_names_a_wrong_one(scene, tmp_path):
    from addon.body.cameras import default_ring
    from addon.tracking.keypoint_io import save_keypoints
    from addon.tracking.keypoints import simulate_keypoints, skeleton_keypoints

    arm, truth = tracking_scene(scene, tmp_path / "sil")
    skeleton = default_skeleton()
    rig = default_ring(3, width=160, height_px=120)
    simulated = simulate_keypoints(skeleton_keypoints(skeleton, skeleton.joint_positions(truth)), rig, seed=2)
    sizes = [[c.width, c.height] for c in rig]
    save_keypoints(tmp_path / "keypoints.npz", simulated.pixels, simulated.confidences, rig.names, sizes)
    save_keypoints(tmp_path / "others.npz", simulated.pixels, simulated.confidences, ["a", "b", "c"], sizes)
    options = {"silhouettes": str(tmp_path / "sil"), "preset": "HPF", "evaluations": 150}
    with pytest.raises(RuntimeError, match="others.npz"):
        bpy.ops.articula.track(keypoints=str(tmp_path / "others.npz"), output=str(tmp_path / "bad"), **options)
    assert arm.animation_data.action.name == "earlier motion"  # refused before anything changed
    assert bpy.ops.articula.track(keypoints=str(tmp_path / "keypoints.npz"), output=str(tmp_path / "out"),
                                  **options) == {"FINISHED"}
    assert baked_error_mm(scene, arm, truth) < 60.0


@pytest.mark.slow
def test_a_stopped_track_leaves_the_scene_unchanged_and_resumes(scene, tmp_path, monkeypatch):
    """The operator's own worker, stopped after its second frame (as Esc does in the GUI)."""
    from addon.ui import tracking as ui_tracking

    tracking_scene(scene, tmp_path / "sil")
    before = scene_state(scene)
    stopped_after = []

    class StoppedJob(ui_tracking.TrackJob):
        def run(self, progress=None, should_stop=None):
            done = []

            def count(frames, total, result):
                done.append(frames)
                progress(frames, total, result)

            result = super().run(progress=count, should_stop=lambda: len(done) >= 2 or should_stop())
            stopped_after.append(result.frames)
            return result

    monkeypatch.setattr(ui_tracking, "TrackJob", StoppedJob)
    options = {"silhouettes": str(tmp_path / "sil"), "preset": "HPF", "evaluations": 150, "output": str(tmp_path / "out")}
    assert bpy.ops.articula.track(**options) == {"CANCELLED"}
    assert stopped_after == [2]
    assert scene_state(scene) == before
    assert (tmp_path / "out" / "checkpoint.npz").exists() and not (tmp_path / "out" / "summary.json").exists()

    monkeypatch.setattr(ui_tracking, "TrackJob", ui_tracking.TrackJob.__mro__[1])
    assert bpy.ops.articula.track(**options) == {"FINISHED"}  # resumes from frame 3
    resumed = (tmp_path / "out" / "joints.csv").read_text()
    options["output"] = str(tmp_path / "uninterrupted")
    arm = bpy.context.active_object
    arm.animation_data.action = bpy.data.actions["earlier motion"]
    scene.frame_set(1)
    assert bpy.ops.articula.track(**options) == {"FINISHED"}
    assert (tmp_path / "uninterrupted" / "joints.csv").read_text() == resumed


def test_track_without_cameras_reports_an_error_and_adds_nothing(scene, tmp_path):
    bpy.ops.articula.add_default_body(with_mesh=False)
    before = scene_state(scene)
    with pytest.raises(RuntimeError, match="camera"):
        bpy.ops.articula.track(output=str(tmp_path / "out"))
    assert scene_state(scene) == before


# ---------------------------------------------------------------- Track panel: uncertainty display, review list


def draw_track_panel(context):
    log = []
    panel = type("Panel", (), {"layout": FakeLayout(log)})()
    addon.ui.tracking.ARTICULA_PT_track.draw(panel, context)
    return log


def test_panel_lists_flagged_frames_and_buttons_jump_there(scene):
    from addon.blender.tracking import bake_track
    from addon.body.procedural import walk
    from addon.tracking.track import TrackResult

    skeleton = default_skeleton()
    poses = walk(skeleton, frames=6, fps=30)
    observed = np.array([1, 1, 0, 1, 1, 1], dtype=bool)
    mirrored = np.array([0, 0, 0, 0.5, 0, 0.3])
    result = TrackResult(poses, skeleton.joint_positions(poses), np.full((6, skeleton.n_joints), 30.0),
                         np.full((6, 7), 0.3), np.ones((6, 7)), np.full(6, 10), np.zeros(6), observed, mirrored,
                         skeleton.default_lengths, 6)
    bpy.ops.articula.add_default_body(with_mesh=False)
    arm = bpy.context.active_object
    bake_track(arm, result, frame_start=1)
    log = draw_track_panel(bpy.context)
    assert ("label", "3 frames flagged for review") in log
    assert ("prop", "show") in log and ("prop", "high_mm") in log
    jumps = [(entry[2], entry[3].frame) for entry in log if entry[:2] == ("operator", "articula.jump_to_frame")]
    assert jumps == [("Frame 3: no foreground in any view", 3), ("Frame 4: left/right ambiguity", 4),
                     ("Frame 6: left/right ambiguity", 6)]
    for _, frame in jumps:
        assert bpy.ops.articula.jump_to_frame(frame=frame) == {"FINISHED"}
        assert scene.frame_current == frame
    scene.frame_set(1)
    visited = []
    while bpy.ops.articula.next_flagged_frame() == {"FINISHED"}:
        visited.append(scene.frame_current)
    assert visited == [3, 4, 6]
    assert bpy.ops.articula.next_flagged_frame(previous=True) == {"FINISHED"} and scene.frame_current == 4

    # the scene's display settings re-colour (or clear) the tracked armatures
    settings = scene.articula_uncertainty
    settings.show = False
    assert {b.color.palette for b in arm.pose.bones} == {"DEFAULT"}
    settings.show = True
    settings.low_mm, settings.high_mm = 0.0, 30.0
    assert {b.color.palette for b in arm.pose.bones} == {"CUSTOM"}
    np.testing.assert_allclose(arm.pose.bones["lelbow"].color.custom.normal, (1.0, 0.1, 0.05), atol=1.5 / 255)

    untracked = draw_track_panel(type("Context", (), {"scene": scene, "active_object": None})())
    assert not any(entry[0] == "operator" and entry[1] not in ("articula.track", "articula.prepare_silhouettes")
                   for entry in untracked)


# ---------------------------------------------------------------- the README's GUI path, button by button


@pytest.mark.slow
def test_gui_path_from_a_synthetic_take_to_an_annotated_blend(scene, tmp_path):
    """Setup → Add Synthetic Take; Track; Train Actions in 'Training take'; Recognise Actions; Segment Behaviours;
    save — then the reopened file carries the track, its colours and review flags, actions and behaviours."""
    from addon.blender.recognition import TRACK_NAME as ACTIONS_TRACK
    from addon.blender.segmentation import NLA_TRACK as BEHAVIOURS_TRACK
    from addon.blender.tracking import review_list

    take = tmp_path / "take"
    assert bpy.ops.articula.add_synthetic_take(directory=str(take), frames=60, cameras=2, width=160,
                                               height=120) == {"FINISHED"}
    body = bpy.context.active_object
    assert body.name == "Articula Body" and (scene.frame_start, scene.frame_end) == (1, 60)
    assert sorted(o.name for o in scene.objects if o.type == "CAMERA") == ["cam_0", "cam_1"]
    assert bpy.ops.articula.track(preset="HPF", evaluations=60, output=str(tmp_path / "track")) == {"FINISHED"}
    assert body.animation_data.action.name == "Articula Body track"

    window, training = bpy.context.window, bpy.data.scenes["Training take"]
    window.scene = training
    bpy.context.view_layer.objects.active = training.objects["Training Body"]
    model = tmp_path / "actions.npz"
    assert bpy.ops.articula.train_actions(filepath=str(model), trees=4, patch_length=9) == {"FINISHED"}
    window.scene = scene
    bpy.context.view_layer.objects.active = body
    assert bpy.ops.articula.recognise_actions(filepath=str(model)) == {"FINISHED"}
    assert bpy.ops.articula.segment_behaviours(min_seconds=0.5) == {"FINISHED"}
    flagged = review_list(body)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "annotated.blend"))

    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "annotated.blend"))
    scene = bpy.data.scenes["Scene"]
    body = scene.objects["Articula Body"]
    names = [m.name for m in scene.timeline_markers]
    assert any(n.startswith("action:") for n in names) and any(n.startswith("Behaviour ") for n in names)
    assert {ACTIONS_TRACK, BEHAVIOURS_TRACK} <= {t.name for t in body.animation_data.nla_tracks}
    assert {b.color.palette for b in body.pose.bones} == {"CUSTOM"} and review_list(body) == flagged
    assert "ground truth" in bpy.data.actions  # the synthetic take's truth is kept beside the track


def test_attach_footage_to_the_scenes_cameras(scene, tmp_path):
    from addon.blender.footage import FOOTAGE_PROPERTY

    take = tmp_path / "take"
    assert bpy.ops.articula.add_synthetic_take(directory=str(take), frames=5, cameras=2, width=64, height=48,
                                               training_take=False) == {"FINISHED"}
    assert list(bpy.data.scenes.keys()) == ["Scene"]
    before = (object_names(), data_counts())
    with pytest.raises(RuntimeError, match="no folder <camera>/composite/"):
        bpy.ops.articula.attach_footage(directory=str(tmp_path))
    assert (object_names(), data_counts()) == before
    assert bpy.ops.articula.attach_footage(directory=str(take), kind="silhouette") == {"FINISHED"}
    camera = scene.objects["cam_1"]
    assert camera[FOOTAGE_PROPERTY] == str((take / "cam_1" / "silhouette").resolve())
    assert camera.data.background_images[-1].clip.name == "cam_1 silhouette"
    assert len(bpy.data.movieclips) == 4


# ---------------------------------------------------------------- Recognise, Segment: cancellable jobs


def stopping_after(job_class, checks):
    """``job_class`` whose run is stopped from its ``checks``-th ``should_stop`` call on (as Esc does)."""
    class Stopped(job_class):
        def run(self, progress=None, should_stop=None):
            calls = []

            def stop():
                calls.append(1)
                return len(calls) >= checks or should_stop()

            return super().run(progress=progress, should_stop=stop)

    return Stopped


@pytest.fixture
def labelled_motion(scene, tmp_path):
    """An armature with a labelled wave/crouch take, a recogniser trained on it, an earlier marker."""
    from addon.blender import recognition, timeline
    from addon.body.intervals import Interval, intervals_from_labels
    from addon.body.procedural import sequence

    skeleton = default_skeleton()
    poses, labels = sequence(skeleton, [("wave", 60), ("crouch", 60), ("wave", 60)], fps=30.0,
                             rng=np.random.default_rng(0))
    arm = blender_armature.create_armature(skeleton, name="Performer", collection=scene.collection)
    blender_armature.bake_poses(arm, poses, frame_start=1, action_name="take")
    scene.frame_start, scene.frame_end, scene.render.fps = 1, len(poses), 30
    timeline.write_markers(scene, intervals_from_labels(labels), frame_start=1, prefix="action:")
    model = tmp_path / "actions.npz"
    recognition.train_from_timeline(scene, arm, model, trees=4, patch_length=9)
    for marker in list(scene.timeline_markers):
        scene.timeline_markers.remove(marker)
    timeline.write_markers(scene, [Interval("earlier", 0, 10)], prefix="note:")
    scene.frame_set(7)
    bpy.context.view_layer.objects.active = arm
    return arm, model


@pytest.mark.slow
def test_a_stopped_recognition_leaves_the_scene_unchanged(labelled_motion, monkeypatch):
    from addon.blender import recognition

    scene = bpy.context.scene
    _, model = labelled_motion
    before = scene_state(scene)
    job = recognition.RecogniseJob
    monkeypatch.setattr(recognition, "RecogniseJob", stopping_after(job, 2))  # after the labelling, before writing
    assert bpy.ops.articula.recognise_actions(filepath=str(model)) == {"CANCELLED"}
    assert scene_state(scene) == before
    monkeypatch.setattr(recognition, "RecogniseJob", job)
    assert bpy.ops.articula.recognise_actions(filepath=str(model)) == {"FINISHED"}
    assert any(m.name.startswith("action:") for m in scene.timeline_markers)


@pytest.mark.slow
def test_a_stopped_segmentation_leaves_the_scene_unchanged(labelled_motion, monkeypatch):
    from addon.ui import segmentation as ui_segmentation

    scene = bpy.context.scene
    before = scene_state(scene)
    job = ui_segmentation.SegmentJob
    monkeypatch.setattr(ui_segmentation, "SegmentJob", stopping_after(job, 2))  # after the first HDP pair
    assert bpy.ops.articula.segment_behaviours(seeds=1, min_seconds=0.5) == {"CANCELLED"}
    assert scene_state(scene) == before
    assert not (scene.sequence_editor and len(scene.sequence_editor.strips))  # no colour strips
    monkeypatch.setattr(ui_segmentation, "SegmentJob", job)
    assert bpy.ops.articula.segment_behaviours(seeds=1, min_seconds=0.5) == {"FINISHED"}
    assert any(m.name.startswith("Behaviour ") for m in scene.timeline_markers)
