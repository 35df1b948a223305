import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest

from addon.body.calibration_io import (
    FORMATS,
    UNITS,
    detect_format,
    read_calibration,
    register_format,
    write_calibration,
)
from addon.body.cameras import Camera, CameraRig, default_ring
from addon.body.errors import InputError
from headless_runner.cli import _parser

FIXTURES = Path(__file__).parent / "fixtures" / "calibration"
CENTERS = {"cam01": [0.0, -3.2, 1.6], "cam02": [2.9, 1.1, 2.1]}
K01 = [[1662.77, 0.0, 964.2], [0.0, 1660.5, 538.7], [0.0, 0.0, 1.0]]
K02 = [[1371.02, 0.0, 951.8], [0.0, 1372.0, 547.3], [0.0, 0.0, 1.0]]
DIST01 = [-0.0412, 0.0187, 0.00052, -0.00031, 0.0024]
DIST02 = [0.0231, -0.0119, 0.0, 0.00017, 0.0]
TARGET = [0.0, 0.0, 1.0]  # both fixture cameras were aimed at this point


def assert_fixture_rig(rig, names, dists=(DIST01, DIST02), K=(K01, K02), center_tolerance=1e-9, pixel_tolerance=1e-6):
    assert rig.names == list(names)
    for camera, center, dist, matrix in zip(rig, CENTERS.values(), dists, K):
        assert (camera.width, camera.height) == (1920, 1080)
        assert np.allclose(camera.K, matrix, atol=1e-9)
        assert np.allclose(camera.dist, dist, atol=1e-12)
        assert np.allclose(camera.center, center, atol=center_tolerance)
        # the aim point lies on the optical axis: it projects onto the principal point
        assert np.allclose(camera.project(TARGET), camera.K[:2, 2], atol=pixel_tolerance)
        # world up is image up
        assert camera.project([0.0, 0.0, 1.5])[1] < camera.K[1, 2]


def test_pose2sim_fixture():
    rig = read_calibration(FIXTURES / "Calib.toml")
    assert_fixture_rig(rig, ["cam01", "cam02"], dists=(DIST01[:4] + [0.0], DIST02))


def test_anipose_fixture_in_millimetres():
    rig = read_calibration(FIXTURES / "calibration.toml")
    assert_fixture_rig(rig, ["A", "B"])
    metres = read_calibration(FIXTURES / "calibration.toml", units="m")
    assert np.allclose(metres["A"].center, np.array(CENTERS["cam01"]) * 1000)


def test_easymocap_fixture_from_folder_or_either_file():
    for path in (FIXTURES / "easymocap", FIXTURES / "easymocap" / "intri.yml", FIXTURES / "easymocap" / "extri.yml"):
        rig = read_calibration(path)
        assert rig.names == ["01", "02"]
        assert np.allclose(rig["01"].center, CENTERS["cam01"], atol=1e-9)
        assert np.allclose(rig["02"].center, CENTERS["cam02"], atol=1e-9)
        # no W_/H_ entries: the size is estimated from the principal point
        assert (rig["01"].width, rig["01"].height) == (1920, 1080)
        assert (rig["02"].width, rig["02"].height) == (1905, 1096)
        assert np.allclose(rig["02"].dist, DIST02)


def test_qualisys_fixture():
    rig = read_calibration(FIXTURES / "session.qca.txt")
    # six printed decimals in the rotation: centres to 10 microns, the aim point to 0.01 px
    assert_fixture_rig(rig, ["28101", "28102"], center_tolerance=1e-5, pixel_tolerance=1e-2)


def test_opencv_yaml_and_json_fixtures():
    assert_fixture_rig(read_calibration(FIXTURES / "rig.yml"), ["cam01", "cam02"])
    assert_fixture_rig(read_calibration(FIXTURES / "rig.json"), ["cam01", "cam02"], center_tolerance=1e-8)


def test_panoptic_fixture_in_centimetres():
    rig = read_calibration(FIXTURES / "calibration_panoptic.json")
    assert_fixture_rig(rig, ["00_01", "00_02"], center_tolerance=1e-8)
    metres = read_calibration(FIXTURES / "calibration_panoptic.json", units="m")
    assert np.allclose(metres["00_02"].center, np.array(CENTERS["cam02"]) * 100)


def test_panoptic_camera_without_distortion_is_named(tmp_path):
    path = edited_copy(tmp_path, "calibration_panoptic.json", '"distCoef": [0.0231,-0.0119,0,0.00017,0],', "")
    with pytest.raises(InputError, match="missing field 'distCoef'") as error:
        read_calibration(path)
    assert error.value.source == str(path) and error.value.where == "cameras[1].distCoef"


def test_opencv_single_camera_sample_has_identity_pose():
    (camera,) = read_calibration(FIXTURES / "opencv_sample.yml")
    assert camera.name == "opencv_sample" and (camera.width, camera.height) == (1280, 720)
    assert np.allclose(camera.K, [[912.3456789, 0, 640.12], [0, 911.98, 358.87], [0, 0, 1]])
    assert np.allclose(camera.dist, [-0.2834, 0.0912, 0.00031, -0.00012, -0.01345])
    assert np.allclose(camera.R, np.eye(3)) and np.allclose(camera.t, 0.0)


