"""The ``keypoints`` command and the keypoint extra's environment (issue 23).

The main suite checks the lock files and the command's one-line stop without MediaPipe; the tests
that run MediaPipe skip where it is absent and run in the keypoints job (``.ci/run-keypoints``,
in ``.venv-keypoints``).
"""

import importlib.metadata
import importlib.util
import re
import tomllib
from dataclasses import replace

import numpy as np
import pytest

from conftest import ROOT

PIN = re.compile(r"^([A-Za-z0-9._-]+)==([^ \\;]+)")
HAS_MEDIAPIPE = importlib.util.find_spec("mediapipe") is not None
MPJPE_JOINTS = ("lshoulder", "rshoulder", "lelbow", "relbow", "lwrist", "rwrist",
                "lhip", "rhip", "lknee", "rknee", "lankle", "rankle")


def _pins(name):
    """``{package: version}`` of a lock file, and the packages that carry no hash."""
    pins, unhashed, current = {}, [], None
    for line in (ROOT / name).read_text(encoding="utf-8").splitlines():
        match = PIN.match(line)
        if match:
            current = match[1].lower()
            pins[current] = match[2]
            if not line.rstrip().endswith("\\"):
                unhashed.append(current)
    return pins, unhashed


def test_the_keypoint_lock_adds_hashed_packages_that_requirements_lock_lacks():
    main, _ = _pins("requirements.lock")
    extra, unhashed = _pins("requirements-keypoints.lock")
    assert not unhashed
    assert not set(main) & set(extra)  # requirements.lock's pins stay as they are beside the extra
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    for text in project["optional-dependencies"]["keypoints"]:
        name, version = text.split("==")
        assert extra[name.lower()] == version
    assert "opencv-contrib-python" in extra and extra["opencv-contrib-python"] == main["opencv-python-headless"]


@pytest.mark.skipif(HAS_MEDIAPIPE, reason="MediaPipe is installed: the command runs instead")
def test_without_mediapipe_the_command_stops_with_the_install_line(tmp_path, capsys):
    from addon.body.cameras import default_ring
    from addon.body.calibration_io import write_calibration
    from addon.tracking.keypoints import INSTALL
    from headless_runner.cli import main

    calibration = tmp_path / "calibration.yml"
    write_calibration(calibration, default_ring(2, width=64, height_px=48), "opencv-yaml")
    (tmp_path / "footage").mkdir()
    status = main(["keypoints", "--calibration", str(calibration), "--footage", str(tmp_path / "footage"),
                   "--out", str(tmp_path / "keypoints.npz")])
    error = capsys.readouterr().err.strip()
    assert status == 2
    assert len(error.splitlines()) == 1 and INSTALL in error
    assert not (tmp_path / "keypoints.npz").exists()


def test_the_crop_is_a_square_around_the_largest_blob_in_frame_pixels():
    from headless_runner.commands.keypoints import CROP_MARGIN, _crop_box

    mask = np.zeros((120, 160), bool)  # masks at half the frame size (320×240)
    mask[5:65, 60:90] = True  # the person: 30×60 mask pixels, 60×120 frame pixels (y 10…130)
    mask[100:104, 2:6] = True  # a noise blob, left out
    x0, y0, x1, y1 = _crop_box(mask, 320, 240)
    side = CROP_MARGIN * 120
    assert (x1 - x0) == pytest.approx(side, abs=2) and (x0 + x1) / 2 == pytest.approx(150, abs=1)
    assert y0 == 0 and y1 == pytest.approx(70 + side / 2, abs=2)  # clipped at the top edge
    assert _crop_box(np.zeros((120, 160), bool), 320, 240) is None


@pytest.mark.skipif(not HAS_MEDIAPIPE, reason="needs the keypoint extra (scripts/setup_keypoints.sh)")
def test_the_keypoint_environment_holds_both_locks_versions():
    for name in ("requirements.lock", "requirements-keypoints.lock"):
        pins, _ = _pins(name)
        wrong = {p: (v, importlib.metadata.version(p)) for p, v in pins.items() if importlib.metadata.version(p) != v}
        assert not wrong, name  # {package: (locked, installed)}: run scripts/setup_keypoints.sh --fresh
    import cv2

    assert hasattr(cv2, "xfeatures2d")  # opencv-contrib-python's cv2 is the one that imports


