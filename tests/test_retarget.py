"""Retargeting: write_bvh → read_bvh → retarget round trips, other naming styles, CMU captures, bad input."""

import re
from pathlib import Path

import numpy as np
import pytest

from addon.body.errors import InputError
from addon.body.motion_io import read_asf_amc, read_bvh, write_bvh
from addon.body.procedural import walk
from addon.body.retarget import retarget
from addon.body.skeleton import JointSpec, Skeleton, default_skeleton
from conftest import SHARED_DATA as SHARED

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "motion"
CMU_ASF = SHARED / "cmu_asf" / "13.asf"
CMU_AMC = sorted((SHARED / "mocap6" / "amc").glob("*.amc"))

SKELETON = default_skeleton()

LEFT_RIGHT = {"l": "Left", "r": "Right"}
MIXAMO = {"pelvis": "mixamorig:Hips", "spine": "mixamorig:Spine", "neck": "mixamorig:Neck",
          **{f"{s}{joint}": f"mixamorig:{side}{name}" for s, side in LEFT_RIGHT.items()
             for joint, name in (("shoulder", "Arm"), ("elbow", "ForeArm"), ("wrist", "Hand"),
                                 ("hip", "UpLeg"), ("knee", "Leg"), ("ankle", "Foot"))}}
# CMU BVH (cgspeed): the head and toes are joints with their own End Site (here at the same place)
CMU_BVH = {"pelvis": "Hips", "spine": "LowerBack", "neck": "Neck", "head_top": "Head",
           **{f"{s}{joint}": f"{side}{name}" for s, side in LEFT_RIGHT.items()
              for joint, name in (("shoulder", "Arm"), ("elbow", "ForeArm"), ("wrist", "Hand"),
                                  ("hip", "UpLeg"), ("knee", "Leg"), ("ankle", "Foot"), ("toe", "ToeBase"))}}


def random_poses(n, seed=0):
    """Valid random poses, spread 0.7, each at a random place in a 4 m box."""
    rng = np.random.default_rng(seed)
    poses = SKELETON.sample_poses(n, rng, spread=0.7)
    poses[:, :3] = rng.uniform([-2, -2, 0.5], [2, 2, 1.5], size=(n, 3))
    return poses


def round_trip(tmp_path, poses, bone_lengths=None, skeleton=SKELETON, names=None):
    """Write, optionally rename joints in the text, read back and retarget onto the body model."""
    path = tmp_path / "motion.bvh"
    write_bvh(path, skeleton, poses, bone_lengths=bone_lengths, fps=60.0)
    if names:
        text = path.read_text()
        text = re.sub(r"^(\s*(?:ROOT|JOINT)) (\S+)$", lambda m: f"{m[1]} {names.get(m[2], m[2])}", text,
                      flags=re.MULTILINE)
        path.write_text(text)
    return retarget(read_bvh(path), SKELETON)


def with_tips(skeleton, leaves):
    """The skeleton with a zero-length end joint below each named leaf (same pose vectors)."""
    tips = [JointSpec(f"{leaf}_tip", leaf, (0.0, 0.0, 0.0)) for leaf in leaves]
    return Skeleton(list(skeleton.specs) + tips, skeleton.spheres, skeleton.collision_pairs,
                    skeleton.mirror_pairs, skeleton.effectors)


def assert_same_motion(result, poses, bone_lengths=None):
    truth = SKELETON.joint_positions(poses, bone_lengths)
    fitted = result.skeleton.joint_positions(result.poses)
    assert np.abs(result.joint_positions - truth).max() < 1e-5
    assert np.linalg.norm(fitted - truth, axis=-1).max() < 1e-3  # measured: 0.0008 mm
    assert np.abs(result.poses - poses).max() < 1e-5  # radians and metres; measured 5e-7
    expected = SKELETON.default_lengths if bone_lengths is None else bone_lengths
    np.testing.assert_allclose(result.bone_lengths, expected, atol=1e-6)
    assert result.fit_error.max() < 1e-5


