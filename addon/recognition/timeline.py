"""Continuous recognition: an unsegmented T×Ξ sequence → per-frame probabilities → intervals.

The phase-space forest labels every frame natively (eq. 4.16).  Whole-sequence classifiers
(trajectory matching, BoDV, DTW-1NN) classify sliding windows of ``window`` frames every
``stride`` frames; their probabilities are spread over the frames by the same Gaussian Parzen
window.  Runs of the per-frame argmax shorter than ``min_frames`` are merged into their
longer neighbour; each interval's confidence is its mean winning probability.
"""

import numpy as np

from ..body.errors import InputError
from ..body.intervals import intervals_from_labels, label_runs
from .features import validate_sequences
from .forest import PhaseSpaceForest


def frame_probabilities(classifier, Z, window=None, stride=None):
    """T×C per-frame class probabilities of one sequence (columns in ``classifier.classes_`` order)."""
    Z = validate_sequences([Z], source="timeline")[0]
    if isinstance(classifier, PhaseSpaceForest):  # pads a sequence shorter than its patch
        return classifier.frame_proba(Z, "timeline")
    if window is None:
        raise InputError("whole-sequence classifiers need a window length (frames)", source="timeline")
    window = int(max(window, classifier.min_length))
    if len(Z) < window:
        raise InputError(f"the sequence has {len(Z)} frames; the window needs at least {window}", source="timeline")
    stride = int(stride or max(1, window // 4))
    starts = np.arange(0, len(Z) - window + 1, stride)
    votes = classifier.predict_proba([Z[s:s + window] for s in starts])
    centres = starts + (window - 1) / 2
    weights = np.exp(-0.5 * ((np.arange(len(Z))[:, None] - centres[None]) / stride) ** 2)
    weights /= np.maximum(weights.sum(axis=1, keepdims=True), 1e-300)
    return weights @ votes


def merge_short_runs(labels, min_frames):
    """Relabel runs shorter than ``min_frames`` with the label of their longer neighbour run."""
    labels = np.array(labels)
    while True:
        starts, ends = label_runs(labels)
        bounds = np.append(starts, ends[-1])
        lengths = ends - starts
        if len(lengths) < 2 or lengths.min() >= min_frames:
            return labels
        r = int(np.argmin(lengths))
        left = lengths[r - 1] if r > 0 else -1
        right = lengths[r + 1] if r + 1 < len(lengths) else -1
        source = bounds[r - 1] if left >= right else bounds[r + 1]
        labels[bounds[r]:bounds[r + 1]] = labels[source]


def recognise(classifier, Z, window=None, stride=None, min_frames=1):
    """Labelled intervals (label, start, end, confidence) of one unsegmented sequence."""
    proba = frame_probabilities(classifier, Z, window, stride)
    labels = merge_short_runs(proba.argmax(1), max(1, int(min_frames)))
    confidence = proba[np.arange(len(labels)), labels]
    return intervals_from_labels(labels, confidence, names=[str(c) for c in classifier.classes_]), proba
