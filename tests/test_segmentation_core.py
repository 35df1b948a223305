"""Segmentation core: features, ITML bounds and projections, primitives, HDP, metrics, baselines, bad input."""

import numpy as np
import pytest

from addon.body.errors import InputError
from addon.body.procedural import sequence
from addon.body.skeleton import default_skeleton
from addon.segmentation import baselines, features, hdp, itml, metrics, primitives
from addon.segmentation.pipeline import (LabelledSequence, LearnedMetric, SegmentationSettings, learn_metric,
                                         segment_features, segment_motion)

SKELETON = default_skeleton()


def procedural(segments, seed):
    poses, names = sequence(SKELETON, segments, fps=30.0, rng=np.random.default_rng(seed))
    return SKELETON.joint_positions(poses), names


@pytest.fixture(scope="module")
def training():
    """Two labelled procedural sequences and their mirrored twins, as features at 30 Hz."""
    out, mirrored = [], []
    for seed, order in ((1, ("walk", "wave", "crouch", "punch")), (2, ("punch", "crouch", "walk", "wave"))):
        points, names = procedural([(a, 90) for a in order], seed)
        labels = np.unique(names, return_inverse=True)[1]
        x, _ = features.pose_features(points, SKELETON.joint_names, 30.0)
        xm, _ = features.pose_features(points, SKELETON.joint_names, 30.0, mirror=True)
        out.append(LabelledSequence(x, labels))
        mirrored.append(LabelledSequence(xm, labels))
    return out, mirrored


def test_features_are_eq_5_1_and_ignore_translation_and_heading():
    points, _ = procedural([("wave", 60)], 0)
    x, frames = features.pose_features(points, SKELETON.joint_names, 30.0)
    assert x.shape == (60, 14 * 3 * 3)
    np.testing.assert_array_equal(frames, np.arange(60))
    angle = 0.7
    turn = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    moved = points @ turn.T + np.array([3.0, -2.0, 0.1])
    np.testing.assert_allclose(features.pose_features(moved, SKELETON.joint_names, 30.0)[0], x, atol=1e-9)
    # velocities and accelerations are the time differences of the positions
    np.testing.assert_allclose(x[:, 42:84], np.gradient(x[:, :42], axis=0))
    # 120 Hz → 30 Hz keeps every 4th frame
    assert list(features.resample_indices(9, 120.0)) == [0, 4, 8]


def test_mirrored_features_swap_sides_and_match_the_mirrored_body():
    points, _ = procedural([("punch", 40)], 0)
    body = features.body_centred(points, SKELETON.joint_names)
    np.testing.assert_allclose(features.mirror_body_centred(features.mirror_body_centred(body)), body)
    via_skeleton = features.body_centred(SKELETON.mirror_points(points), SKELETON.joint_names)
    np.testing.assert_allclose(features.mirror_body_centred(body), via_skeleton, atol=1e-9)


@pytest.mark.parametrize("labels, sign, bound", [
    ((0, 0, 0), 1, "max3"), ((0, 0, 1), 1, "min_ik_jk"), ((0, 1, 0), -1, "ik"), ((1, 0, 0), -1, "jk"),
    ((0, 1, 2), -1, "min3")])
def test_the_five_label_cases(labels, sign, bound):
    d_ij, d_ik, d_jk = np.array([2.0]), np.array([3.0]), np.array([5.0])
    yi, yj, yk = labels
    signs, bounds = itml.label_case_bounds(d_ij, d_ik, d_jk, np.array([yi == yj]), np.array([yi == yk]),
                                           np.array([yj == yk]))
    expected = {"max3": 5.0, "min_ik_jk": 3.0, "ik": 3.0, "jk": 5.0, "min3": 2.0}[bound]
    assert (signs[0], bounds[0]) == (sign, expected)