def test_walk_round_trip(tmp_path):
    poses = walk(SKELETON, frames=60)
    result = round_trip(tmp_path, poses)
    assert_same_motion(result, poses)
    assert result.fps == 60.0
    names = SKELETON.joint_names
    assert result.mapping == {name: name if SKELETON.children[j] else f"{names[SKELETON.parents[j]]}_end"
                              for j, name in enumerate(names)}


@pytest.mark.parametrize("scale", [1.0, 1.1])
def test_random_poses_round_trip(tmp_path, scale):
    poses = random_poses(150)
    lengths = SKELETON.default_lengths * scale
    result = round_trip(tmp_path, poses, bone_lengths=lengths)
    assert_same_motion(result, poses, lengths)
    height = result.skeleton.rest_positions()[:, 2]
    assert height.max() - height.min() == pytest.approx(1.72 * scale)  # head top to toe


def test_written_bvh_is_standard(tmp_path):
    path = write_bvh(tmp_path / "walk.bvh", SKELETON, walk(SKELETON, frames=5), fps=30.0, units="cm")
    text = path.read_text()
    assert text.startswith("HIERARCHY\nROOT pelvis\n")
    assert text.count("CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation") == 1
    assert text.count("CHANNELS 3 Zrotation Xrotation Yrotation") == len(SKELETON.bone_joints) - 1
    assert text.count("End Site") == SKELETON.n_joints - len(SKELETON.bone_joints)
    assert "Frames: 5\nFrame Time: 0.03333333333\n" in text
    assert "JOINT spine\n  {\n    OFFSET 0.000000 10.000000 0.000000\n" in text  # 0.10 m up (Z-up → Y)
    assert "JOINT lhip\n  {\n    OFFSET 9.000000 -6.000000 0.000000\n" in text
    frames = text.split("Frame Time:")[1].strip().splitlines()[1:]
    assert [len(row.split()) for row in frames] == [6 + 3 * (len(SKELETON.bone_joints) - 1)] * 5
    assert not list(tmp_path.glob(".walk*"))  # no temporary file left
    motion = read_bvh(path)
    rest = motion.rest_positions()
    assert rest[:, 2].max() - rest[:, 2].min() == pytest.approx(1.72)


def test_write_bvh_rejects_bad_arguments(tmp_path):
    with pytest.raises(InputError, match="units"):
        write_bvh(tmp_path / "a.bvh", SKELETON, SKELETON.rest_pose(), units="feet")
    with pytest.raises(InputError, match="fps"):
        write_bvh(tmp_path / "a.bvh", SKELETON, SKELETON.rest_pose(), fps=0)
    with pytest.raises(InputError, match="pose vectors must have"):
        write_bvh(tmp_path / "a.bvh", SKELETON, np.zeros(5))
    assert not (tmp_path / "a.bvh").exists()


@pytest.mark.parametrize("style, names, tips", [
    ("mixamo", MIXAMO, ()),
    ("cmu-lowerback", CMU_BVH, ("head_top", "ltoe", "rtoe")),
    ("cmu-spine", {**CMU_BVH, "spine": "Spine"}, ("head_top", "ltoe", "rtoe")),
])
def test_other_naming_styles_map_the_same(tmp_path, style, names, tips):
    poses = random_poses(40, seed=1)
    result = round_trip(tmp_path, poses, skeleton=with_tips(SKELETON, tips), names=names)
    assert_same_motion(result, poses)
    for joint, name in names.items():
        # a head top matches the head's End Site first ("Head_end"), which is where it is
        assert result.mapping[joint] == (name + "_end" if joint == "head_top" else name), joint
    if style == "mixamo":
        assert result.mapping["lhand"] == "mixamorig:LeftHand_end"
        assert result.mapping["head_top"] == "mixamorig:Neck_end"


