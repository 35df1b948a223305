"""BVH and ASF/AMC readers: hand-computed poses, tolerance of real files, CMU data, bad input."""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from addon.body.errors import InputError
from addon.body.motion_io import read_amc, read_asf, read_asf_amc, read_bvh, read_motion
from conftest import SHARED_DATA as SHARED

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "motion"
CMU_ASF = SHARED / "cmu_asf" / "13.asf"
CMU_AMC = sorted((SHARED / "mocap6" / "amc").glob("*.amc"))
Y_UP_TO_Z_UP = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])

# Hand-computed from chain.bvh (cm, Y-up), converted to metres, Z-up: (x, y, z) -> (x, -z, y).
CHAIN_POSITIONS = {
    # rest: Hips, Spine, Arm, Arm_end, Leg, Leg_end
    0: [[0, 0, 0.9], [0, 0, 1.0], [0.1, 0, 1.0], [0.3, 0, 1.0], [0, 0, 0.5], [0, 0, 0.1]],
    # Spine Zrotation 90 turns the arm from +x to +y (file), i.e. straight up
    1: [[0, 0, 0.9], [0, 0, 1.0], [0, 0, 1.1], [0, 0, 1.3], [0, 0, 0.5], [0, 0, 0.1]],
    # root moved to (5, 90, -10) and Yrotation 90; Arm's position channels (10, 0, 5) replace its offset
    2: [[0.05, 0.1, 0.9], [0.05, 0.1, 1.0], [0.1, 0.2, 1.0], [0.1, 0.4, 1.0], [0.05, 0.1, 0.5], [0.05, 0.1, 0.1]],
}


def chain_text(**replacements):
    text = (FIXTURES / "chain.bvh").read_text()
    for old, new in replacements.items():
        text = text.replace(old, new)
    return text


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


# ---------------------------------------------------------------- BVH


def test_bvh_hierarchy_and_hand_computed_positions():
    motion = read_bvh(FIXTURES / "chain.bvh")
    assert motion.joint_names == ["Hips", "Spine", "Arm", "Arm_end", "Leg", "Leg_end"]
    assert motion.parents.tolist() == [-1, 0, 1, 2, 0, 4]
    assert motion.frame_count == 4
    assert motion.fps == 30.0
    np.testing.assert_allclose(motion.offsets[1], [0, 0, 0.1])  # OFFSET 0 10 0 cm, Y-up
    np.testing.assert_allclose(motion.rest_rotations, np.broadcast_to(np.eye(3), (6, 3, 3)))
    positions = motion.world_positions()
    for frame, expected in CHAIN_POSITIONS.items():
        np.testing.assert_allclose(positions[frame], expected, atol=1e-12)
    np.testing.assert_allclose(motion.rest_positions(), CHAIN_POSITIONS[0], atol=1e-12)
    np.testing.assert_allclose(motion.root_positions[2], [0.05, 0.1, 0.9])


def test_bvh_rotation_order_is_intrinsic_in_listed_order():
    # Frame 3: Hips "Zrotation Xrotation Yrotation" = 90 90 0, so R = Rz(90) Rx(90): the leg
    # offset (0,-40,0) goes to (0,0,-40) (file), i.e. 0.4 m along +y in Z-up.  Rx Rz would give (40,0,0).
    positions = read_bvh(FIXTURES / "chain.bvh").world_positions()
    np.testing.assert_allclose(positions[3, 4], [0, 0.4, 0.9], atol=1e-12)
    np.testing.assert_allclose(positions[3, 5], [0, 0.8, 0.9], atol=1e-12)


def test_bvh_euler_orders_agree_with_scipy(tmp_path):
    angles = np.array([[30.0, -50.0, 70.0], [-120.0, 10.0, 45.0]])
    for order in ("ZXY", "XYZ", "YZX", "ZYX"):
        channels = " ".join(f"{axis}rotation" for axis in order)
        rows = "\n".join(" ".join(str(a) for a in row) for row in angles)
        path = write(tmp_path, f"{order}.bvh", f"HIERARCHY\nROOT A\n{{\nOFFSET 0 0 0\nCHANNELS 3 {channels}\n"
                     f"End Site\n{{\nOFFSET 0 1 0\n}}\n}}\nMOTION\nFrames: 2\nFrame Time: 0.01\n{rows}\n")
        motion = read_bvh(path, units="m")
        expected = Rotation.from_euler(order, angles, degrees=True).as_matrix()
        np.testing.assert_allclose(motion.local_rotations[:, 0], Y_UP_TO_Z_UP @ expected @ Y_UP_TO_Z_UP.T, atol=1e-12)


