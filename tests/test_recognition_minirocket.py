"""A MiniRocket reference (sktime, tests only) beside the phase-space forest, on the same data.

MiniRocket needs equal lengths: every sequence is resampled to 64 frames.  Skipped when sktime
is not installed; sktime's first use compiles numba kernels (about a minute, cached after).
"""

import warnings

import numpy as np
import pytest

pytest.importorskip("sktime")
from sklearn.linear_model import RidgeClassifierCV
from sklearn.preprocessing import StandardScaler
from sktime.transformations.panel.rocket import MiniRocketMultivariate

from addon.recognition.evaluation import leave_one_group_out

from conftest import SHARED_DATA
from test_recognition_classifiers import oscillators

MOCAP6 = SHARED_DATA / "mocap6" / "mocap6.mat"


def _panel(sequences, length=64):
    """Q×Ξ×length: each T×Ξ sequence linearly resampled."""
    out = []
    for Z in sequences:
        t, new = np.linspace(0, 1, len(Z)), np.linspace(0, 1, length)
        out.append(np.stack([np.interp(new, t, Z[:, k]) for k in range(Z.shape[1])]))
    return np.stack(out)


class _MiniRocket:
    """MiniRocket features → scaling → ridge (steps chained by hand: sktime transformers do not
    take part in scikit-learn 1.9's pipeline callbacks)."""

    def fit(self, panel, labels):
        self.rocket = MiniRocketMultivariate(random_state=0).fit(panel)
        features = self.rocket.transform(panel)
        self.scaler = StandardScaler(with_mean=False).fit(features)
        self.ridge = RidgeClassifierCV(alphas=np.logspace(-3, 3, 10)).fit(self.scaler.transform(features), labels)
        return self

    def predict(self, panel):
        return self.ridge.predict(self.scaler.transform(self.rocket.transform(panel)))


@pytest.mark.slow
def test_minirocket_reference_on_oscillators():
    (X, y), (Xt, yt) = oscillators(seed=0), oscillators(n_per_class=5, seed=1)
    accuracy = np.mean(_MiniRocket().fit(_panel(X), y).predict(_panel(Xt)) == yt)
    print(f"MiniRocket on the oscillators: {accuracy:.3f}")
    assert accuracy >= 0.6


@pytest.mark.slow
@pytest.mark.shared_data("mocap6/mocap6.mat")
def test_minirocket_reference_on_mocap6():
    from addon.recognition.datasets import mocap6_segments

    segments, labels, sequences = mocap6_segments(MOCAP6)
    panel = _panel(segments)
    predicted = np.empty(len(labels), dtype=labels.dtype)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for train, test in leave_one_group_out(sequences):
            predicted[test] = _MiniRocket().fit(panel[train], labels[train]).predict(panel[test])
    accuracy = np.mean(predicted == labels)
    print(f"MiniRocket on mocap6, leave-one-sequence-out: {accuracy:.3f}")
    assert accuracy >= 0.5