@pytest.mark.parametrize("name, expected", [
    ("Calib.toml", "pose2sim"), ("calibration.toml", "anipose"), ("easymocap", "easymocap"),
    ("easymocap/extri.yml", "easymocap"), ("session.qca.txt", "qualisys"), ("rig.yml", "opencv-yaml"),
    ("rig.json", "opencv-json"), ("calibration_panoptic.json", "panoptic"),
])
def test_detect_format(name, expected):
    assert detect_format(FIXTURES / name) == expected


def sample_rig(k3=-0.011):
    ring = list(default_ring(n=3, width=1280, height_px=720))
    side = Camera.look_at("side view", (2.5, -1.8, 1.3), (0.1, 0.2, 0.9), width=1280, height=720, fov_deg=62.0,
                          fy=1030.0, principal_point=(651.3, 352.8), dist=(-0.21, 0.07, 0.0012, -0.0008, k3))
    return CameraRig(ring + [side])


def assert_same_rig(actual, expected):
    assert actual.names == expected.names
    for a, b in zip(actual, expected):
        assert (a.width, a.height) == (b.width, b.height)
        for field in ("K", "dist", "R", "t"):
            assert np.max(np.abs(getattr(a, field) - getattr(b, field))) < 1e-9, (a.name, field)


@pytest.mark.parametrize("format", list(FORMATS))
def test_every_format_writes_then_reads_and_detects_its_own_file(tmp_path, format):
    rig = sample_rig(k3=0.0 if format == "pose2sim" else -0.011)
    written = write_calibration(tmp_path / FORMATS[format].file_name, rig, format)
    assert written == tmp_path / FORMATS[format].file_name and detect_format(written) == format
    assert_same_rig(read_calibration(written), rig)
    assert_same_rig(read_calibration(written, format=format), rig)


def test_the_registry_lists_every_format_once_with_its_label_and_suffix():
    assert list(FORMATS)[:6] == ["opencv-yaml", "opencv-json", "pose2sim", "anipose", "easymocap", "qualisys"]
    assert FORMATS["qualisys"].suffix == ".qca.txt" and FORMATS["anipose"].label == "anipose / FreeMoCap"
    with pytest.raises(ValueError, match="registered twice"):
        register_format(FORMATS["anipose"])


def test_runner_format_and_unit_choices_are_the_registry():
    cameras = _parser()._subparsers._group_actions[0].choices["cameras"]
    choices = {action.dest: action.choices for action in cameras._actions if action.choices is not None}
    assert list(choices["format"]) == list(choices["export_format"]) == list(FORMATS)
    assert list(choices["units"]) == list(choices["export_units"]) == list(UNITS)


def test_qualisys_distortion_is_read_undivided(tmp_path):
    """QTM's coefficients are used as they stand, not divided by 64 as Pose2Sim does (issue 16:
    a checkerboard calibration of the real cameras agrees with the undivided values)."""
    path = edited_copy(tmp_path, "session.qca.txt", 'radialDistortion1="-0.041200"', 'radialDistortion1="-0.256"')
    k1, k2, p1, p2, k3 = read_calibration(path)["28101"].dist
    assert (k1, k2, p1, p2, k3) == (-0.256, 0.0187, 0.00052, -0.00031, 0.0024)


def test_anipose_writes_millimetres_unless_told(tmp_path):
    rig = sample_rig()
    write_calibration(tmp_path / "mm.toml", rig, "anipose")
    write_calibration(tmp_path / "m.toml", rig, "anipose", units="m")
    in_mm = tomllib.loads((tmp_path / "mm.toml").read_text())["cam_0"]["translation"]
    in_m = tomllib.loads((tmp_path / "m.toml").read_text())["cam_0"]["translation"]
    assert np.allclose(in_mm, rig[0].t * 1000) and np.allclose(in_m, rig[0].t)
    assert_same_rig(read_calibration(tmp_path / "m.toml", units="m"), rig)


def test_pose2sim_refuses_to_drop_k3(tmp_path):
    with pytest.raises(InputError, match="k3 = -0.011 would be lost") as error:
        write_calibration(tmp_path / "Calib.toml", sample_rig(), "pose2sim")
    assert error.value.where == "side view.distortions"
    assert not (tmp_path / "Calib.toml").exists()


def edited_copy(tmp_path, name, old, new):
    source = FIXTURES / name
    target = tmp_path / source.name
    text = source.read_text()
    assert old in text
    target.write_text(text.replace(old, new, 1))
    return target