def test_crlf_tabs_variant_reads_the_same():
    plain = read_bvh(FIXTURES / "chain.bvh")
    messy = read_bvh(FIXTURES / "chain_crlf_tabs.bvh")
    assert b"\r\n\t" in (FIXTURES / "chain_crlf_tabs.bvh").read_bytes()
    assert messy.joint_names == plain.joint_names
    np.testing.assert_array_equal(messy.world_positions(), plain.world_positions())
    np.testing.assert_array_equal(messy.local_rotations, plain.local_rotations)


def test_bvh_radians_equal_degrees(tmp_path):
    lines = chain_text().splitlines()
    motion_start = lines.index("Frame Time: 0.0333333") + 1
    rotation_columns = [3, 4, 5, 6, 7, 8, 12, 13, 14, 15, 16, 17]
    for index in range(motion_start, len(lines)):
        values = [float(v) for v in lines[index].split()]
        for column in rotation_columns:
            values[column] = np.radians(values[column])
        lines[index] = " ".join(repr(v) for v in values)
    radians = read_bvh(write(tmp_path, "radians.bvh", "\n".join(lines)), angles="rad")
    np.testing.assert_allclose(radians.world_positions(), read_bvh(FIXTURES / "chain.bvh").world_positions(), atol=1e-12)


def test_bvh_units_auto_and_explicit():
    auto = read_bvh(FIXTURES / "chain.bvh").rest_positions()
    np.testing.assert_allclose(read_bvh(FIXTURES / "chain.bvh", units="cm").rest_positions(), auto)
    np.testing.assert_allclose(read_bvh(FIXTURES / "chain.bvh", units="m").rest_positions(), auto * 100)
    np.testing.assert_allclose(read_bvh(FIXTURES / "chain.bvh", units="mm").rest_positions(), auto / 10)
    np.testing.assert_allclose(read_bvh(FIXTURES / "chain.bvh", units="inch").rest_positions(), auto * 2.54)


def test_bvh_units_auto_detects_metres_and_millimetres(tmp_path):
    metres = read_bvh(write(tmp_path, "m.bvh", chain_text(**{"OFFSET 0 -40 0": "OFFSET 0 -0.4 0",
                                                             "OFFSET 0 10 0": "OFFSET 0 0.1 0",
                                                             "OFFSET 10 0 0": "OFFSET 0.1 0 0",
                                                             "OFFSET 20 0 0": "OFFSET 0.2 0 0"})))
    np.testing.assert_allclose(metres.offsets[4], [0, 0, -0.4])
    millimetres = read_bvh(write(tmp_path, "mm.bvh", chain_text(**{"OFFSET 0 -40 0": "OFFSET 0 -400 0"})))
    np.testing.assert_allclose(millimetres.offsets[4], [0, 0, -0.4])


def test_bvh_unknown_channels_are_skipped(tmp_path):
    text = chain_text(**{"CHANNELS 3 Zrotation Xrotation Yrotation\n    JOINT Arm":
                         "CHANNELS 4 Zrotation Xscale Xrotation Yrotation\n    JOINT Arm"})
    lines = text.splitlines()
    start = lines.index("Frame Time: 0.0333333") + 1
    for index in range(start, len(lines)):
        values = lines[index].split()
        lines[index] = " ".join(values[:7] + ["1.5"] + values[7:])
    motion = read_bvh(write(tmp_path, "scale.bvh", "\n".join(lines)))
    np.testing.assert_allclose(motion.world_positions()[1], CHAIN_POSITIONS[1], atol=1e-12)


@pytest.mark.slow
def test_rotations_from_rest_turn_rest_bones_into_posed_bones():
    for motion in (read_bvh(FIXTURES / "chain.bvh"), read_arm(), *([read_cmu(CMU_AMC[0])] if CMU_AMC else [])):
        rest = motion.rest_positions()
        posed = motion.world_positions()
        from_rest = motion.rotations_from_rest()
        for joint, parent in enumerate(motion.parents):
            if parent < 0 or not np.allclose(motion.local_translations[:, joint], motion.offsets[joint]):
                continue  # the root, and chain.bvh's Arm, whose position channels move it off its offset
            rest_bone = rest[joint] - rest[parent]
            posed_bone = posed[:, joint] - posed[:, parent]
            np.testing.assert_allclose(from_rest[:, parent] @ rest_bone, posed_bone, atol=1e-9)


