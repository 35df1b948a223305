"""Features (view invariance, silhouettes), recogniser files, continuous timelines, the runner's
train-actions / recognize commands, and mocap6 (skipped when ../shared is absent)."""

import json
import warnings

import numpy as np
import pytest
from conftest import FIXTURES as TEST_FIXTURES
from conftest import SHARED_DATA
from test_recognition_classifiers import oscillators

from addon.body import procedural
from addon.body.errors import InputError
from addon.body.intervals import intervals_from_labels, intervals_to_dicts
from addon.body.skeleton import default_skeleton
from addon.recognition.baselines import DTWNearestNeighbor
from addon.recognition.bodv import BagOfDelayVectorsClassifier
from addon.recognition.features import (
    FeatureSpec,
    pose_features,
    remove_yaw,
    silhouette_features,
)
from addon.recognition.forest import PhaseSpaceForest
from addon.recognition.models import load_recogniser, save_recogniser
from addon.recognition.timeline import merge_short_runs, recognise
from addon.recognition.trajectory import TrajectoryMatchingClassifier
from headless_runner.cli import main

MOCAP6 = SHARED_DATA / "mocap6" / "mocap6.mat"
FIXTURES = TEST_FIXTURES / "recognition"


def test_pose_features_are_view_invariant():
    skeleton = default_skeleton()
    poses = procedural.walk(skeleton, frames=40)
    turned = poses.copy()
    heading = 1.1
    c, s = np.cos(heading), np.sin(heading)
    turned[:, :2] = poses[:, :2] @ np.array([[c, s], [-s, c]]) + [3.0, -2.0]
    turned[:, 5] += heading
    spec = FeatureSpec(("angles", "tilt", "height", "positions"))
    a, b = pose_features(poses, skeleton, spec), pose_features(turned, skeleton, spec)
    np.testing.assert_allclose(a.values, b.values, atol=1e-9)
    assert sum(a.groups) == a.values.shape[1] and a.groups.count(3) == skeleton.n_joints - 1
    assert np.allclose(remove_yaw(turned)[:, :2], 0)
    knees = pose_features(poses, skeleton, FeatureSpec(("angles",), ("lknee", "rknee")))
    assert knees.names == ["lknee_rx", "rknee_rx"]
    with pytest.raises(InputError, match="unknown joints"):
        pose_features(poses, skeleton, FeatureSpec(("angles",), ("tail",)))


def test_silhouette_features_by_hand():
    mask = np.zeros((1, 20, 20), bool)
    mask[0, 4:16, 6:10] = True  # 12 tall × 4 wide; centroid (9.5, 7.5) → rounded (10, 8)
    f = dict(zip(silhouette_features(mask).names, silhouette_features(mask).values[0]))
    assert f["width"] == 4 and f["height"] == 12 and f["medial_height"] == 12
    assert f["top_left_width"] == 2 and f["top_left_height"] == 6  # rows 4–9, columns 6–7
    assert f["bottom_right_width"] == 2 and f["bottom_right_height"] == 6
    with pytest.raises(InputError, match="empty masks"):
        silhouette_features(np.zeros((2, 5, 5), bool))


@pytest.mark.parametrize("model", [
    PhaseSpaceForest(n_trees=2, patches_per_class=40, random_state=0),
    TrajectoryMatchingClassifier("svm", m=2), TrajectoryMatchingClassifier("weighted", m=1),
    BagOfDelayVectorsClassifier(n_words=6, m=2, clustering="ward", random_state=0), DTWNearestNeighbor()])
def test_recogniser_files_round_trip(model, tmp_path):
    X, y = oscillators(n_per_class=3, seed=0)
    model.fit(X, y)
    path = save_recogniser(tmp_path / "model.npz", model, {"names": ["a"], "fps": 30.0})
    loaded, settings = load_recogniser(path)
    np.testing.assert_allclose(loaded.predict_proba(X[:4]), model.predict_proba(X[:4]))
    assert settings == {"names": ["a"], "fps": 30.0} and type(loaded) is type(model)
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(InputError, match="not an Articula model"):
        load_recogniser(tmp_path / "other.npz")


