"""Short sequences, orientation-aware tests, silhouette input from the CLI, the rendered silhouette set."""

import json
import re
import warnings

import cv2
import numpy as np
import pytest
from test_recognition_classifiers import oscillators

from addon.body.errors import InputError
from addon.recognition.forest import ORIENTED, PhaseSpaceForest, swept_areas
from addon.recognition.models import load_recogniser, save_recogniser
from addon.recognition.pipeline import training_segments
from addon.recognition.timeline import recognise
from headless_runner.cli import main


@pytest.mark.parametrize("frames", [10, 11, 14, 20])
def test_forest_shrinks_to_the_shortest_sequence_and_records_it(frames, tmp_path):
    X, y = oscillators(n_per_class=4, seed=3)
    short = [Z[:frames] for Z in X]
    forest = PhaseSpaceForest(n_trees=3, patch_length=15, m=4, random_state=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        forest.fit(short, y, sources=[f"take.npz, frames 0–{frames - 1}"] * len(short))
    assert (forest.embedder_.m_ - 1) * int(forest.embedder_.delays_.max()) + forest.patch_length_ <= frames
    message = " ".join(str(w.message) for w in caught)
    assert f"take.npz, frames 0–{frames - 1} has {frames} frames" in message and f"L={forest.patch_length_}" in message
    for length in (3, 10, frames, 60):  # shorter test sequences than the patch are padded, never refused
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            assert forest.frame_proba(X[0][:length]).shape == (length, 4)
            assert forest.predict([X[0][:length]])[0] in forest.classes_
    path = save_recogniser(tmp_path / "short.npz", forest)
    loaded, _ = load_recogniser(path)
    assert loaded.patch_length_ == forest.patch_length_ and loaded.embedder_.m_ == forest.embedder_.m_
    np.testing.assert_allclose(loaded.frame_proba(X[1]), forest.frame_proba(X[1]))


def test_tracker_like_copies_keep_the_labels_and_add_noise():
    from addon.body import procedural
    from addon.body.skeleton import default_skeleton
    from addon.recognition.pipeline import tracker_like_copies

    poses = procedural.walk(default_skeleton(), frames=60)
    labels = np.array(["walk"] * 60)
    takes = tracker_like_copies(poses, labels, 30.0, 3, seed=1)
    assert len(takes) == 4 and takes[0][0] is poses and all((lab == labels).all() for _, lab in takes)
    errors = [np.degrees(np.sqrt(np.mean((take[:, 6:] - poses[:, 6:]) ** 2))) for take, _ in takes[1:]]
    assert all(4.0 < e < 30.0 for e in errors) and len({round(e, 6) for e in errors}) == 3  # degrees RMS
    again = tracker_like_copies(poses, labels, 30.0, 3, seed=1)
    assert all(np.array_equal(a[0], b[0]) for a, b in zip(takes, again))


def test_too_short_training_segments_are_named_by_file_and_frames():
    values = np.random.default_rng(0).random((12, 3))
    labels = np.array(["walk"] * 2 + ["wave"] * 10)
    segments, seg_labels, sources = training_segments([(values, labels)], names=["take.npz"])
    assert sources == ["take.npz, frames 0–1 (walk)", "take.npz, frames 2–11 (wave)"]
    with pytest.raises(InputError, match=r"take.npz, frames 0–1 \(walk\): the sequence has 2 frames"):
        PhaseSpaceForest(n_trees=2).fit(segments, seg_labels, sources=sources)


def test_swept_area_is_the_signed_loop_area():
    t = np.linspace(0, 2 * np.pi, 65)
    x, y = np.cos(t), np.sin(t)  # counter-clockwise unit circle
    loop = np.stack([x, y], -1)[None]  # 1×L×2
    area = swept_areas(loop[:, :, :1], loop[:, :, 1:], np.array([0]), np.array([64]))
    assert area[0, 0] == pytest.approx(np.pi, rel=0.01)
    reverse = swept_areas(loop[:, ::-1, :1], loop[:, ::-1, 1:], np.array([0]), np.array([64]))
    assert reverse[0, 0] == pytest.approx(-np.pi, rel=0.01)
    half = swept_areas(loop[:, :, :1], loop[:, :, 1:], np.array([0]), np.array([32]))  # half disc
    assert half[0, 0] == pytest.approx(np.pi / 2, rel=0.01)


def _loops(n, seed, clockwise):
    """Noisy two-channel loops of any phase and tempo, drawn one way round, with three distractors."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        T = int(rng.integers(40, 70))
        phase = 2 * np.pi * 0.05 * rng.uniform(0.8, 1.2) * np.arange(T) + rng.uniform(0, 2 * np.pi)
        sign = -1.0 if clockwise else 1.0
        Z = np.column_stack([np.cos(phase), sign * np.sin(phase), rng.standard_normal((T, 3))])
        out.append(Z + 0.1 * rng.standard_normal(Z.shape))
    return out


def test_area_tests_tell_a_loop_from_its_reverse():
    X = _loops(12, 0, False) + _loops(12, 1, True)
    y = np.array(["ccw"] * 12 + ["cw"] * 12)
    tests = _loops(10, 2, False) + _loops(10, 3, True)
    truth = np.array(["ccw"] * 10 + ["cw"] * 10)
    forest = PhaseSpaceForest(n_trees=10, patch_length=9, m=2, modes=ORIENTED, random_state=0).fit(X, y)
    assert np.mean(forest.predict(tests) == truth) >= 0.9
    assert forest.selection_counts()["modes"]["area"] > 0


def _mask_folder(folder, kind, frames, rng):
    """A stick figure in 48×40 PNG masks: ``raise`` lifts and lowers an arm, ``squat`` bends down."""
    folder.mkdir(parents=True)
    phase = 2 * np.pi * np.arange(frames) / rng.uniform(14, 20) + rng.uniform(0, 2 * np.pi)
    for t in range(frames):
        image = np.zeros((48, 40), np.uint8)
        top = 6 + (round(6 * (1 + np.sin(phase[t]))) if kind == "squat" else 0)
        cv2.rectangle(image, (17, top), (23, 44), 255, -1)
        if kind == "raise":
            angle = 0.9 * np.sin(phase[t])
            cv2.line(image, (20, 16), (int(20 + 14 * np.cos(angle)), int(16 - 14 * np.sin(angle))), 255, 3)
        cv2.imwrite(str(folder / f"{t:04d}.png"), image)


def test_runner_trains_and_recognises_silhouette_folders(tmp_path, capsys):
    rng = np.random.default_rng(0)
    inputs, labels = [], []
    for i, kind in enumerate(["raise", "squat"] * 3):
        _mask_folder(tmp_path / f"take{i}", kind, 40, rng)
        (tmp_path / f"take{i}.json").write_text(json.dumps([{"label": kind, "start": 0, "end": 40}]))
        inputs.append(str(tmp_path / f"take{i}"))
        labels.append(str(tmp_path / f"take{i}.json"))
    model = tmp_path / "silhouettes.npz"
    assert main(["train-actions", *inputs, "--labels", *labels, "--trees", "5", "--patch", "9",
                 "--out", str(model)]) == 0
    trained = re.search(r"6 labelled segments of 2 actions, (\d+) channels at 25 fps", capsys.readouterr().out)
    assert trained and 11 < int(trained.group(1)) <= 37  # the thesis' 11, the extremities and reach points that vary
    for kind in ("raise", "squat"):
        _mask_folder(tmp_path / f"test_{kind}", kind, 50, rng)
        result = tmp_path / f"{kind}.json"
        assert main(["recognize", str(model), str(tmp_path / f"test_{kind}"), "--out", str(result)]) == 0
        intervals = json.loads(result.read_text())["intervals"]
        covered = sum(iv["end"] - iv["start"] for iv in intervals if iv["label"] == kind)
        assert covered >= 0.8 * 50
    _, _ = load_recogniser(model)
    assert main(["recognize", str(model), str(tmp_path / "absent"), "--out", str(tmp_path / "x.json")]) == 2
    assert "absent: no such file or folder" in capsys.readouterr().err


def test_runner_help_documents_inputs_and_label_files(capsys):
    with pytest.raises(SystemExit):
        main(["train-actions", "--help"])
    text = capsys.readouterr().out
    assert "a folder of mask images" in text and "'features'" in text and '"label": "walk"' in text


def test_forest_timeline_on_a_short_take():
    X, y = oscillators(n_per_class=4, seed=5)
    forest = PhaseSpaceForest(n_trees=3, patch_length=15, random_state=0).fit(X, y)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        intervals, proba = recognise(forest, X[0][:10])
    assert proba.shape == (10, 4) and sum(iv.end - iv.start for iv in intervals) == 10


@pytest.mark.slow
def test_rendered_silhouette_set_has_its_classes_and_subjects():
    from addon.recognition.silhouette_set import silhouette_action_set

    try:
        features, labels, groups = silhouette_action_set(subjects=2, takes=1, classes=("wave1", "circle_cw"))
    except InputError as error:  # no headless OpenGL here
        pytest.skip(str(error))
    assert [f.shape[1] for f in features] == [37] * 4 and min(len(f) for f in features) >= 28  # 11 + 22 + 2 × 2 channels
    assert labels.tolist() == ["wave1", "circle_cw"] * 2 and groups.tolist() == [0, 0, 1, 1]
    assert not np.allclose(features[0][:28], features[2][:28])  # two subjects, two manners


def _figures(scale):
    """Masks of a blocky figure 40·scale pixels tall: its right arm out sideways at shoulder height in
    frames 0–3, raised beside the head, past its top, in frame 4."""
    masks = np.zeros((5, 60 * scale, 60 * scale), bool)
    s = scale
    masks[:, 10 * s:50 * s, 27 * s:33 * s] = True  # head, trunk and legs
    masks[:4, 17 * s:20 * s, 33 * s:48 * s] = True
    masks[4, 2 * s:18 * s, 33 * s:36 * s] = True
    return masks


def test_extremity_features_measure_the_arm_and_carry_across_sizes():
    from addon.recognition.features import (
        SILHOUETTE_FEATURE_SETS,
        THESIS_SILHOUETTE_NAMES,
        silhouette_features,
    )

    small, big = (silhouette_features(_figures(scale), "extremities") for scale in (1, 3))
    out, up = (dict(zip(small.names, small.values[t])) for t in (0, 4))
    assert small.names[:11] == THESIS_SILHOUETTE_NAMES and len(small.names) > 11  # the thesis' measures first
    assert out["head_right"] > 0.3 and up["head_right"] < 0.15  # the arm out reaches far right at shoulder height
    assert up["top"] > out["top"] + 0.1 and up["above_shoulders"] > out["above_shoulders"]  # the raised hand
    assert up["near_right_top"] > out["near_right_top"] + 0.15
    extra = [i for i, n in enumerate(small.names) if n not in THESIS_SILHOUETTE_NAMES]
    assert np.abs(big.values[:, extra] - small.values[:, extra]).max() < 0.05  # in silhouette heights, not pixels
    assert big.values[0, small.names.index("width")] > 2.5 * out["width"]  # the thesis' measures stay in pixels
    assert set(SILHOUETTE_FEATURE_SETS) >= {"thesis", "extremities"}
    with pytest.raises(InputError, match="unknown silhouette features 'edges'"):
        silhouette_features(_figures(1), "edges")


def test_tracked_motion_noise_errs_most_on_the_arms_and_holds_a_per_take_offset():
    from addon.body import procedural
    from addon.body.skeleton import default_skeleton
    from addon.recognition.datasets import TrackerNoise, tracked_motion_noise

    skeleton = default_skeleton()
    poses = procedural.walk(skeleton, frames=300)
    noise = tracked_motion_noise(skeleton)
    error = np.degrees(noise.apply(poses, 30.0, np.random.default_rng(0))[:, 6:] - poses[:, 6:])
    arms = np.array(["shoulder" in n or "elbow" in n for n in skeleton.dof_names[6:]])
    rms = np.sqrt(np.mean(error ** 2, axis=0))
    assert rms[arms].mean() > 2 * rms[~arms].mean() and 5 < rms[~arms].mean() < 30
    assert np.abs(error.mean(0)).mean() > 3  # a constant part per DOF and take, not only zero-mean noise
    again = noise.apply(poses, 30.0, np.random.default_rng(0))
    assert np.array_equal(again, noise.apply(poses, 30.0, np.random.default_rng(0)))
    with pytest.raises(InputError, match="dof_gains needs"):
        TrackerNoise(dof_gains=(1.0, 2.0)).apply(poses, 30.0, np.random.default_rng(0))


def test_default_silhouette_features_and_forest_fit_ten_frame_takes(tmp_path):
    from addon.recognition.features import silhouette_features
    from addon.tracking.observations import read_silhouettes

    rng = np.random.default_rng(4)
    takes, y = [], []
    for i, kind in enumerate(["raise", "squat"] * 6):
        _mask_folder(tmp_path / f"take{i}", kind, 10, rng)
        takes.append(silhouette_features(read_silhouettes(tmp_path / f"take{i}")).values)
        y.append(kind)
    forest = PhaseSpaceForest(n_trees=10, max_depth=8, patch_length=25, m=4, modes=ORIENTED, vote="mean",
                              random_state=0)  # the silhouette benchmark's forest
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        forest.fit(takes[:8], np.array(y[:8]))
        assert forest.min_length <= 10
        assert np.mean(forest.predict(takes[8:]) == np.array(y[8:])) >= 0.75


def _circle_masks(clockwise, rng, frames=48, radius=10):
    """A blocky figure 60 pixels tall whose right hand (a 5×5 block) draws one circle of ``radius``
    pixels above and right of the centroid, clockwise or counter-clockwise as the image shows it,
    from any start on the circle."""
    masks = np.zeros((frames, 90, 90), bool)
    masks[:, 15:75, 40:50] = True  # head, trunk and legs
    start = rng.uniform(0, 2 * np.pi)
    theta = start + (-1 if clockwise else 1) * 2 * np.pi * np.arange(frames) / (frames - 1)
    for t, angle in enumerate(theta):
        x, y = round(68 + radius * np.cos(angle)), round(30 - radius * np.sin(angle))  # image rows grow down
        masks[t, y - 2:y + 3, x - 2:x + 3] = True
        masks[t, y:y + 2, 50:x] = True  # the arm from the shoulder
    return masks


def test_reach_points_follow_the_hand_and_their_area_is_the_loop_orientation():
    from addon.recognition.features import silhouette_features

    rng = np.random.default_rng(5)
    for clockwise in (True, False):
        for _ in range(3):
            features = silhouette_features(_circle_masks(clockwise, rng), "reach")
            assert features.groups[-2:] == [2, 2] and sum(features.groups) == features.values.shape[1]
            f = dict(zip(features.names, features.values.T))
            x, y = f["top_right_reach_x"], f["top_right_reach_y"]
            # the hand's rightmost column 70 + 10·cos, the centroid near column 47, the figure 60 pixels tall
            assert 0.15 < x.min() < 0.3 and 0.5 < x.max() < 0.65 and np.ptp(x) == pytest.approx(20 / 60, abs=0.05)
            assert np.ptp(y) == pytest.approx(20 / 60, abs=0.06)
            area = swept_areas(x[None, :, None], y[None, :, None], np.array([0]), np.array([len(x) - 1]))[0, 0]
            assert (area < 0) == clockwise  # x right, y up: counter-clockwise is positive
            assert abs(area) == pytest.approx(np.pi * (10 / 60) ** 2, rel=0.25)  # π r², in silhouette heights²


def _hopping_figure(scale, hops):
    """A blocky figure 40·scale pixels tall over 20 frames, its legs scissoring (one foot always down),
    lifted whole by ``hops[t]``·scale pixels in frame t."""
    s = scale
    masks = np.zeros((20, 70 * s, 60 * s), bool)
    for t in range(20):
        lift = hops.get(t, 0) * s
        top = 20 * s - lift
        masks[t, top:top + 25 * s, 27 * s:33 * s] = True  # head and trunk
        stride = (t % 4) * s  # the legs apart by 0–3 pixels, a foot on the ground throughout
        masks[t, top + 25 * s:top + 40 * s, 27 * s - stride:29 * s - stride] = True
        masks[t, top + 25 * s:top + 40 * s, 31 * s + stride:33 * s + stride] = True
    return masks


def test_ground_measures_see_a_hop_that_the_centroid_aligned_measures_miss():
    from addon.recognition.features import THESIS_SILHOUETTE_NAMES, silhouette_features

    hops = {5: 4, 6: 8, 7: 4, 15: 6}
    for scale in (1, 3):
        features = silhouette_features(_hopping_figure(scale, hops), "ground")
        assert features.names[-2:] == ["clearance", "rise"] and sum(features.groups) == features.values.shape[1]
        f = dict(zip(features.names, features.values.T))
        for t in range(20):  # in figure heights: 8 pixels of a 40-pixel figure are 0.2
            assert f["clearance"][t] == pytest.approx(hops.get(t, 0) / 40, abs=0.01 / scale + 1e-9)
            assert f["rise"][t] == pytest.approx(hops.get(t, 0) / 40, abs=0.03)
        thesis = features.values[:, [features.names.index(n) for n in THESIS_SILHOUETTE_NAMES]]
        assert np.allclose(thesis[6], thesis[2])  # same stride, 8 pixels up: the §4.6.2 measures are blind to it


def test_area_tests_read_an_image_points_own_loop_among_distractors(tmp_path):
    rng = np.random.default_rng(6)

    def takes(n, clockwise):
        out = []
        for _ in range(n):
            T = int(rng.integers(40, 60))
            phase = 2 * np.pi * 0.05 * rng.uniform(0.8, 1.2) * np.arange(T) + rng.uniform(0, 2 * np.pi)
            point = np.column_stack([np.cos(phase), (-1 if clockwise else 1) * np.sin(phase)])
            out.append(np.column_stack([rng.standard_normal((T, 16)), point + 0.1 * rng.standard_normal((T, 2))]))
        return out

    X, y = takes(10, False) + takes(10, True), np.array(["ccw"] * 10 + ["cw"] * 10)
    tests, truth = takes(10, False) + takes(10, True), np.array(["ccw"] * 10 + ["cw"] * 10)
    forest = PhaseSpaceForest(n_trees=10, patch_length=9, m=1, modes=ORIENTED, groups=(1,) * 16 + (2,),
                              random_state=0).fit(X, y)
    assert np.mean(forest.predict(tests) == truth) >= 0.9
    area = forest.mode_ == forest.modes_.index("area")
    own = area & (forest.idx1_[:, 0] >= 16) & (forest.idx2_[:, 0] >= 16)  # the point's x against its y
    assert own.sum() > 0.5 * area.sum() > 0  # the loop's own pair wins where an area test splits
    loaded, _ = load_recogniser(save_recogniser(tmp_path / "points.npz", forest))
    np.testing.assert_allclose(loaded.frame_proba(tests[0]), forest.frame_proba(tests[0]))
    with pytest.raises(InputError, match="groups must be widths 1, 2 or 3"):
        PhaseSpaceForest(groups=(1,) * 14 + (4,)).fit(X, y)