# ---------------------------------------------------------------- ASF / AMC


def read_arm():
    return read_asf_amc(FIXTURES / "arm.asf", FIXTURES / "arm.amc", units="cm")


def test_asf_amc_hand_computed_positions():
    motion = read_arm()
    assert motion.joint_names == ["root", "spine", "upperarm", "forearm", "forearm_end"]
    assert motion.parents.tolist() == [-1, 0, 1, 2, 3]
    assert motion.frame_count == 5  # frames 1..5, frame 4 missing from the file
    assert motion.fps == 120.0
    positions = motion.world_positions()
    # ASF units: cm x 0.5, so a unit is 2 cm.  Bone lengths 10, 5, 4 -> 0.20, 0.10, 0.08 m.
    expected = {
        0: [[0.02, -0.06, 0.04], [0.02, -0.06, 0.04], [0.02, -0.06, 0.24], [0.12, -0.06, 0.24], [0.2, -0.06, 0.24]],
        # upperarm axis Rz(90): its rx turns about the file's +y (vertical), 90 deg sends +x to -z (file)
        1: [[0, 0, 0], [0, 0, 0], [0, 0, 0.2], [0, 0.1, 0.2], [0, 0.18, 0.2]],
        # root rz 90 lays the spine along -x; forearm rz 90 (about its own z = file z) turns it another 90
        2: [[0, 0, 0], [0, 0, 0], [-0.2, 0, 0], [-0.2, 0, 0.1], [-0.28, 0, 0.1]],
        # spine rx 90 tips the spine to +z (file) = -y here; forearm holds its rz 90 from frame 3
        4: [[0, 0, 0], [0, 0, 0], [0, -0.2, 0], [0.1, -0.2, 0], [0.1, -0.28, 0]],
    }
    for frame, joints in expected.items():
        np.testing.assert_allclose(positions[frame], joints, atol=1e-12)
    np.testing.assert_array_equal(positions[3], positions[2])  # missing frame 4 holds frame 3


def test_asf_radians_units(tmp_path):
    asf = (FIXTURES / "arm.asf").read_text().replace("angle deg", "angle rad")
    asf = asf.replace("axis 0 0 90 XYZ", f"axis 0 0 {np.pi / 2!r} XYZ").replace("length 0.5", "length 1.0")
    amc = (FIXTURES / "arm.amc").read_text().replace(":DEGREES\n", "")
    amc = amc.replace("upperarm 90", f"upperarm {np.pi / 2!r}").replace("forearm 90", f"forearm {np.pi / 2!r}")
    amc = amc.replace("root 0 0 0 0 0 90", f"root 0 0 0 0 0 {np.pi / 2!r}")
    amc = amc.replace("spine 90 0 0", f"spine {np.pi / 2!r} 0 0")
    motion = read_asf_amc(write(tmp_path, "r.asf", asf), write(tmp_path, "r.amc", amc), units="cm")
    np.testing.assert_allclose(motion.world_positions(), read_arm().world_positions() / 2, atol=1e-12)


def test_read_motion_dispatches_on_extension():
    assert read_motion(FIXTURES / "chain.bvh").joint_names[0] == "Hips"
    assert read_motion(FIXTURES / "arm.amc", FIXTURES / "arm.asf", units="cm").frame_count == 5
    with pytest.raises(InputError, match="needs its ASF"):
        read_motion(FIXTURES / "arm.amc")


needs_shared = pytest.mark.shared_data("cmu_asf/13.asf", "mocap6/amc")
CMU_FRAMES = {"13_29": 4592, "13_30": 2465, "13_31": 3017, "14_14": 4653, "14_20": 4644}


def read_cmu(amc_path):
    return read_amc(amc_path, read_asf(CMU_ASF))


@needs_shared
def test_cmu_subject_13_skeleton_scale():
    skeleton = read_asf(CMU_ASF)
    assert skeleton.metres_per_unit == pytest.approx(0.056444, rel=1e-4)  # CMU FAQ: (1/0.45) * 2.54/100
    assert skeleton.bone_length_metres("lfemur") + skeleton.bone_length_metres("ltibia") == pytest.approx(0.888, abs=1e-3)
    assert skeleton.bone_length_metres("rfemur") + skeleton.bone_length_metres("rtibia") == pytest.approx(0.882, abs=1e-3)
    motion = read_amc(CMU_AMC[0], skeleton)
    rest = motion.rest_positions()
    lowest = rest[:, 2].min()
    hip = motion.joint_index("lfemur")
    assert rest[hip, 2] - lowest == pytest.approx(0.876, abs=2e-3)  # hip joint above the toe tip, legs 20 deg apart
    assert rest[:, 2].max() - lowest == pytest.approx(1.628, abs=2e-3)
    assert rest[motion.joint_index("ltoes_end"), 1] < rest[hip, 1] - 0.1  # toes point forward: -y
    assert rest[hip, 0] > 0 > rest[motion.joint_index("rfemur"), 0]  # left is +x (facing -y, Z up)