@pytest.mark.parametrize("name", ["forest", "tm-svm", "tm-weighted", "bodv-ward", "dtw"])
def test_model_files_written_before_the_classifier_registry_still_load(name):
    """Files saved by the isinstance-chain models.py (fixtures) give the same probabilities.

    The SVM-based models refit their SVM from the stored training kernel when loaded; its one-vs-rest
    scores count pairwise votes, so a pairwise value near 0 may flip with the CPU's floating-point
    kernels (seen between two machines: one row of four). For those the labels must agree and the
    probabilities within 0.25; the others must agree to 1e-12."""
    X, _ = oscillators(n_per_class=3, seed=0)
    loaded, settings = load_recogniser(FIXTURES / f"{name}.npz")
    proba = loaded.predict_proba(X[:4])
    with np.load(FIXTURES / "expected_proba.npz") as expected:
        if name in ("tm-svm", "bodv-ward"):
            assert np.array_equal(proba.argmax(axis=1), expected[name].argmax(axis=1))
            np.testing.assert_allclose(proba, expected[name], atol=0.25)
            np.testing.assert_array_equal(load_recogniser(FIXTURES / f"{name}.npz")[0].predict_proba(X[:4]), proba)
        else:
            np.testing.assert_allclose(proba, expected[name], atol=1e-12)
    assert settings == {"names": ["a"], "fps": 30.0}


@pytest.mark.slow
def test_continuous_timeline_gives_labelled_intervals():
    X, y = oscillators(n_per_class=6, seed=0)
    Xt, yt = oscillators(n_per_class=1, seed=9)
    Z = np.concatenate(Xt)
    truth = np.concatenate([[label] * len(S) for S, label in zip(Xt, yt)])
    forest = PhaseSpaceForest(n_trees=6, patches_per_class=150, random_state=0).fit(X, y)
    intervals, proba = recognise(forest, Z, min_frames=15)
    assert proba.shape == (len(Z), 4)
    labels = np.concatenate([[iv.label] * (iv.end - iv.start) for iv in intervals])
    assert len(labels) == len(Z) and np.mean(labels == truth) >= 0.8
    assert all(0 < iv.confidence <= 1 for iv in intervals)
    with pytest.raises(InputError, match="window"):
        recognise(DTWNearestNeighbor().fit(X, y), Z)
    assert merge_short_runs([0, 0, 0, 1, 0, 0, 2, 2, 2, 2], 2).tolist() == [0] * 6 + [2] * 4


def _procedural_take(path, segments, seed):
    skeleton = default_skeleton()
    rng = np.random.default_rng(seed)
    poses, labels = procedural.sequence(skeleton, segments, fps=30.0, rng=rng)
    poses[:, 6:] += np.radians(1.0) * rng.standard_normal(poses[:, 6:].shape)
    np.savez(path.with_suffix(".npz"), poses=poses, bone_lengths=skeleton.default_lengths, fps=30.0)
    path.with_suffix(".json").write_text(json.dumps(intervals_to_dicts(intervals_from_labels(labels))))
    return labels


@pytest.mark.slow
@pytest.mark.bpy
def test_runner_trains_and_recognises_procedural_actions(tmp_path, capsys):
    _procedural_take(tmp_path / "a", [("walk", 75), ("wave", 75), ("jump", 75), ("clap", 75), ("wave", 60)], 0)
    _procedural_take(tmp_path / "b", [("jump", 70), ("clap", 70), ("walk", 70), ("wave", 70)], 1)
    truth = _procedural_take(tmp_path / "c", [("clap", 80), ("walk", 80), ("wave", 80), ("jump", 80)], 2)
    model = tmp_path / "actions.npz"
    assert main(["train-actions", str(tmp_path / "a.npz"), str(tmp_path / "b.npz"), "--labels",
                 str(tmp_path / "a.json"), str(tmp_path / "b.json"), "--trees", "5", "--patch", "9",
                 "--out", str(model)]) == 0
    out = capsys.readouterr().out
    assert "9 labelled segments of 4 actions" in out and "dropped constant channels" in out
    result = tmp_path / "c_actions.json"
    assert main(["recognize", str(model), str(tmp_path / "c.npz"), "--out", str(result),
                 "--frames", str(tmp_path / "c.csv")]) == 0
    intervals = json.loads(result.read_text())["intervals"]
    labels = np.concatenate([[iv["label"]] * (iv["end"] - iv["start"]) for iv in intervals])
    assert len(labels) == len(truth) and np.mean(labels == truth) >= 0.8
    assert len((tmp_path / "c.csv").read_text().splitlines()) == len(truth) + 1


