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
                 "--segmentation", str(run / "segmentation.json"), "--title", "Walk & wave"]) == 0
    page = out.read_text(encoding="utf-8")
    for heading in ("Tracking", "Tracking error", "Uncertainty", "Survival rates", "Recognition",
                    "Confusion matrix", "Segmentation"):
        assert f">{heading}</h" in page
    assert "<title>Walk &amp; wave</title>" in page
    assert not re.search(r'(src|href)="(?!data:)', page)  # one file: no external assets
    assert "frames agreeing with ground truth</th><td>95.0%" in page  # frames 20, 21 disagree
    for reason in ("no foreground in any view", "left/right ambiguity", "survival rate below 0.1"):
        assert f"<th>frames flagged: {reason}</th><td>" in page
    images = _images(page)
    assert len(images) == 7 and all(image is not None for image in images)
    error, heat, survival, survival_bars, recognised, confusion, behaviours = images
    assert error.shape == (320, 640, 3) and survival.shape == (320, 640, 3)
    assert heat.shape[1] == 720 and heat.shape[0] > 20 * 14  # a row per joint
    assert confusion.shape[0] == confusion.shape[1]
    assert recognised.shape[1] == behaviours.shape[1] == 720
    assert survival_bars.shape == (360, 640, 3)


@pytest.mark.slow
def test_sections_follow_the_inputs(run):
    out = run / "segmentation_only.html"
    assert main(["report", "--out", str(out), "--segmentation", str(run / "segmentation.json")]) == 0
    page = out.read_text(encoding="utf-8")
    assert ">Segmentation</h2>" in page and ">Tracking</h2>" not in page and ">Recognition</h2>" not in page
    assert len(_images(page)) == 1

    out = run / "track_only.html"
    assert main(["report", "--out", str(out), "--track", str(run / "tracked")]) == 0
    page = out.read_text(encoding="utf-8")
    assert ">Uncertainty</h3>" in page and "Tracking error" not in page  # no ground truth given
    assert len(_images(page)) == 3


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


def test_report_needs_an_input(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["report", "--out", str(tmp_path / "report.html")])
    assert "give at least one of" in capsys.readouterr().err


def _written(path, text):
    path.write_text(text)
    return path
