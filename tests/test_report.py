"""HTML run reports: built from a real small synth + track run, PNGs embedded and decodable, bad inputs named."""

import base64
import json
import re

import cv2
import numpy as np
import pytest

from headless_runner.cli import main

pytestmark = pytest.mark.bpy


@pytest.fixture(scope="module")
def run(tmp_path_factory, runner):
    """A 40-frame walk/wave synth take, 6 tracked frames, recognition/evaluation/segmentation JSON beside it."""
    folder = tmp_path_factory.mktemp("run")
    runner("synth", "--out", folder / "take", "--actions", "walk:20,wave:20", "--cameras", "2",
           "--width", "160", "--height", "120", check=True)
    runner("track", "--synth", folder / "take", "--preset", "HPF", "--frames", "6", "--evaluations", "300",
           "--no-blend", "--out", folder / "tracked", check=True)
    (folder / "intervals.json").write_text(json.dumps({"intervals": [
        {"label": "walk", "start": 0, "end": 22, "confidence": 0.8}, {"label": "wave", "start": 22, "end": 40}]}))
    (folder / "evaluation.json").write_text(json.dumps(
        {"classes": ["walk", "wave"], "confusion": [[5, 1], [0, 6]], "overall": 0.917, "class_average": 0.917}))
    (folder / "segmentation.json").write_text(json.dumps({"n_behaviours": 2, "intervals": [
        {"label": "0", "start": 0, "end": 18, "confidence": 1.0}, {"label": "1", "start": 18, "end": 40}]}))
    return folder


def _images(page):
    """The embedded PNGs of a page, decoded."""
    return [cv2.imdecode(np.frombuffer(base64.b64decode(data), np.uint8), cv2.IMREAD_COLOR)
            for data in re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)]


@pytest.mark.slow
def test_full_report_has_every_section_and_valid_pngs(run):
    out = run / "report.html"
    assert main(["report", "--out", str(out), "--track", str(run / "tracked"), "--truth", str(run / "take"),
                 "--recognition", str(run / "intervals.json"), "--evaluation", str(run / "evaluation.json"),
                 "--segmentation", str(run / "segmentation.json"), "--title", "Walk & wave",
                 "--footage", str(run / "take"), "--every", "2", "--videos", str(run / "videos")]) == 0
    page = out.read_text(encoding="utf-8")
    headings = ("Overview", "Tracking", "Tracking error", "Uncertainty", "Survival rates", "Timeline", "Recognition",
                "Confusion matrix", "Segmentation")
    positions = [page.index(f">{heading}</h") for heading in headings]
    assert positions == sorted(positions)  # the contact sheet opens the page
    assert "<title>Walk &amp; wave</title>" in page
    assert not re.search(r'(src|href)="(?!data:)', page)  # one file: no external assets
    assert "frames agreeing with ground truth</th><td>95.0%" in page  # frames 20, 21 disagree
    for reason in ("no foreground in any view", "left/right ambiguity", "survival rate below 0.1"):
        assert f"<th>frames flagged: {reason}</th><td>" in page
    images = _images(page)
    assert len(images) == 6 and all(image is not None for image in images)
    sheet, error, heat, survival, timeline, confusion = images
    assert sheet.shape == (24 + 4 * (180 + 4), 96 + 2 * (240 + 4), 3)  # frames 0, 2, 4, 5 × 2 cameras
    assert error.shape == (300, 720, 3) and survival.shape[1] == 720
    assert heat.shape == (90 + 20 * 16, 720, 3)  # a row per joint
    assert timeline.shape == (110 + 3 * 34 + 2 * 20, 720, 3)  # truth, recognised, behaviours; two legend rows
    assert confusion.shape == (290, 380, 3)
    for camera in ("cam_0", "cam_1"):
        assert cv2.VideoCapture(str(run / "videos" / f"{camera}.mp4")).get(cv2.CAP_PROP_FRAME_COUNT) == 6
    assert (run / "videos" / "contact_sheet.png").exists()


@pytest.mark.slow
def test_sections_follow_the_inputs(run):
    out = run / "segmentation_only.html"
    assert main(["report", "--out", str(out), "--segmentation", str(run / "segmentation.json")]) == 0
    page = out.read_text(encoding="utf-8")
    assert ">Segmentation</h2>" in page and ">Tracking</h2>" not in page and ">Recognition</h2>" not in page
    assert len(_images(page)) == 1  # the timeline

    out = run / "track_only.html"
    assert main(["report", "--out", str(out), "--track", str(run / "tracked")]) == 0
    page = out.read_text(encoding="utf-8")
    assert ">Uncertainty</h3>" in page and "Tracking error" not in page  # no ground truth given
    assert len(_images(page)) == 2


@pytest.mark.parametrize("make_input, flag, message", [
    (lambda folder: folder / "missing.json", "--segmentation", "missing.json: file not found"),
    (lambda folder: _written(folder / "broken.json", "{not json"), "--recognition", "broken.json: not a JSON file"),
    (lambda folder: _written(folder / "no_intervals.json", "{}"), "--segmentation", "malformed intervals"),
    (lambda folder: _written(folder / "evaluation.json", '{"classes": ["a"], "confusion": [[1, 2]]}'),
     "--evaluation", "does not match 1 classes"),
    (lambda folder: folder, "--track", "summary.json: file not found"),
])
def test_bad_input_names_the_file(tmp_path, capsys, make_input, flag, message):
    out = tmp_path / "report.html"
    assert main(["report", "--out", str(out), flag, str(make_input(tmp_path))]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_overlays_need_the_track_and_the_cameras(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["report", "--out", str(tmp_path / "report.html"), "--segmentation", str(tmp_path / "s.json"),
              "--footage", str(tmp_path)])
    assert "overlays need --track, --footage and the cameras" in capsys.readouterr().err


def test_report_needs_an_input(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["report", "--out", str(tmp_path / "report.html")])
    assert "give at least one of" in capsys.readouterr().err


def _written(path, text):
    path.write_text(text)
    return path


def test_the_report_says_how_the_first_pose_was_found_from_the_hull_or_the_keypoints():
    from addon.reports.html import _first_pose

    hull = {"component": 0, "people_found": 2, "centre_m": [0.1, -0.2], "height_m": 1.7, "heading_deg": 90.0}
    keypoints = {"joints_triangulated": ["head", "lhip", "rhip"], "centre_m": [1.0, 2.0], "heading_deg": -20.4,
                 "keypoint_error_mm": 13.5}
    assert _first_pose({}) == "given"
    assert "person 0 of 2" in _first_pose({"first_pose": hull}) and "1.70 m tall" in _first_pose({"first_pose": hull})
    line = _first_pose({"first_pose": keypoints})
    assert "keypoints of frame 0: 3 joints" in line and "14 mm from the joints" in line and "-20°" in line


def test_the_loaded_track_carries_what_the_review_flags_read(run):
    from addon.reports.html import load_track
    from addon.tracking.review import saved_track_flags

    folder = run / "tracked"
    with np.load(folder / "track.npz") as data:
        arrays = dict(data)
    assert "uncovered_share" in arrays and "hypothesis_shift_mm" in arrays
    loaded = load_track(folder)
    assert {"hypothesis_shift_mm", "uncovered_share"} <= set(loaded)
    assert saved_track_flags(loaded) == saved_track_flags(arrays)  # the report flags what the track's arrays flag