@pytest.fixture(scope="module")
def shaded_take(tmp_path_factory):
    """A 4-camera, 3-frame walk of the generated body with shaded composites (640×480)."""
    from addon.body.body_mesh import default_body_mesh
    from addon.body.cameras import default_ring
    from addon.body.procedural import sequence
    from addon.body.skeleton import default_skeleton
    from addon.tracking.render import FastRenderer
    from addon.tracking.synth import Noise, read_ground_truth, synthesise

    folder = tmp_path_factory.mktemp("shaded_take")
    skeleton = default_skeleton()
    poses = sequence(skeleton, [("walk", 3)])[0]
    rig = default_ring(4, radius=3.5, height=1.4, target=(0, 0, 0.9), width=640, height_px=480)
    renderer = FastRenderer()
    try:
        synthesise(folder, poses, skeleton, default_body_mesh(skeleton), rig, renderer,
                   noise=replace(Noise(), shading=0.7, colour=3.0))
    finally:
        renderer.release()
    return folder, rig, read_ground_truth(folder), skeleton


@pytest.mark.slow
@pytest.mark.skipif(not HAS_MEDIAPIPE, reason="needs the keypoint extra (scripts/setup_keypoints.sh)")
def test_mediapipe_finds_the_rendered_body_near_its_projected_joints(shaded_take, tmp_path, runner):
    from addon.tracking.keypoint_io import load_keypoints
    from addon.tracking.keypoints import JOINT_INDEX, JOINTS, MIN_CONFIDENCE

    folder, rig, truth, skeleton = shaded_take
    out = tmp_path / "keypoints.npz"
    done = runner("keypoints", "--calibration", folder / "calibration.yml",
                  "--rgb", *[folder / name / "composite" for name in rig.names], "--crop-from", folder, "--out", out,
                  timeout=300)
    assert done.returncode == 0, done.stderr
    assert "joints seen by ≥ 2 agreeing views" in done.stdout
    frames = load_keypoints(out, rig)
    assert len(frames) == 3 and frames.detector.startswith("mediapipe-pose 0.10.14")
    sheet = tmp_path / "keypoints_sheet.png"
    import cv2

    image = cv2.imread(str(sheet))
    assert image is not None and image.shape[1] > 4 * 320  # 3 frames × 4 cameras of 320 px tall tiles
    errors = []
    for t in range(3):
        pixels, confidences = frames[t]
        for c, camera in enumerate(rig):
            projected = camera.project(truth.joint_positions[t][[skeleton.joint_index[j] for j in MPJPE_JOINTS]])
            columns = [JOINT_INDEX[j] for j in MPJPE_JOINTS]
            confident = confidences[c, columns] > MIN_CONFIDENCE
            errors.extend(np.linalg.norm(pixels[c, columns] - projected, axis=1)[confident])
    assert len(errors) >= 12  # at least one view's worth of confident joints over the take
    assert np.median(errors) < 20.0  # px in a 640×480 view: the joints, not somewhere in the image
    assert len(JOINTS) == frames[0][0].shape[1]


@pytest.mark.slow
@pytest.mark.skipif(not HAS_MEDIAPIPE, reason="needs the keypoint extra (scripts/setup_keypoints.sh)")
def test_a_cancelled_run_leaves_no_keypoint_file_and_an_older_one_untouched(shaded_take, tmp_path):
    import signal
    import subprocess
    import sys

    folder, rig, _, _ = shaded_take
    out = tmp_path / "keypoints.npz"
    out.write_bytes(b"older")
    process = subprocess.Popen([sys.executable, "-m", "headless_runner", "keypoints", "--calibration",
                                str(folder / "calibration.yml"), "--rgb",
                                *[str(folder / name / "composite") for name in rig.names], "--out", str(out)],
                               cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert "1/3 frames" in process.stdout.readline()  # the first frame is done, the file not yet written
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=120) != 0
    finally:
        process.kill()
    assert out.read_bytes() == b"older"
    assert [p.name for p in tmp_path.iterdir()] == ["keypoints.npz"]  # no temporary file, no sheet