@pytest.mark.parametrize("aligned, sign, expected", [
    ((1, 1, 1), 1, 5.0), ((1, 0, 0), 1, 3.0), ((0, 1, 0), -1, 3.0), ((0, 0, 1), -1, 5.0),
    ((0, 1, 1), -1, 5.0), ((0, 0, 0), -1, 2.0)])
def test_the_six_alignment_cases(aligned, sign, expected):
    d = [np.array([v]) for v in (2.0, 3.0, 5.0)]
    signs, bounds = itml.alignment_case_bounds(*d, *[np.array([bool(a)]) for a in aligned])
    assert (signs[0], bounds[0]) == (sign, expected)


def test_itml_meets_its_constraints_on_a_toy_problem():
    rng = np.random.default_rng(0)
    labels = np.repeat([0, 1], 100)
    x = np.column_stack([labels + 0.3 * rng.normal(size=200), 5 * rng.normal(size=200)])  # class on axis 0
    constraints = itml.triplet_constraints(x, labels, 400, rng)
    A = itml.learn_itml(x, constraints, slack=10.0)
    assert np.all(np.linalg.eigvalsh(A) > 0)
    assert A[0, 0] / A[1, 1] > 10  # the informative axis is stretched against the noisy one
    L = itml.metric_transform(A)
    np.testing.assert_allclose(L.T @ L, A, atol=1e-9)


def test_alignment_phases_follow_dtw_on_the_class_reference():
    ramp = np.concatenate([np.linspace(0, 1, 10), np.linspace(0, 1, 20)])
    x = np.column_stack([ramp, ramp ** 2])
    phase = itml.alignment_phases(x, np.zeros(30, dtype=int), np.repeat([0, 1], [10, 20]))
    np.testing.assert_array_equal(phase[10:], np.arange(20))  # the longest segment is the reference
    assert phase[0] <= 1 and phase[9] >= 18 and np.all(np.diff(phase[:10]) >= 1)


def test_metric_learning_picks_lambda_by_purity_and_round_trips(training, tmp_path):
    sequences, mirrored = training
    metric = learn_metric(sequences, mirrored, alignment=True, slacks=(0.1, 10.0), n_primitives=8, n_triplets=300,
                          sweeps=5, random_state=0)
    assert set(metric.validation) == {0.1, 10.0} and metric.slack == min(metric.validation,
                                                                          key=metric.validation.get)
    assert metric.mirror and metric.alignment
    again = learn_metric(sequences, mirrored, alignment=True, slacks=(0.1, 10.0), n_primitives=8, n_triplets=300,
                         sweeps=5, random_state=0)
    np.testing.assert_array_equal(again.matrix, metric.matrix)  # deterministic given the seed
    back = LearnedMetric.load(metric.save(tmp_path / "metric.npz"))
    np.testing.assert_array_equal(back.matrix, metric.matrix)
    assert (back.slack, back.mirror, back.alignment, back.validation) == \
        (metric.slack, True, True, metric.validation)


def test_impurity_is_eq_5_4():
    clusters = np.array([0, 0, 0, 0, 1, 1])
    classes = np.array([5, 5, 5, 6, 7, 8])
    assert primitives.cluster_impurity(clusters, classes) == pytest.approx(1 - (0.75 + 0.5) / 2)


def test_primitives_quantise_unseen_frames_to_the_nearest_centre():
    rng = np.random.default_rng(0)
    centres = np.array([[0.0, 0], [10, 0], [0, 10]])
    x = np.repeat(centres, 50, axis=0) + 0.1 * rng.normal(size=(150, 2))
    fitted = primitives.fit_primitives(x, 3, max_frames=40)  # Ward sees every 4th frame only
    words = primitives.quantise(x, fitted)
    assert len(np.unique(words)) == 3 and all(len(np.unique(words[i * 50:(i + 1) * 50])) == 1 for i in range(3))


