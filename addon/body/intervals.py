"""Labelled time intervals: what recognition and segmentation hand to the timeline.

Frames are 0-based indices into the analysed sequence; ``end`` is exclusive.  The Blender
layer maps them to scene frames (``frame_start + start``).
"""

from dataclasses import asdict, dataclass

import numpy as np

from .errors import InputError


@dataclass(frozen=True)
class Interval:
    """One labelled span of frames [start, end) with a confidence in [0, 1]."""

    label: str
    start: int
    end: int
    confidence: float = 1.0

    def __post_init__(self):
        if self.end <= self.start or self.start < 0:
            raise InputError(f"interval {self.label!r} [{self.start}, {self.end}) is empty or negative",
                             source="intervals")


def label_runs(labels):
    """Runs of equal consecutive values of a 1-D label array: (starts, ends), ends exclusive."""
    labels = np.asarray(labels)
    change = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    return np.concatenate([[0], change]), np.concatenate([change, [len(labels)]])


def intervals_from_labels(labels, confidences=None, names=None):
    """Runs of equal per-frame labels (T,) → intervals; confidence is the run's mean.

    ``names`` maps label values to strings (default ``str``); negative integer labels mean
    "no label" and produce no interval.
    """
    labels = np.asarray(labels)
    if labels.ndim != 1 or len(labels) == 0:
        raise InputError("per-frame labels must be a non-empty 1-D sequence", source="labels")
    conf = np.ones(len(labels)) if confidences is None else np.asarray(confidences, dtype=float)
    out = []
    for start, end in zip(*label_runs(labels)):
        value = labels[start]
        if np.issubdtype(labels.dtype, np.integer) and value < 0:
            continue
        name = names[value] if names is not None else str(value)
        out.append(Interval(str(name), int(start), int(end), float(conf[start:end].mean())))
    return out


def labels_from_intervals(intervals, length, unlabelled=-1):
    """Per-frame integer labels (length,) and the label names, from intervals (later win)."""
    names = sorted({iv.label for iv in intervals})
    labels = np.full(length, unlabelled, dtype=int)
    for iv in intervals:
        labels[iv.start:min(iv.end, length)] = names.index(iv.label)
    return labels, names


def intervals_to_dicts(intervals):
    """JSON-ready list of dicts (label, start, end, confidence)."""
    return [asdict(iv) for iv in intervals]
