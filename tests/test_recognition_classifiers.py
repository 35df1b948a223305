"""Phase-space classifiers on generated multivariate signals: Alg. 9 by hand, accuracies,
determinism, scikit-learn conventions, the forest's vote rules, and bad input (test-time speed:
benchmarks/bench_recognition.py)."""

import warnings

import numpy as np
import pytest
from sklearn.base import clone

from addon.body.errors import InputError
from addon.recognition.baselines import DTWNearestNeighbor
from addon.recognition.bodv import BagOfDelayVectorsClassifier
from addon.recognition.forest import PhaseSpaceForest, entropy
from addon.recognition.trajectory import (
    TrajectoryMatchingClassifier,
    prediction_distances,
)


def oscillators(n_per_class=6, seed=0, channels=5):
    """Four classes of noisy coupled oscillations: harmonics and channel phase lags differ, the
    tempo varies within each class (±25 %)."""
    rng = np.random.default_rng(seed)
    shapes = [(0.0, 0.4), (0.6, 0.4), (0.0, 1.3), (0.6, 1.3)]  # (2nd harmonic, phase lag per channel)
    X, y = [], []
    for c, (harmonic, lag) in enumerate(shapes):
        for _ in range(n_per_class):
            T = int(rng.integers(60, 90))
            t = np.arange(T)
            f = 0.045 * rng.uniform(0.8, 1.25)
            phase = rng.uniform(0, 2 * np.pi)
            Z = np.column_stack([(1 + 0.1 * k) * np.sin(2 * np.pi * f * t + phase + k * lag)
                                 + harmonic * np.sin(4 * np.pi * f * t + 2 * phase + k * lag)
                                 for k in range(channels)])
            X.append(Z + 0.1 * rng.standard_normal(Z.shape))
            y.append(f"action{c}")
    return X, np.array(y)


@pytest.fixture(scope="module")
def data():
    return oscillators(seed=0), oscillators(n_per_class=5, seed=1)


def _accuracy(model, data):
    (X, y), (Xt, yt) = data
    return np.mean(model.fit(X, y).predict(Xt) == yt)


def test_alg9_distance_by_hand():
    a = np.array([[0.0], [1.0], [2.0]])
    b = np.array([[0.0], [2.0], [1.0], [5.0]])
    # start at b0 (d=0); a1=1: candidates b0,b1 → |1-0|²=1, |1-2|²=1 → first (b0), d=1;
    # a2=2: from b0, candidates b0,b1 → b1 (0); d = (0 + 1 + 0) / 3
    d = prediction_distances(a, [0], [3], b, [0], [4], delta=2)
    assert d[0] == pytest.approx(1 / 3)
    # wrap-around: from b3 the look-ahead continues at b0
    a2 = np.array([[5.0], [0.0]])
    assert prediction_distances(a2, [0], [2], b[::-1].copy(), [0], [4], delta=2, periodic=False)[0] > 0
    b_wrap = np.array([[5.0], [9.0], [9.0], [5.0]])
    c = np.array([[5.0], [5.0], [5.0]])
    assert prediction_distances(c, [0], [3], b_wrap, [0], [4], delta=1)[0] == 0.0


# Bounds: each method's worst over three data seeds (10 test clips per class: 0.025 a clip) less
# about 0.1 — chance is 0.25. The m = 1 trajectory matcher is the weakest (0.45–0.68 measured).
@pytest.mark.slow
@pytest.mark.parametrize("model, least", [
    (PhaseSpaceForest(n_trees=6, patches_per_class=150, random_state=0), 0.9),
    (PhaseSpaceForest(n_trees=6, patches_per_class=150, m=1, random_state=0), 0.85),
    (TrajectoryMatchingClassifier("svm", m=3), 0.6),
    (TrajectoryMatchingClassifier("weighted", m=3), 0.6),
    (TrajectoryMatchingClassifier("svm", m=1), 0.35),
    (BagOfDelayVectorsClassifier(n_words=12, m=3, random_state=0), 0.55),
    (BagOfDelayVectorsClassifier(n_words=12, m=3, clustering="ward", random_state=0), 0.6),
    (DTWNearestNeighbor(), 0.65),
])
@pytest.mark.parametrize("data_seed", [0, 10])
def test_accuracy(model, least, data_seed):
    train, test = oscillators(seed=data_seed), oscillators(n_per_class=10, seed=data_seed + 1)
    assert _accuracy(model, (train, test)) >= least