@pytest.mark.slow
@needs_shared
@pytest.mark.parametrize("amc_path", CMU_AMC, ids=lambda path: path.stem)
def test_cmu_motion_sanity(amc_path):
    motion = read_cmu(amc_path)
    assert motion.frame_count == CMU_FRAMES[amc_path.stem]
    assert motion.fps == 120.0
    positions = motion.world_positions()
    bones = np.linalg.norm(positions[:, 1:] - positions[:, motion.parents[1:]], axis=-1)
    rest_bones = np.linalg.norm(motion.offsets[1:], axis=-1)
    np.testing.assert_allclose(bones, np.broadcast_to(rest_bones, bones.shape), atol=1e-9)
    names = motion.joint_names
    feet = positions[:, [names.index(n) for n in ("lfoot", "rfoot", "ltoes_end", "rtoes_end")], 2]
    lowest_foot = feet.min(axis=1)
    head = positions[:, names.index("head_end"), 2]
    root_height = np.median(positions[:, 0, 2])
    if amc_path.stem.startswith("13_"):  # the skeleton is subject 13's
        assert lowest_foot.min() > -0.03
        assert np.median(lowest_foot) < 0.06
        assert 0.95 < root_height < 1.1
        assert 1.6 < np.median(head) < 1.72
    else:  # subject 14 on subject 13's bones: close, not exact
        assert lowest_foot.min() > -0.08
        assert 0.9 < root_height < 1.1


@pytest.mark.slow
@needs_shared
def test_cmu_positions_match_the_acclaim_formula():
    """Joints vs. a direct per-frame evaluation of W = W_parent C M C^-1, end = start + W d l."""
    skeleton = read_asf(CMU_ASF)
    amc_path = CMU_AMC[0]
    motion = read_amc(amc_path, skeleton)
    positions = motion.world_positions()
    frames = _amc_frames(amc_path, [0, 1000, 4000])
    scale = skeleton.metres_per_unit
    for frame, values in frames.items():
        world, bone_end = {}, {}
        for bone, name in enumerate(skeleton.bone_names):
            axis = skeleton.axis_frames[bone]
            dofs = skeleton.dofs[bone]
            angles = {dof: value for dof, value in zip(dofs, values.get(name, []))}
            motion_matrix = Rotation.from_euler(
                "xyz", [angles.get("rx", 0), angles.get("ry", 0), angles.get("rz", 0)], degrees=True).as_matrix()
            parent = skeleton.parents[bone]
            if parent < 0:
                world[name] = axis @ motion_matrix @ axis.T
                bone_end[name] = np.array([angles["tx"], angles["ty"], angles["tz"]])
                start = bone_end[name]
            else:
                parent_name = skeleton.bone_names[parent]
                world[name] = world[parent_name] @ axis @ motion_matrix @ axis.T
                start = bone_end[parent_name]
                bone_end[name] = start + world[name] @ skeleton.directions[bone] * skeleton.lengths[bone]
            np.testing.assert_allclose(positions[frame, motion.joint_index(name)],
                                       Y_UP_TO_Z_UP @ start * scale, atol=1e-9)
        np.testing.assert_allclose(positions[frame, motion.joint_index("head_end")],
                                   Y_UP_TO_Z_UP @ bone_end["head"] * scale, atol=1e-9)


def _amc_frames(path, wanted):
    """{frame index: {bone: values}} read the plain way, for the few frames ``wanted``."""
    frames, current = {}, None
    for line in path.read_text().splitlines():
        words = line.split()
        if not words or words[0].startswith((":", "#")):
            continue
        if len(words) == 1 and words[0].isdigit():
            index = int(words[0]) - 1
            current = frames.setdefault(index, {}) if index in wanted else None
        elif current is not None:
            current[words[0]] = [float(v) for v in words[1:]]
    return frames


# ---------------------------------------------------------------- bad input


