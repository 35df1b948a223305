"""Footage in: videos and image folders matched to the calibration, streamed, checked before any work
(sizes, rates, counts, size policies), plates estimated from the footage, and the silhouettes command."""

import json

import cv2
import numpy as np
import pytest

from addon.body.calibration_io import read_calibration
from addon.body.cameras import default_ring
from addon.body.errors import InputError
from addon.tracking.footage import (Footage, check_footage, estimate_plate, footage_silhouettes, match_footage,
                                    unusable_views)
from addon.tracking.observations import read_silhouettes
from headless_runner.cli import main

W, H, T = 160, 120, 24


def scene(t, seed=0, subject=True):
    """A textured still background with a bright square walking across it; its true mask."""
    rng = np.random.default_rng(seed)  # smooth texture: it survives the MJPG round trip
    plate = cv2.GaussianBlur(rng.uniform(0, 255, size=(H, W, 3)).astype(np.float32), (0, 0), 2)
    plate = cv2.normalize(plate, None, 60, 200, cv2.NORM_MINMAX).astype(np.uint8)
    frame = np.clip(plate + np.random.default_rng(100 + t).normal(0, 2, plate.shape), 0, 255).astype(np.uint8)
    mask = np.zeros((H, W), bool)
    if subject:
        mask[30:90, 10 + 5 * t:40 + 5 * t] = True
        frame[mask] = [230, 40, 40]
    return plate, frame, mask


def write_video(path, frames, fps=30.0):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (frames[0].shape[1], frames[0].shape[0]))
    for frame in frames:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()
    return path


