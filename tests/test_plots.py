"""Report figures from a small synthetic result: sizes, not blank, stable bytes; overlays mark the joints
at their projected pixels."""

import cv2
import numpy as np
import pytest

from addon.body.cameras import default_ring
from addon.body.intervals import Interval
from addon.body.procedural import walk
from addon.body.skeleton import default_skeleton
from addon.reports import overlays, plots
from addon.tracking.render import CapsuleRenderer

FRAMES = 30
SKELETON = default_skeleton()


def decoded(png):
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None
    return image


def not_blank(image):
    """More than a background and a few lines: many distinct colours, and ink over a real share of it."""
    colours = len(np.unique(image.reshape(-1, 3), axis=0))
    ink = np.mean(np.any(image < 200, axis=-1))
    return colours > 20 and ink > 0.02


def figures():
    rng = np.random.default_rng(0)
    error = 30 + 10 * np.sin(np.arange(FRAMES) / 4)
    truth = [Interval("walk", 0, 15), Interval("wave", 15, FRAMES)]
    recognised = [Interval("walk", 0, 17, 0.9), Interval("wave", 17, FRAMES, 0.4)]
    behaviours = [Interval("B1", 0, 12), Interval("B2", 12, FRAMES)]
    return {
        "error": (plots.time_series({"mean": error, "worst": 2 * error}, "joint error", "joint error (mm)",
                                    flagged=[3, 4], fps=30), (300, 720)),
        "heat": (plots.heat_map(rng.random((SKELETON.n_joints, FRAMES)) * 50, SKELETON.joint_names, "spread",
                                "spread (mm)"), (90 + 16 * SKELETON.n_joints, 720)),
        "survival": (plots.small_multiples({f"layer {k + 1}": rng.random(FRAMES) for k in range(5)}, "survival",
                                           "survival rate", references=[(0.1, "review below 0.1", "red")]),
                     (60 + 3 * 110, 720)),
        "confusion": (plots.confusion(np.array([[12, 3], [1, 14]]), ["walk", "wave"]), (290, 380)),
        "timeline": (plots.timeline({"true action": truth, "recognised action": recognised, "behaviour": behaviours},
                                    FRAMES, "actions and behaviours", fps=30), (110 + 3 * 34 + 2 * 20, 720)),
    }


@pytest.mark.parametrize("name", ["error", "heat", "survival", "confusion", "timeline"])
def test_each_figure_has_its_size_is_not_blank_and_is_stable(name):
    png, (height, width) = figures()[name]
    image = decoded(png)
    assert image.shape == (height, width, 3)
    assert not_blank(image)
    assert png == figures()[name][0]  # no timestamps: the same inputs give the same bytes
    assert b"Software" not in png and b"tIME" not in png


def test_overlay_marks_the_joints_at_their_projected_pixels():
    rig = default_ring(2, width=320, height_px=240)
    pose = walk(SKELETON, frames=1, fps=30)
    silhouette = CapsuleRenderer(SKELETON, rig)(pose, SKELETON.default_lengths)[0, 0]
    pixels = rig[0].project(SKELETON.joint_positions(pose, SKELETON.default_lengths))[0]
    image = overlays.draw_overlay(np.zeros((240, 320, 3), np.uint8), silhouette, pixels, SKELETON)
    assert image.shape == (240, 320, 3)
    marked = np.all(image == overlays.JOINT, axis=-1)
    for x, y in pixels:
        assert marked[int(round(y)), int(round(x))]
    # each isolated joint marker is centred on its projection within a pixel
    count, labels, _, centres = cv2.connectedComponentsWithStats(marked.astype(np.uint8))
    for x, y in pixels:
        blob = labels[int(round(y)), int(round(x))]
        members = [p for p in pixels if labels[int(round(p[1])), int(round(p[0]))] == blob]
        if len(members) == 1:
            assert np.linalg.norm(centres[blob] - (x, y)) <= 1.0
    outline = np.all(image == overlays.OUTLINE, axis=-1)
    edge = cv2.morphologyEx(silhouette.astype(np.uint8), cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
    assert (outline & edge).sum() > 0.5 * outline.sum() > 0  # the outline follows the model's silhouette


def test_contact_sheet_has_a_cell_per_frame_and_camera_with_the_review_border():
    rig = default_ring(3, width=320, height_px=240)
    poses = walk(SKELETON, frames=12, fps=30)
    overlay = overlays.TrackOverlay(SKELETON, poses, SKELETON.default_lengths, rig, errors_mm=np.full(12, 42.0),
                                    flagged={5: ["bimodal"]})
    rows = overlays.sheet_frames(12, 5)
    assert rows == [0, 5, 10, 11]
    pictures = [[np.full((240, 320, 3), 90, np.uint8)] * len(rows) for _ in rig]
    sheet = overlays.contact_sheet(overlay, CapsuleRenderer(SKELETON, rig), pictures, rows, cell_width=160)
    assert sheet.shape == (24 + 4 * (120 + 4), 96 + 3 * (160 + 4), 3)
    assert not_blank(sheet)
    cell = lambda r, c: sheet[24 + r * 124:24 + r * 124 + 120, 96 + c * 164:96 + c * 164 + 160]  # noqa: E731
    assert np.all(cell(1, 0)[60, :2] == overlays.REVIEW) and not np.any(np.all(cell(0, 0) == overlays.REVIEW, -1))
    assert np.all(cell(0, 1) == overlays.JOINT, axis=-1).any()


def test_overlay_videos_have_every_frame_at_the_footage_size(tmp_path):
    from addon.tracking.footage import Footage

    rig = default_ring(2, width=160, height_px=120)
    poses = walk(SKELETON, frames=6, fps=30)
    for camera in rig:
        (tmp_path / "footage" / camera.name).mkdir(parents=True)
        for t in range(6):
            cv2.imwrite(str(tmp_path / "footage" / camera.name / f"{t:06d}.png"), np.full((120, 160, 3), 60, np.uint8))
    footage = {name: Footage.open(tmp_path / "footage" / name) for name in rig.names}
    overlay = overlays.TrackOverlay(SKELETON, poses, SKELETON.default_lengths, rig)
    paths = overlays.write_overlay_videos(overlay, CapsuleRenderer(SKELETON, rig), footage, tmp_path / "videos")
    for path in paths.values():
        video = Footage.open(path)
        assert (video.width, video.height, video.frame_count) == (160, 120, 6)
        assert next(video.frames(2, 1)).max() > 100  # the outline and joints are in the picture