@pytest.mark.parametrize("old, new, where, message", [
    ('matrix = [ [ 1662.77, 0.0, 964.2], [ 0.0, 1660.5, 538.7], [ 0.0, 0.0, 1.0]]\n', "", "cam01.matrix",
     "missing field 'matrix'"),
    ("[ [ 1662.77, 0.0, 964.2], [ 0.0, 1660.5, 538.7], [ 0.0, 0.0, 1.0]]", "[ [ 1662.77, 0.0, 964.2]]",
     "cam01.matrix", "expected shape"),
    ("[ [ 1662.77, 0.0, 964.2]", "[ [ -1662.77, 0.0, 964.2]", "cam01.matrix", "focal lengths must be positive"),
    ("translation = [ 0.0, 0.982872186934322", "translation = [ nan, 0.982872186934322", "cam01.translation",
     "NaN"),
    ("distortions = [ -0.0412, 0.0187, ", "distortions = [ ", "cam01.distortions", "got 2"),
    ("fisheye = false", "fisheye = true", "cam01.fisheye", "fisheye"),
    ("size = [ 1920.0, 1080.0]", "size = [ 1920.0]", "cam01.size", "[width, height]"),
])
def test_bad_pose2sim_file_names_file_and_field(tmp_path, old, new, where, message):
    path = edited_copy(tmp_path, "Calib.toml", old, new)
    with pytest.raises(InputError, match=message) as error:
        read_calibration(path)
    assert error.value.source == str(path) and error.value.where == where


def test_easymocap_camera_count_mismatch(tmp_path):
    folder = tmp_path / "easymocap"
    shutil.copytree(FIXTURES / "easymocap", folder)
    extri = folder / "extri.yml"
    extri.write_text(extri.read_text().replace('  - "02"\n', "", 1))
    with pytest.raises(InputError, match="intri.yml lists 2 cameras .* but extri.yml lists 1") as error:
        read_calibration(folder)
    assert error.value.source == str(extri) and error.value.where == "names"


def test_easymocap_bad_translation_names_extri(tmp_path):
    folder = tmp_path / "easymocap"
    shutil.copytree(FIXTURES / "easymocap", folder)
    extri = folder / "extri.yml"
    extri.write_text(extri.read_text().replace("T_02: !!opencv-matrix\n  rows: 3", "T_02: !!opencv-matrix\n  rows: 1")
                     .replace("data: [0.0, 0.9424825276184764, 3.625151953385386]", "data: [0.0]"))
    with pytest.raises(InputError, match="expected shape") as error:
        read_calibration(folder)
    assert error.value.source == str(extri) and error.value.where == "T_02"


def test_easymocap_missing_partner_file(tmp_path):
    shutil.copy(FIXTURES / "easymocap" / "intri.yml", tmp_path / "intri.yml")
    with pytest.raises(InputError, match="needs extri.yml"):
        read_calibration(tmp_path / "intri.yml")


def test_qualisys_missing_attribute_is_named(tmp_path):
    path = edited_copy(tmp_path, "session.qca.txt", 'focalLengthV="87808.000000" ', "")
    with pytest.raises(InputError, match="missing attribute 'focalLengthV'") as error:
        read_calibration(path)
    assert error.value.where == "28102.intrinsic.focalLengthV"


def test_opencv_json_missing_camera_matrix(tmp_path):
    path = edited_copy(tmp_path, "rig.json", '"K": [[1662.77, 0.0, 964.2], [0.0, 1660.5, 538.7], [0.0, 0.0, 1.0]],',
                       "")
    with pytest.raises(InputError, match="missing field 'camera_matrix' \\(or 'K'\\)") as error:
        read_calibration(path)
    assert error.value.where == "cameras[0].camera_matrix"


def test_missing_file_and_unknown_units(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        read_calibration(tmp_path / "nothing.toml")
    with pytest.raises(InputError, match="units must be one of 'm', .*got 'furlong'"):
        read_calibration(FIXTURES / "calibration.toml", units="furlong")
    notes = tmp_path / "notes.txt"
    notes.write_text("cam 1: 1920x1080\n")
    with pytest.raises(InputError, match="cannot tell the calibration format"):
        read_calibration(notes)


def test_every_command_that_reads_a_calibration_takes_its_unit(tmp_path):
    """The hint of an implausible rig (``--calibration-units``) works on every command that reads one."""
    from addon.tracking.run import read_rig

    mm_file = FIXTURES.parent / "bad" / "calibration" / "mm_as_metres.yml"
    with pytest.raises(InputError, match="pass --calibration-units mm"):
        read_rig(mm_file)
    rig = read_rig(mm_file, units="mm")
    assert 0.05 < max(np.linalg.norm(a.center - b.center) for a in rig for b in rig) < 200
    for command in (["track", "--out", str(tmp_path)], ["track-depth", "--out", str(tmp_path)],
                    ["silhouettes", "--footage", "F", "--out", str(tmp_path)], ["synth", "--out", str(tmp_path)],
                    ["report", "--out", str(tmp_path / "r.html")]):
        args = _parser().parse_args([*command, "--calibration", str(mm_file), "--calibration-units", "mm"])
        assert args.calibration_units == "mm", command
    assert _parser().parse_args(["cameras", str(mm_file), "--calibration-units", "mm"]).units == "mm"