def write_folder(path, frames):
    path.mkdir(parents=True)
    for t, frame in enumerate(frames):
        cv2.imwrite(str(path / f"{t:04d}.png"), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    return path


def iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


@pytest.fixture
def take(tmp_path):
    """cam_0 as an MJPG video, cam_1 as a PNG folder (with a background.png that is not a frame)."""
    frames = [scene(t)[1] for t in range(T)]
    write_video(tmp_path / "cam_0.avi", frames)
    write_folder(tmp_path / "cam_1", frames)
    cv2.imwrite(str(tmp_path / "cam_1" / "background.png"), scene(0)[0])
    rig = default_ring(2, width=W, height_px=H)
    return tmp_path, rig, [scene(t)[2] for t in range(T)]


def test_videos_and_folders_are_matched_probed_and_streamed(take):
    folder, rig, _ = take
    paths = match_footage(folder, rig.names)
    assert paths == {"cam_0": folder / "cam_0.avi", "cam_1": folder / "cam_1"}
    video, images = Footage.open(paths["cam_0"]), Footage.open(paths["cam_1"])
    assert (video.size, video.frame_count, video.fps) == ((W, H), T, 30.0)
    assert (images.size, images.frame_count, images.fps) == ((W, H), T, None)  # the plate is not a frame
    for footage in (video, images):
        got = list(footage.frames(start=10, count=3))
        assert len(got) == 3 and got[0].shape == (H, W, 3)
        # frame 10's square starts at column 60: the streamed frame is the 10th, not the first
        assert got[0][60, 62, 0] > 200 and got[0][60, 52, 0] < 205 > got[0][60, 30, 0]
        errors = [np.abs(got[0].astype(int) - scene(t)[1]).mean() for t in (9, 10, 11)]
        assert errors[1] < min(errors[0], errors[2]) and errors[1] < (6 if footage is video else 1e-9)


def test_matching_names_what_is_missing_and_what_is_left_over(take, tmp_path):
    folder, rig, _ = take
    write_video(folder / "cam_9.avi", [scene(0)[1]])
    with pytest.raises(InputError, match="footage without a calibrated camera: cam_9.avi"):
        match_footage(folder, rig.names)
    with pytest.raises(InputError, match="no footage for camera.s. cam_3"):
        match_footage(folder, [*rig.names, "cam_3"])
    (tmp_path / "broken.mp4").write_bytes(b"not a video at all")
    with pytest.raises(InputError, match="broken.mp4: cannot decode the video"):
        Footage.open(tmp_path / "broken.mp4")


def test_sizes_rates_and_counts_are_checked_against_the_calibration_first(take, tmp_path):
    folder, rig, _ = take
    footage = {name: Footage.open(path) for name, path in match_footage(folder, rig.names).items()}
    assert check_footage(footage, rig)[1] == T
    wide = default_ring(2, width=W + 8, height_px=H)  # the footage is 8 px narrower than calibrated
    with pytest.raises(InputError, match=f"camera cam_0: frames are {W}×{H}, the calibration says {W + 8}×{H}"):
        check_footage(footage, wide)
    seen, _ = check_footage(footage, wide, size_policy="crop")
    point = np.array([0.1, 0.2, 1.0])
    for cropped, calibrated in zip(seen, wide):  # a centred crop: every pixel moves by half the difference
        assert (cropped.width, cropped.height) == (W, H)
        np.testing.assert_allclose(cropped.project(point), calibrated.project(point) - [4, 0], atol=1e-9)
    with pytest.raises(InputError, match="aspect ratios differ"):
        check_footage(footage, wide, size_policy="scale")
    double = default_ring(2, width=2 * W, height_px=2 * H)
    seen, _ = check_footage(footage, double, size_policy="scale")
    assert [(c.width, c.height) for c in seen] == [(W, H)] * 2
    footage["cam_1"] = Footage.open(write_video(tmp_path / "at25.avi", [scene(t)[1] for t in range(T)], fps=25.0))
    with pytest.raises(InputError, match="frame rates differ across cameras: cam_0: 30 fps, cam_1: 25 fps"):
        check_footage(footage, rig)
    footage["cam_1"] = Footage.open(folder / "cam_1")
    footage["cam_0"] = Footage.open(write_video(tmp_path / "short30.avi", [scene(t)[1] for t in range(T - 4)]))
    with pytest.raises(InputError, match=f"frame counts differ across cameras: cam_0: {T - 4}"):
        check_footage(footage, rig)
    assert check_footage(footage, rig, count=T - 4)[1] == T - 4  # the frames both have
    with pytest.raises(InputError, match=f"cam_0 has {T - 4} frames"):
        check_footage(footage, rig, start=5, count=T - 5)


def test_the_estimated_plate_is_the_background_where_it_shows_in_most_frames(take):
    folder, rig, truth = take
    footage = Footage.open(folder / "cam_0.avi")
    plate = estimate_plate(footage, samples=T).astype(int)
    background = scene(0)[0].astype(int)
    covered = np.mean(truth, axis=0)  # share of the frames in which the square covers a pixel
    assert covered.max() < 0.5
    assert np.median(np.abs(plate - background)) <= 4  # MJPG round trip
    assert np.abs(plate - background)[covered > 0].mean() < 8  # the walker left no ghost


def test_silhouettes_without_a_plate_follow_the_subject(take):
    folder, rig, truth = take
    footage = {name: Footage.open(path) for name, path in match_footage(folder, rig.names).items()}
    steps = []
    silhouettes, ratios, plates, _ = footage_silhouettes(footage, rig, progress=lambda *a: steps.append(a))
    assert silhouettes.shape == (T, 2, H, W) and set(plates) == {"cam_0", "cam_1"}
    assert min(iou(silhouettes[t, c], truth[t]) for t in range(T) for c in range(2)) > 0.85
    np.testing.assert_allclose(ratios, np.mean(truth, axis=(1, 2))[:, None].repeat(2, 1), atol=0.02)
    assert steps[-1] == ("cam_1", T, T)
    half = default_ring(2, width=W // 2, height_px=H // 2)  # the tracking size: frames resized first
    small = footage_silhouettes(footage, half, plates)[0]
    assert small.shape == (T, 2, H // 2, W // 2)
    assert iou(small[12, 0], cv2.resize(truth[12].astype(np.uint8), (W // 2, H // 2)) > 0) > 0.85
    with pytest.raises(InterruptedError, match="stopped while subtracting cam_0"):
        footage_silhouettes(footage, rig, plates, should_stop=lambda: True)


def test_views_with_no_or_only_foreground_are_flagged():
    ratios = np.column_stack([np.full(10, 0.05), np.zeros(10), np.full(10, 0.9)])
    assert unusable_views(ratios, ["a", "b", "c"]) == {
        "b": "no foreground in 100% of the frames", "c": "over 60% of the image is foreground in 100% of the frames"}


def test_silhouettes_command_writes_what_track_reads(take, tmp_path, capsys):
    folder, rig, truth = take
    from addon.body.calibration_io import write_calibration

    calibration = tmp_path / "calib.toml"
    write_calibration(calibration, rig, "pose2sim")
    out = tmp_path / "out"
    assert main(["silhouettes", "--calibration", str(calibration), "--footage", str(folder), "--out", str(out),
                 "--width", str(W // 2), "--sheet-every", "8"]) == 0
    printed = capsys.readouterr().out
    assert "cam_0: 24/24 frames" in printed and "plate estimated" in printed
    summary = json.loads((out / "silhouettes.json").read_text())
    assert summary["frames"] == T and summary["cameras"]["cam_1"]["silhouette_size"] == [W // 2, H // 2]
    seen = read_calibration(summary["calibration"])
    assert [(c.width, c.height) for c in seen] == [(W // 2, H // 2)] * 2
    masks = read_silhouettes(out / "cam_0" / "silhouette", size=(W // 2, H // 2))
    assert masks.shape == (T, H // 2, W // 2)
    assert iou(masks[5], cv2.resize(truth[5].astype(np.uint8), (W // 2, H // 2)) > 0) > 0.85
    sheet = cv2.imread(str(out / "contact_sheet.png"))
    assert sheet is not None and sheet.shape[0] > 3 * (H // 2)  # frames 0, 8, 16 × two cameras
    assert cv2.imread(str(out / "cam_0" / "background.png")).shape == (H // 2, W // 2, 3)  # as subtracted


def test_silhouettes_command_stops_at_once_on_a_size_mismatch(take, tmp_path, capsys):
    folder, _, _ = take
    from addon.body.calibration_io import write_calibration

    calibration = tmp_path / "calib.toml"
    write_calibration(calibration, default_ring(2, width=W + 8, height_px=H), "pose2sim")
    assert main(["silhouettes", "--calibration", str(calibration), "--footage", str(folder),
                 "--out", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err
    assert f"frames are {W}×{H}, the calibration says {W + 8}×{H}" in error and "--size-policy" in error
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
@pytest.mark.bpy
def test_track_from_footage_checks_first_and_scales_masks_with_the_cameras(tmp_path, capsys):
    """A synthetic take's composites as footage (one image folder per camera, plates given): ``track --footage``
    at half the width tracks on masks of the scaled cameras' size, and a footage size that disagrees with the
    calibration stops before any frame is decoded."""
    import shutil

    from addon.tracking.observations import footage_views, silhouette_views
    from addon.tracking.synth import read_ground_truth

    take = tmp_path / "take"
    assert main(["synth", "--out", str(take), "--actions", "walk:8", "--cameras", "2", "--width", "160",
                 "--height", "120", "--seed", "3"]) == 0
    calibration = next(take.glob("calibration.*"))
    rig = read_calibration(calibration)
    footage, plates = tmp_path / "footage", tmp_path / "plates"
    plates.mkdir()
    for name in rig.names:
        shutil.copytree(take / name / "composite", footage / name)
        shutil.copy(take / name / "background.png", plates / f"{name}.png")
    truth = silhouette_views(take, rig)
    masks, seen, flags = footage_views(footage, rig, plates, count=8, width=80)
    assert flags == {}
    assert masks.shape == (8, 2, 60, 80) and [(c.width, c.height) for c in seen] == [(80, 60)] * 2
    small = np.stack([[cv2.resize(truth[t, c].astype(np.uint8), (80, 60)) > 0 for c in range(2)] for t in range(8)])
    assert np.mean([iou(masks[t, c], small[t, c]) for t in range(8) for c in range(2)]) > 0.8
    capsys.readouterr()
    out = tmp_path / "tracked"
    assert main(["track", "--footage", str(footage), "--backgrounds", str(plates), "--calibration", str(calibration),
                 "--init-pose", str(take / "ground_truth.npz"), "--width", "80", "--frames", "4", "--preset", "HPF",
                 "--evaluations", "150", "--no-blend", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "4 frames × 2 cameras (80×60)" in printed and "background subtraction 4/4 frames" in printed
    with np.load(out / "track.npz") as result:
        error = np.linalg.norm(result["joint_positions"] - read_ground_truth(take).joint_positions[:4], axis=-1)
    assert error.mean() < 0.1  # metres: the track stays on the body
    wrong = tmp_path / "wrong.toml"
    from addon.body.calibration_io import write_calibration

    write_calibration(wrong, type(rig)([c.scaled(168, 126) for c in rig]), "pose2sim")
    assert main(["track", "--footage", str(footage), "--calibration", str(wrong), "--init-pose",
                 str(take / "ground_truth.npz"), "--out", str(tmp_path / "refused")]) == 2
    assert "frames are 160×120, the calibration says 168×126" in capsys.readouterr().err


@pytest.mark.bpy
def test_prepare_silhouettes_operator(take, tmp_path):
    bpy = pytest.importorskip("bpy")
    import addon.ui
    from addon.body.calibration_io import write_calibration

    folder, rig, truth = take
    calibration = tmp_path / "calib.toml"
    write_calibration(calibration, rig, "pose2sim")
    addon.ui.register()
    try:
        assert bpy.ops.articula.prepare_silhouettes(footage=str(folder), calibration=str(calibration),
                                                    output=str(tmp_path / "out"), frames=20) == {"FINISHED"}
        with pytest.raises(RuntimeError, match="choose the footage folder"):
            bpy.ops.articula.prepare_silhouettes(calibration=str(calibration), output=str(tmp_path / "none"))
    finally:
        addon.ui.unregister()
    masks = read_silhouettes(tmp_path / "out" / "cam_1" / "silhouette")
    assert masks.shape == (20, H, W) and iou(masks[4], truth[4]) > 0.85
    assert not (tmp_path / "none").exists()


def test_cameras_of_different_sizes_share_one_canvas_through_to_the_likelihood(tmp_path):
    """cam_1's frames are 8 px narrower than calibrated (a centred crop): with --size-policy crop its
    camera is 152 px wide, its masks sit in the top-left of the 160 px canvas, and the likelihood takes them."""
    from addon.body.skeleton import default_skeleton
    from addon.tracking.likelihood import SilhouetteLikelihood
    from addon.tracking.observations import footage_views
    from addon.tracking.render import CapsuleRenderer

    frames = [scene(t)[1] for t in range(T)]
    write_folder(tmp_path / "footage" / "cam_0", frames)
    write_folder(tmp_path / "footage" / "cam_1", [f[:, 4:-4] for f in frames])
    rig = default_ring(2, width=W, height_px=H)
    masks, seen, _ = footage_views(tmp_path / "footage", rig, size_policy="crop")
    assert masks.shape == (T, 2, H, W) and [c.width for c in seen] == [W, W - 8]
    assert not masks[:, 1, :, W - 8:].any()
    assert iou(masks[12, 1, :, :W - 8], scene(12)[2][:, 4:-4]) > 0.85
    skeleton = default_skeleton()
    likelihood = SilhouetteLikelihood(masks[0], skeleton, skeleton.default_lengths, CapsuleRenderer(skeleton, seen),
                                      seen)
    assert np.isfinite(likelihood.cost(skeleton.rest_pose()[None])).all()


def test_a_view_without_foreground_is_flagged_and_left_out(tmp_path):
    from addon.tracking.observations import footage_views

    write_folder(tmp_path / "footage" / "cam_0", [scene(t)[1] for t in range(T)])
    write_folder(tmp_path / "footage" / "cam_1", [scene(t, subject=False)[1] for t in range(T)])  # nobody there
    rig = default_ring(2, width=W, height_px=H)
    masks, _, flags = footage_views(tmp_path / "footage", rig)
    assert set(flags) == {"cam_1"} and "no foreground" in flags["cam_1"]
    assert not masks[:, 1].any() and masks[:, 0].any()


def test_the_estimated_plate_drops_a_ghost_that_moves_where_the_median_keeps_it(tmp_path):
    """A striped block over one place in 60 % of the frames, its stripes sliding (a person standing
    there but moving): the median keeps it, the mode over still samples gives the wall."""
    rng = np.random.default_rng(3)
    wall = cv2.GaussianBlur(rng.uniform(0, 255, (60, 80, 3)).astype(np.float32), (0, 0), 3).astype(np.uint8)
    folder = tmp_path / "cam"
    folder.mkdir()
    for t in range(40):
        frame = wall.copy()
        if t < 24:
            stripes = ((np.arange(30)[None, :] + 3 * t) // 4 % 2 * 40 + 200).astype(np.uint8)
            frame[15:45, 25:55] = np.repeat(stripes, 30, axis=0)[..., None]
        cv2.imwrite(str(folder / f"{t:04d}.png"), frame[..., ::-1])
    footage = Footage.open(folder)
    plate = estimate_plate(footage, samples=40).astype(int)
    ghost = np.abs(plate - wall.astype(int))[15:45, 25:55].mean()
    median = np.median(np.stack([f for f in footage.frames()]), axis=0).astype(int)
    assert np.abs(median - wall.astype(int))[15:45, 25:55].mean() > 40  # the median keeps the block
    assert ghost < 4, ghost
    assert np.abs(plate - wall.astype(int)).mean() < 2
    assert estimate_plate(footage, size=(40, 30)).shape == (30, 40, 3)


def test_a_real_like_take_has_distortion_a_second_body_no_plate_drift_and_a_camera_off_its_size(tmp_path):
    from addon.body.body_mesh import default_body_mesh
    from addon.body.procedural import walk
    from addon.body.skeleton import default_skeleton
    from addon.tracking.render import FastRenderer
    from addon.tracking.synth import RealLike, read_ground_truth, real_like_take

    skeleton = default_skeleton()
    poses, other = walk(skeleton, 6), walk(skeleton, 6)
    other[:, 0] += 1.0
    rig = default_ring(2, width=96, height_px=72)
    renderer = FastRenderer()
    try:
        summary = real_like_take(tmp_path / "take", poses, other, skeleton, default_body_mesh(skeleton), rig, renderer,
                                 seed=2, options=RealLike(off_px=8))
        with pytest.raises(InputError, match="off_px"):
            real_like_take(tmp_path / "bad", poses, other, skeleton, default_body_mesh(skeleton), rig, renderer,
                           options=RealLike(off_px=7))
    finally:
        renderer.release()
    take = tmp_path / "take"
    calibrated = read_calibration(next(take.glob("calibration.*")))
    assert all(np.allclose(camera.dist, RealLike().distortion) for camera in calibrated)
    assert summary["real_like"]["off_px"] == 8 and len(read_ground_truth(take).poses) == 6
    footage = {name: Footage.open(take / "footage" / name) for name in rig.names}
    assert not list((take / "footage").rglob("background.png"))  # no plate beside the footage
    assert footage[rig.names[0]].size == (96, 72) and footage[rig.names[1]].size == (88, 72)
    with pytest.raises(InputError, match="frames are 88×72, the calibration says 96×72"):
        check_footage(footage, calibrated)
    seen, _ = check_footage(footage, calibrated, size_policy="crop")
    assert seen[rig.names[1]].width == 88
    frame = next(footage[rig.names[0]].frames(2, 1)).astype(int)
    first = cv2.imread(str(take / rig.names[0] / "composite" / "000003.png"))[..., ::-1].astype(int)
    body = cv2.imread(str(take / rig.names[0] / "silhouette" / "000003.png"), cv2.IMREAD_GRAYSCALE) > 0
    assert (np.abs(frame - first).max(axis=2)[~body] > 40).mean() > 0.005  # the second body, over the wall
