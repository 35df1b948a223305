"""Evaluation of a temporal clustering against ground-truth labels (thesis §5.4.2).

M1: every found cluster takes the true label it overlaps most (many-to-one, [RWS10]), accuracy
over all frames — over-segmentation is not penalised.  M2: the same without the frames within
0.2 s of a ground-truth segment boundary ("we simply remove 0.2 seconds around the transition");
the boundaries are the ground truth's own segments, so two adjacent segments of one label still
have a boundary between them (per-frame labels alone give only the label changes).  M3: the
best one-to-one assignment of found clusters to true labels (Hungarian, [ZDH08]), so extra or
merged clusters cost frames.  Error k: |found k − true k|.
"""

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..body.errors import InputError


def _contingency(found, truth):
    found_values, found_index = np.unique(found, return_inverse=True)
    true_values, true_index = np.unique(truth, return_inverse=True)
    table = np.zeros((len(found_values), len(true_values)), dtype=int)
    np.add.at(table, (found_index, true_index), 1)
    return table


def _check(found, truth):
    found, truth = np.asarray(found), np.asarray(truth)
    if found.shape != truth.shape or found.ndim != 1 or len(found) == 0:
        raise InputError(f"found and true labels must be two 1-D sequences of one length "
                         f"(got {found.shape} and {truth.shape})", source="metrics")
    return found, truth


def many_to_one_accuracy(found, truth):
    """M1: fraction of frames whose cluster's majority true label is their own."""
    found, truth = _check(found, truth)
    return float(_contingency(found, truth).max(axis=1).sum() / len(found))


def label_changes(truth):
    """Frames where the label changes (the boundaries per-frame labels can tell)."""
    truth = np.asarray(truth)
    return np.flatnonzero(truth[1:] != truth[:-1]) + 1


def segment_boundaries(intervals):
    """Ground-truth segment boundaries: the start frame of every interval but the first."""
    return np.array(sorted(iv.start for iv in intervals)[1:], dtype=int)


def transition_mask(truth, fps, margin_s=0.2, boundaries=None):
    """Frames farther than ``margin_s`` seconds from every ground-truth segment boundary (T,) bool;
    ``boundaries`` are the first frames of the true segments (default: the label changes)."""
    truth = np.asarray(truth)
    boundaries = label_changes(truth) if boundaries is None else np.asarray(boundaries, dtype=int)
    if np.any((boundaries <= 0) | (boundaries >= len(truth))):
        raise InputError(f"segment boundaries must lie inside the {len(truth)} frames", source="metrics")
    keep = np.ones(len(truth), dtype=bool)
    margin = int(round(margin_s * fps))
    for boundary in boundaries:
        keep[max(0, boundary - margin):boundary + margin] = False
    return keep


def hungarian_accuracy(found, truth):
    """M3: frames on the best one-to-one cluster ↔ label assignment, over all frames."""
    found, truth = _check(found, truth)
    table = _contingency(found, truth)
    rows, cols = linear_sum_assignment(-table)
    return float(table[rows, cols].sum() / len(found))


def evaluate(found, truth, fps, margin_s=0.2, boundaries=None):
    """M1, M2, M3 (fractions) and Error k of one sequence; ``boundaries`` as in :func:`transition_mask`."""
    found, truth = _check(found, truth)
    keep = transition_mask(truth, fps, margin_s, boundaries)
    return {"M1": many_to_one_accuracy(found, truth),
            "M2": many_to_one_accuracy(found[keep], truth[keep]) if keep.any() else float("nan"),
            "M3": hungarian_accuracy(found, truth),
            "error_k": abs(len(np.unique(found)) - len(np.unique(truth)))}