@pytest.mark.bpy
def test_runner_reports_bad_input(tmp_path, capsys):
    (tmp_path / "short.json").write_text(json.dumps([{"label": "walk", "start": 0, "end": 2},
                                                     {"label": "wave", "start": 2, "end": 10}]))
    np.savez(tmp_path / "short.npz", features=np.random.default_rng(0).random((10, 3)))
    status = main(["train-actions", str(tmp_path / "short.npz"), "--labels", str(tmp_path / "short.json"),
                   "--out", str(tmp_path / "m.npz")])
    err = capsys.readouterr().err
    assert status == 2 and "short.npz, frames 0–1 (walk): the sequence has 2 frames" in err
    with pytest.raises(SystemExit):
        main(["train-actions", str(tmp_path / "short.npz"), "--out", str(tmp_path / "m.npz")])


@pytest.mark.slow
@pytest.mark.shared_data("mocap6/mocap6.mat")
def test_mocap6_forest_beats_dtw_and_its_m1_variant():
    """Leave-one-sequence-out over the 38 labelled segments (12 exercises, 10 fps)."""
    from addon.recognition.datasets import mocap6_segments
    from addon.recognition.evaluation import evaluate, leave_one_group_out

    segments, labels, sequences = mocap6_segments(MOCAP6)
    assert len(segments) == 38 and len(set(labels)) == 12
    forest = dict(n_trees=10, patches_per_class=150, n_tests=100, patch_length=9, max_delay=2, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        acc = {name: evaluate(model, segments, labels, leave_one_group_out(sequences))["overall"] for name, model in
               (("forest", PhaseSpaceForest(**forest)), ("m=1", PhaseSpaceForest(**forest, m=1)),
                ("dtw", DTWNearestNeighbor()))}
    assert acc["forest"] > acc["dtw"] and acc["forest"] > acc["m=1"], acc
    assert acc["forest"] >= 0.8


def test_protocols_metrics_and_figures(tmp_path):
    import cv2

    from addon.recognition.evaluation import (
        class_average_accuracy,
        leave_one_group_out,
        leave_one_out,
        overall_accuracy,
        plot_bars,
        plot_confusion,
        plot_curve,
        random_splits,
    )

    labels = np.array(["a"] * 6 + ["b"] * 3)
    assert [test.tolist() for _, test in leave_one_out(3)] == [[0], [1], [2]]
    assert [test.tolist() for _, test in leave_one_group_out([0, 1, 0])] == [[0, 2], [1]]
    for train, test in random_splits(labels, n_splits=3, random_state=0):
        assert np.sum(labels[test] == "a") == 2 and np.sum(labels[test] == "b") == 1
        assert len(np.intersect1d(train, test)) == 0 and len(train) + len(test) == 9
    truth, guess = np.array(["a", "a", "a", "b"]), np.array(["a", "a", "a", "a"])
    assert overall_accuracy(truth, guess) == 0.75 and class_average_accuracy(truth, guess) == 0.5
    for path in (plot_curve(tmp_path / "e1.png", [1, 2, 3], [0.3, 0.9, 0.95], "E1", "m", "E1"),
                 plot_bars(tmp_path / "bars.png", ["knee", "hip"], [3, 5], "tests"),
                 plot_confusion(tmp_path / "cm.png", [[3, 0], [1, 0]], ["a", "b"])):
        assert cv2.imread(str(path)) is not None
