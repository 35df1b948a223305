"""Segmentation core: features, ITML bounds and projections, primitives, HDP, metrics, baselines, bad input."""

import numpy as np
import pytest

from addon.body.errors import InputError
from addon.body.procedural import sequence
from addon.body.skeleton import default_skeleton
from addon.segmentation import baselines, features, hdp, itml, metrics, primitives
from addon.segmentation.datasets import LabelledMotion
from addon.segmentation.motion import ARRAY_MODEL, BodyMotion, FeatureSpace, motion_features
from addon.segmentation.pipeline import (LabelledSequence, LearnedMetric, SegmentationSettings, learn_metric,
                                         segment_features, segment_motion)

SKELETON = default_skeleton()


def procedural_motion(segments, seed, fps=30.0):
    poses, names = sequence(SKELETON, segments, fps=fps, rng=np.random.default_rng(seed))
    return BodyMotion(SKELETON, poses, SKELETON.default_lengths, fps), names


def procedural(segments, seed):
    motion, names = procedural_motion(segments, seed)
    return motion.joint_positions, names


@pytest.fixture(scope="module")
def training():
    """Two labelled procedural sequences and their mirrored twins, as features at 30 Hz (the one path)."""
    out, mirrored = [], []
    for seed, order in ((1, ("walk", "wave", "crouch", "punch")), (2, ("punch", "crouch", "walk", "wave"))):
        motion, names = procedural_motion([(a, 90) for a in order], seed)
        labelled = LabelledMotion(f"train {seed}", motion, np.unique(names, return_inverse=True)[1])
        out.append(labelled.features())
        mirrored.append(labelled.features(mirror=True))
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
    motion, names = procedural_motion([("crouch", 120), ("wave", 120), ("walk", 120), ("crouch", 120)], 7)
    truth = np.unique(names, return_inverse=True)[1]
    settings = SegmentationSettings(n_primitives=12, seeds=(0, 1))
    labels, intervals, result = segment_motion(motion, metric, settings)
    assert len(labels) == len(truth) and intervals[0].start == 0 and intervals[-1].end == len(truth)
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


def test_m2_masks_around_the_true_segments_even_between_two_of_one_label():
    from addon.body.intervals import Interval

    truth = np.array([0] * 10 + [0] * 10 + [1] * 10)  # two adjacent segments of label 0, then label 1
    segments = [Interval("a", 0, 10), Interval("a", 10, 20), Interval("b", 20, 30)]
    boundaries = metrics.segment_boundaries(segments)
    assert list(boundaries) == [10, 20]
    keep = metrics.transition_mask(truth, fps=10.0, margin_s=0.2, boundaries=boundaries)
    assert list(np.flatnonzero(~keep)) == [8, 9, 10, 11, 18, 19, 20, 21]
    # label changes alone see only the boundary at 20
    assert list(np.flatnonzero(~metrics.transition_mask(truth, 10.0, 0.2))) == [18, 19, 20, 21]
    found = np.array([0] * 9 + [1] * 3 + [0] * 8 + [1] * 10)  # errors only around the hidden boundary
    assert metrics.evaluate(found, truth, 10.0, boundaries=boundaries)["M2"] == 1.0
    assert metrics.evaluate(found, truth, 10.0)["M2"] < 1.0
    with pytest.raises(InputError, match="inside the 30 frames"):
        metrics.transition_mask(truth, 10.0, boundaries=[30])


@pytest.mark.parametrize("options, message", [
    ({"n_primitives": 1}, "primitives must be at least 2 \\(got 1\\)"),
    ({"n_primitives": -1}, "primitives must be at least 2"),
    ({"window": 1}, "at least 2 30-Hz feature frames \\(got 1\\)"),
    ({"seeds": ()}, "at least one HDP seed")])
def test_settings_are_validated(options, message):
    with pytest.raises(InputError, match=message):
        SegmentationSettings(**options)
    with pytest.raises(InputError, match="at least one HDP seed"):
        hdp.hdp_behaviours(np.zeros(40, dtype=int), seeds=())


def test_a_short_motion_is_refused_in_its_own_frames_and_rate():
    motion, _ = procedural_motion([("wave", 40)], 0, fps=120.0)  # 40 frames at 120 Hz: 10 feature frames
    with pytest.raises(InputError, match="40 frames at 120 fps .*window of 15 frames at 30 Hz .*60 frames"):
        segment_motion(motion, settings=SegmentationSettings(seeds=(0,)))


def test_one_feature_path_for_every_source(tmp_path):
    motion, _ = procedural_motion([("wave", 60)], 0, fps=60.0)
    found = motion_features(motion)
    assert found.space == FeatureSpace() and found.features.shape == (30, 126)
    np.testing.assert_array_equal(found.frames, np.arange(0, 60, 2))
    track = tmp_path / "track.npz"
    np.savez(track, poses=motion.poses, bone_lengths=motion.bone_lengths, joint_names=np.array(SKELETON.joint_names))
    from_track = motion_features(track, fps=60.0)
    np.testing.assert_array_equal(from_track.features, found.features)
    assert from_track.space == found.space
    with pytest.raises(InputError, match="frame rate is unknown"):
        motion_features(track)
    array = motion_features(motion.joint_positions, joint_names=SKELETON.joint_names, fps=60.0)
    np.testing.assert_allclose(array.features, found.features)
    assert array.space.body_model == ARRAY_MODEL != found.space.body_model
    angles = motion_features(motion, FeatureSpace(kind="angles"))
    assert angles.features.shape == (30, SKELETON.n_dofs - 6) and angles.space.joints == tuple(SKELETON.dof_names[6:])
    with pytest.raises(InputError, match="joint angles need a motion on the body model"):
        motion_features(motion.joint_positions, FeatureSpace(kind="angles"), joint_names=SKELETON.joint_names,
                        fps=60.0)
    assert list(found.to_source_frames(np.arange(30))[:5]) == [0, 0, 1, 1, 2]


def test_a_metric_from_another_space_is_refused(training, tmp_path):
    sequences, _ = training
    metric = learn_metric(sequences, slacks=(10.0,), n_triplets=200, sweeps=3)
    assert metric.space == FeatureSpace()
    back = LearnedMetric.load(metric.save(tmp_path / "metric.npz"))
    assert back.space == metric.space
    motion, _ = procedural_motion([("wave", 90), ("crouch", 90)], 3)
    with pytest.raises(InputError, match="learned on pose features .* on the articula body model.*"
                                         "these are pose features .* joint positions \\(given array\\)"):
        segment_motion(motion.joint_positions, back, SegmentationSettings(seeds=(0,)),
                       joint_names=SKELETON.joint_names, fps=30.0)
    with pytest.raises(InputError, match="records no feature space"):
        segment_motion(motion, LearnedMetric(metric.matrix, 10.0, False, False), SegmentationSettings(seeds=(0,)))
    array_sequence = LabelledSequence(sequences[0].features, sequences[0].labels, "array",
                                      FeatureSpace(body_model=ARRAY_MODEL))
    with pytest.raises(InputError, match="different feature spaces"):
        learn_metric([sequences[0], array_sequence], slacks=(10.0,))