needs_shared = pytest.mark.shared_data("cmu_asf/13.asf", "mocap6/amc")


@pytest.fixture(scope="module", params=CMU_AMC, ids=lambda path: path.stem)
def cmu(request):
    return retarget(read_asf_amc(CMU_ASF, request.param), SKELETON)


@pytest.mark.slow
@needs_shared
def test_cmu_capture_fits(cmu):
    fit = dict(zip(SKELETON.joint_names, 1000 * cmu.fit_error))
    assert set(cmu.mapping) == set(SKELETON.joint_names)
    assert cmu.mapping["lhip"] == "lfemur" and cmu.mapping["rshoulder"] == "rhumerus"
    legs = [f"{s}{j}" for s in "lr" for j in ("hip", "knee", "ankle")]
    arms = [f"{s}{j}" for s in "lr" for j in ("shoulder", "elbow", "wrist", "hand")]
    assert max(fit[j] for j in legs) < 2.0
    assert max(fit[j] for j in arms) < 25.0  # the neck at its base (lowerneck): measured 7–17 mm (26–49 at upperneck)
    assert 1000 * cmu.fit_error.mean() < 12.0  # measured 6.0–9.1 mm (14–22 at upperneck)
    first = cmu.skeleton.joint_positions(cmu.poses[:1])[0]
    assert 1000 * np.linalg.norm(first - cmu.joint_positions[0], axis=-1).mean() < 15.0  # issue 18: measured 2.3–6.6
    inside = ((cmu.poses >= SKELETON.lower) & (cmu.poses <= SKELETON.upper)).mean(axis=0)
    assert inside.min() >= 0.95, SKELETON.dof_names[int(inside.argmin())]
    height = cmu.skeleton.rest_positions()[:, 2]
    assert 1.5 < height.max() - height.min() < 2.0


def test_unmatched_joints_name_the_joints_and_file():
    with pytest.raises(InputError) as error:
        retarget(read_bvh(FIXTURES / "chain.bvh"), SKELETON)
    message = str(error.value)
    assert "chain.bvh" in message
    assert "no joint matches neck, head_top, lshoulder" in message
    assert "'Hips', 'Spine', 'Arm'" in message


def test_wrong_unit_is_reported(tmp_path):
    path = write_bvh(tmp_path / "metres.bvh", SKELETON, walk(SKELETON, frames=3))
    assert retarget(read_bvh(path), SKELETON).skeleton is not None
    with pytest.raises(InputError, match=r"metres\.bvh, units: .*0\.00 m tall.*unit"):
        retarget(read_bvh(path, units="mm"), SKELETON)


def test_a_rig_with_its_lumbar_joint_behind_the_hip_centre_keeps_an_upright_pelvis(tmp_path):
    """A character rig (MakeHuman's) puts its lumbar joint behind and above the hip centre: aligned to
    that joint, the pelvis leaned 29° and the spine bent back beyond its limit to compensate."""
    offsets = np.array([s.offset for s in SKELETON.specs], dtype=float)
    spine = SKELETON.joint_index["spine"]
    length = np.linalg.norm(offsets[spine])
    offsets[spine] = length * np.array([0.0, -np.sin(np.radians(35)), np.cos(np.radians(35))])  # 35° back
    rig = SKELETON.with_offsets(offsets)
    poses = walk(rig, frames=4, fps=30)
    path = tmp_path / "character.bvh"
    write_bvh(path, rig, poses)
    motion = retarget(read_bvh(path), SKELETON)
    assert motion.fit_error.max() < 1e-3  # the character's joints, exactly
    tilt = np.degrees(np.abs(motion.poses[:, 3:6] - poses[:, 3:6]).max())
    assert tilt < 1.0  # the pelvis turns as the character's does, not 35° leaned
    assert np.all((motion.poses >= motion.skeleton.lower - 1e-9) & (motion.poses <= motion.skeleton.upper + 1e-9))