@pytest.mark.slow
def test_forest_beats_dtw_on_tracker_like_clips():
    """Noisy clips with slips (6 % of the frames jump on one channel), played forwards and backwards."""
    rng = np.random.default_rng(5)

    def corrupt(X):
        out = []
        for Z in X:
            Z = Z + 0.25 * rng.standard_normal(Z.shape)
            slips = rng.random(len(Z)) < 0.06
            Z[slips, rng.integers(Z.shape[1], size=slips.sum())] += rng.choice([-3, 3], slips.sum())
            out.append(Z)
        return out

    def with_reversed(X, y):
        return X + [Z[::-1].copy() for Z in X], np.r_[y, [f"{label} reversed" for label in y]]

    (X, y), (Xt, yt) = with_reversed(*oscillators(seed=3)), with_reversed(*oscillators(n_per_class=4, seed=4))
    X, Xt = corrupt(X), corrupt(Xt)
    forest = PhaseSpaceForest(n_trees=6, patches_per_class=120, patch_length=9, random_state=0).fit(X, y)
    forest_accuracy = np.mean(forest.predict(Xt) == yt)
    dtw_accuracy = np.mean(DTWNearestNeighbor().fit(X, y).predict(Xt) == yt)
    assert forest_accuracy >= 0.8 and forest_accuracy > dtw_accuracy + 0.05, (forest_accuracy, dtw_accuracy)


@pytest.mark.slow
def test_forest_is_deterministic_and_follows_sklearn_conventions(data):
    (X, y), (Xt, _) = data
    a = PhaseSpaceForest(n_trees=3, patches_per_class=80, random_state=7).fit(X, y)
    b = clone(a).fit(X, y)
    np.testing.assert_array_equal(a.predict_proba(Xt), b.predict_proba(Xt))
    assert a.get_params()["n_trees"] == 3 and list(a.classes_) == sorted(set(y))
    proba = a.predict_proba(Xt)
    assert proba.shape == (len(Xt), 4) and np.allclose(proba.sum(1), 1)
    frames = a.frame_proba(Xt[0])
    assert frames.shape == (len(Xt[0]), 4) and np.allclose(frames.sum(1), 1)
    counts = a.selection_counts()
    assert set(counts["modes"]) <= {"scalar", "embedded"} and sum(counts["modes"].values()) > 0
    assert entropy(np.array([2.0, 2.0])) == pytest.approx(np.log(2))


def test_forest_point_mode_reads_three_channels(data):
    (X, y), _ = data
    X6 = [np.column_stack([Z, Z[:, :1] ** 2]) for Z in X]  # 5 scalars + … regroup as 3 + 3
    forest = PhaseSpaceForest(n_trees=2, patches_per_class=60, groups=(3, 3), m=2, random_state=0).fit(X6, y)
    assert set(forest.modes_) == {"point", "embedded"}
    point_nodes = forest.mode_ == forest.modes_.index("point")
    assert np.all(forest.mask_[point_nodes].sum(1) == 3)
    with pytest.raises(InputError, match="groups"):
        PhaseSpaceForest(groups=(3, 1)).fit(X6, y)


def test_forest_sequence_label_majority_with_probability_tie_break():
    forest = PhaseSpaceForest()
    forest.classes_ = np.array(["a", "b"])
    forest.n_features_in_ = 1
    proba = np.array([[0.9, 0.1], [0.9, 0.1], [0.4, 0.6], [0.45, 0.55]])
    forest.frame_proba = lambda Z, source="": proba
    forest._predict_input = lambda X: X
    assert forest.predict([None]).tolist() == ["a"]  # 2 frames each: summed 2.65 vs 1.35
    proba[1] = [0.2, 0.8]
    assert forest.predict([None]).tolist() == ["b"]  # 3 frames of 4


def test_bad_input_gives_messages(data):
    (X, y), _ = data
    forest = PhaseSpaceForest(n_trees=2, patches_per_class=50, m=3, random_state=0).fit(X, y)
    with pytest.raises(InputError, match="sequence 0: the sequence has 2 frames; the forest needs at least 3"):
        forest.predict([X[0][:2]])
    with pytest.warns(UserWarning, match=f"fewer than the forest's {forest.min_length}; its end frames are held"):
        forest.predict([X[0][:forest.min_length - 1]])
    with pytest.raises(InputError, match="NaN"):
        forest.predict([np.where(np.arange(60)[:, None] == 5, np.nan, X[0][:60])])
    with pytest.raises(InputError, match="trained on 5 channels"):
        forest.predict([X[0][:, :3]])
    with pytest.raises(InputError, match="constant"):
        PhaseSpaceForest().fit([np.column_stack([Z, np.ones(len(Z))]) for Z in X], y)
    with pytest.raises(InputError, match="at least 2 action classes"):
        PhaseSpaceForest().fit(X[:3], ["a"] * 3)
    with pytest.raises(InputError, match="labels"):
        TrajectoryMatchingClassifier().fit(X, y[:-1])
    with pytest.raises(InputError, match="not trained"):
        BagOfDelayVectorsClassifier().predict(X[:1])
    with pytest.raises(InputError, match="needs at least"):
        TrajectoryMatchingClassifier(m=3, adaptive_delays=False).fit([X[0], X[1][:4]], ["a", "b"])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        lone = TrajectoryMatchingClassifier(m=2).fit(X[:7], y[:7])  # action1 has one example
    assert any("single training example" in str(w.message) for w in caught)
    assert lone.predict(X[:2]).shape == (2,)