def test_hdp_finds_two_behaviours_in_two_vocabularies():
    rng = np.random.default_rng(0)
    words = np.concatenate([rng.integers(0, 5, 150), rng.integers(5, 10, 150), rng.integers(0, 5, 150)])
    result = hdp.hdp_behaviours(words, window=15, seeds=(0, 1), min_run=30)
    truth = np.repeat([0, 1, 0], 150)
    assert metrics.hungarian_accuracy(result.labels, truth) > 0.95
    assert len(np.unique(result.labels)) == 2
    again = hdp.hdp_behaviours(words, window=15, seeds=(0, 1), min_run=30)
    np.testing.assert_array_equal(again.labels, result.labels)
    assert list(hdp.window_starts(30, 10)) == [0, 5, 10, 15, 20]


def test_metrics_by_hand():
    truth = np.array([0] * 10 + [1] * 10)
    found = np.array([0] * 5 + [1] * 5 + [2] * 10)  # class 0 split in two clusters
    scores = metrics.evaluate(found, truth, fps=10.0, margin_s=0.2)
    assert scores["M1"] == 1.0  # over-segmentation is not penalised
    assert scores["M3"] == pytest.approx(15 / 20)  # one of the two halves is unmatched
    assert scores["error_k"] == 1
    keep = metrics.transition_mask(truth, fps=10.0, margin_s=0.2)
    assert list(np.flatnonzero(~keep)) == [8, 9, 10, 11]
    merged = np.zeros(20, dtype=int)
    assert metrics.evaluate(merged, truth, 10.0)["M1"] == 0.5


def test_baselines():
    assert list(baselines.equal_chunks(10, 3)) == [0, 0, 0, 0, 1, 1, 1, 2, 2, 2]
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(0, 0.1, (60, 3)), rng.normal(3, 0.1, (60, 3)), rng.normal(0, 0.1, (60, 3))])
    labels = baselines.change_point_clusters(x, min_size=10)
    assert metrics.hungarian_accuracy(labels, np.repeat([0, 1, 0], 60)) > 0.95


def test_segmentation_of_procedural_actions(training):
    sequences, mirrored = training
    metric = learn_metric(sequences, mirrored, slacks=(10.0,), n_triplets=500, sweeps=10)
    points, names = procedural([("crouch", 120), ("wave", 120), ("walk", 120), ("crouch", 120)], 7)
    truth = np.unique(names, return_inverse=True)[1]
    settings = SegmentationSettings(n_primitives=12, seeds=(0, 1))
    labels, intervals, result = segment_motion(points, SKELETON.joint_names, 30.0, metric, settings)
    assert len(labels) == len(points) and intervals[0].start == 0 and intervals[-1].end == len(points)
    scores = metrics.evaluate(labels, truth, 30.0)
    # data seeds 7–12 gave M3 0.70–0.95 (identical over tomotopy's SSE2/AVX2/AVX-512 builds and thread counts)
    assert scores["M3"] > 0.65 and scores["error_k"] <= 1
    assert {r["gamma"] for r in result.runs} == {0.7, 1.0}


def test_bad_input_is_refused_clearly(training):
    sequences, _ = training
    with pytest.raises(InputError, match="shorter than one window"):
        segment_features(np.random.default_rng(0).normal(size=(10, 4)))
    with pytest.raises(InputError, match="all frames are identical"):
        segment_features(np.ones((100, 4)))
    with pytest.raises(InputError, match="labelled sequences"):
        learn_metric([LabelledSequence(sequences[0].features, None)])
    with pytest.raises(InputError, match="two different action labels"):
        learn_metric([LabelledSequence(sequences[0].features, np.zeros(len(sequences[0].features)))], slacks=(1.0,))
    with pytest.raises(InputError, match="126-D"):
        segment_features(sequences[0].features[:, :10], LearnedMetric(np.eye(126), 1.0, False, False))
    with pytest.raises(InputError, match="missing"):
        features.pose_features(np.zeros((20, 3, 3)), ("a", "b", "c"), 30.0)
