"""Baseline: 1-nearest-neighbour under multivariate windowed DTW (dtaidistance).

The distance is dtaidistance's dependent multivariate DTW (squared Euclidean inner distance)
on channels scaled to [0, 1] by the training range, with a Sakoe–Chiba window of
``window`` × the longest sequence.  Probabilities are a softmax of the negative per-class
nearest distances, scaled by their median.
"""

import numpy as np
from dtaidistance import dtw_ndim

from ..body.errors import InputError
from .base import SequenceClassifier, ragged, softmax, training_sources, unragged
from .features import validate_sequences


class DTWNearestNeighbor(SequenceClassifier):
    """DTW-1NN over whole sequences (the baseline of the benchmark)."""

    def __init__(self, window=0.1):
        self.window = window

    @property
    def min_length(self):
        return 2

    def fit(self, X, y, sources=None):
        sequences, self.y_ = self._fit_input(X, y)
        training_sources(sources, len(sequences))  # every template is long enough: only the names are checked
        stacked = np.concatenate(sequences)
        self.low_, span = stacked.min(0), np.ptp(stacked, axis=0)
        self.span_ = np.where(span > 0, span, 1.0)
        self.templates_ = [self._scale(Z) for Z in sequences]
        return self

    def _fitted_state(self):
        series, lengths = ragged(self.templates_)
        return {}, {"y": self.y_, "low": self.low_, "span": self.span_, "series": series, "lengths": lengths}

    def _restore(self, settings, arrays):
        self.y_, self.low_, self.span_ = arrays["y"], arrays["low"], arrays["span"]
        self.templates_ = [np.ascontiguousarray(s) for s in unragged(arrays["series"], arrays["lengths"])]

    def _scale(self, Z):
        return np.ascontiguousarray((Z - self.low_) / self.span_)

    def distances(self, X):
        """Q×N DTW distances of sequences to the training templates."""
        if not hasattr(self, "templates_"):
            raise InputError("this DTWNearestNeighbor is not trained yet; call fit first", source="DTWNearestNeighbor")
        tests = [self._scale(Z) for Z in validate_sequences(X, source="DTWNearestNeighbor.predict")]
        series = tests + self.templates_
        window = max(2, int(round(self.window * max(len(s) for s in series))))
        Q = len(tests)
        D = dtw_ndim.distance_matrix_fast(series, window=window, block=((0, Q), (Q, len(series))), compact=False)
        return D[:Q, Q:]

    def predict_proba(self, X):
        D = self.distances(X)
        nearest = np.stack([D[:, self.y_ == c].min(axis=1) for c in range(len(self.classes_))], axis=1)
        return softmax(-nearest / max(np.median(nearest), 1e-12))