def assert_input_error(call, path, line, fragment):
    with pytest.raises(InputError) as caught:
        call()
    message = str(caught.value)
    assert str(path) in message
    if line is not None:
        assert f"line {line}" in message
    assert fragment in message
    return caught.value


def test_missing_files():
    missing = FIXTURES / "nowhere.bvh"
    assert_input_error(lambda: read_bvh(missing), missing, None, "not found")
    assert_input_error(lambda: read_asf(FIXTURES / "nowhere.asf"), FIXTURES / "nowhere.asf", None, "not found")
    skeleton = read_asf(FIXTURES / "arm.asf")
    assert_input_error(lambda: read_amc(FIXTURES / "nowhere.amc", skeleton), FIXTURES / "nowhere.amc", None, "not found")


def test_bvh_truncated(tmp_path):
    lines = chain_text().splitlines()
    cut = write(tmp_path, "cut.bvh", "\n".join(lines[:12]))
    assert_input_error(lambda: read_bvh(cut), cut, 12, "file ends")
    short = write(tmp_path, "short.bvh", "\n".join(lines[:-1]))  # 3 of 4 frames
    assert_input_error(lambda: read_bvh(short), short, 35, "3 of the 4 frames")


def test_bvh_bad_values(tmp_path):
    lines = chain_text().splitlines()
    bad_offset = write(tmp_path, "offset.bvh", chain_text(**{"OFFSET 0 10 0": "OFFSET 0 ten 0"}))
    assert_input_error(lambda: read_bvh(bad_offset), bad_offset, 8, "'ten'")
    frame = lines[:]
    frame[34] = frame[34].replace("90", "9O", 1)
    non_numeric = write(tmp_path, "nan.bvh", "\n".join(frame))
    assert_input_error(lambda: read_bvh(non_numeric), non_numeric, 35, "'9O'")
    frame = lines[:]
    frame[33] += " 7"
    too_many = write(tmp_path, "long.bvh", "\n".join(frame))
    assert_input_error(lambda: read_bvh(too_many), too_many, 34, "19 values")
    keyword = write(tmp_path, "keyword.bvh", chain_text(**{"JOINT Leg": "JIONT Leg"}))
    assert_input_error(lambda: read_bvh(keyword), keyword, 20, "'JIONT'")


def test_amc_bad_input(tmp_path):
    skeleton = read_asf(FIXTURES / "arm.asf")
    amc = (FIXTURES / "arm.amc").read_text()
    cases = [
        ("unknown.amc", amc.replace("upperarm 90", "elbow 90"), 12, "unknown bone 'elbow'"),
        ("count.amc", amc.replace("spine 0 0 0\nupperarm 90", "spine 0 0\nupperarm 90"), 11, "2 values"),
        ("value.amc", amc.replace("root 0 0 0 0 0 90", "root 0 0 0 0 x 90"), 15, "'x'"),
        ("order.amc", amc.replace("\n5\n", "\n2\n"), 19, "frame 2 does not follow frame 3"),
        ("truncated.amc", amc[: amc.index("upperarm 90") + len("upperarm")], 12, "0 values"),
    ]
    for name, text, line, fragment in cases:
        path = write(tmp_path, name, text)
        assert_input_error(lambda: read_amc(path, skeleton), path, line, fragment)


def test_asf_bad_input(tmp_path):
    asf = (FIXTURES / "arm.asf").read_text()
    no_hierarchy = write(tmp_path, "nohier.asf", asf[: asf.index(":hierarchy")])
    assert_input_error(lambda: read_asf(no_hierarchy), no_hierarchy, 43, ":hierarchy section is missing")
    unknown = write(tmp_path, "unknown.asf", asf.replace("upperarm forearm", "upperarm hand"))
    assert_input_error(lambda: read_asf(unknown), unknown, 48, "unknown bone 'hand'")
    no_length = write(tmp_path, "nolength.asf", asf.replace("    length 4\n", ""))
    assert_input_error(lambda: read_asf(no_length), no_length, 36, "no length")
    bad_direction = write(tmp_path, "direction.asf", asf.replace("direction 0 1 0", "direction 0 one 0"))
    assert_input_error(lambda: read_asf(bad_direction), bad_direction, 19, "not a number")
    unterminated = write(tmp_path, "unterminated.asf", asf.replace("    dof rz\n  end\n", "    dof rz\n"))
    assert_input_error(lambda: read_asf(unterminated), unterminated, 36, "no 'end'")
