"""Information-theoretic metric learning with triplet-derived bounds (thesis §5.3.2, eq. 5.2–5.3).

ITML [DKJ⁺07] minimises D_ld(A, A0) + λ·D_ld(diag ξ, diag c) subject to
δ_ij (ξ_ij − (x_i − x_j)ᵀ A (x_i − x_j)) ≥ 0 by cyclic Bregman projections, each a rank-one
update of A.  The bounds c_ij come from random triplets and the Euclidean (squared)
distances inside them: the five label cases, and the six temporal-alignment cases that
replace the all-same-label case (thesis §5.3.2).
"""

from dataclasses import dataclass

import numpy as np
from scipy.linalg.blas import dsymv, dsyr
from threadpoolctl import threadpool_limits

from ..body.errors import InputError


@dataclass
class Constraints:
    """Pairs (N×2 indices), similarity signs δ (N,) in {+1, −1} and bounds c (N,)."""

    pairs: np.ndarray
    signs: np.ndarray
    bounds: np.ndarray


def _triplet_distances(x, triplets):
    i, j, k = triplets.T
    d_ij = np.sum((x[i] - x[j]) ** 2, axis=1)
    d_ik = np.sum((x[i] - x[k]) ** 2, axis=1)
    d_jk = np.sum((x[j] - x[k]) ** 2, axis=1)
    return d_ij, d_ik, d_jk


def label_case_bounds(d_ij, d_ik, d_jk, same_ij, same_ik, same_jk):
    """Signs and bounds of the five label cases of a triplet (thesis §5.3.2).

    y_i = y_j = y_k: d_A(i,j) ≤ max(d_ij, d_ik, d_jk);  y_i = y_j ≠ y_k: ≤ min(d_ik, d_jk);
    y_i ≠ y_j, y_i = y_k: ≥ d_ik;  y_i ≠ y_j, y_j = y_k: ≥ d_jk;  all different: ≥ min(d_ij, d_ik, d_jk).
    """
    all_d = np.stack([d_ij, d_ik, d_jk])
    signs = np.where(same_ij, 1, -1)
    bounds = np.select(
        [same_ij & same_ik, same_ij, same_ik, same_jk],
        [all_d.max(axis=0), np.minimum(d_ik, d_jk), d_ik, d_jk],
        default=all_d.min(axis=0))
    return signs, bounds


def alignment_case_bounds(d_ij, d_ik, d_jk, aligned_ij, aligned_ik, aligned_jk):
    """Signs and bounds of the six alignment cases of a same-label triplet (thesis §5.3.2).

    all aligned: ≤ max(d_ij, d_ik, d_jk);  only (i,j): ≤ min(d_ik, d_jk);  only (i,k): ≥ d_ik;
    only (j,k): ≥ d_jk;  all but (i,j): ≥ max(d_ik, d_jk);  none (and any other): ≥ min of the three.
    """
    all_d = np.stack([d_ij, d_ik, d_jk])
    count = aligned_ij.astype(int) + aligned_ik + aligned_jk
    all_aligned = count == 3
    only_ij = aligned_ij & (count == 1)
    only_ik = aligned_ik & (count == 1)
    only_jk = aligned_jk & (count == 1)
    all_but_ij = ~aligned_ij & aligned_ik & aligned_jk
    signs = np.where(all_aligned | only_ij, 1, -1)
    bounds = np.select([all_aligned, only_ij, only_ik, only_jk, all_but_ij],
                       [all_d.max(axis=0), np.minimum(d_ik, d_jk), d_ik, d_jk, np.maximum(d_ik, d_jk)],
                       default=all_d.min(axis=0))
    return signs, bounds


def triplet_constraints(x, labels, n_triplets, rng, phase=None, phase_tolerance=1):
    """ITML constraints from ``n_triplets`` random triplets of labelled features.

    ``phase`` (N,), when given, is each frame's index on its class' DTW reference
    (see :func:`alignment_phases`); then same-label triplets use the six alignment cases,
    two frames being aligned when their phases differ by at most ``phase_tolerance``.
    """
    x = np.asarray(x, dtype=float)
    labels = np.asarray(labels)
    if len(labels) != len(x) or len(x) < 3:
        raise InputError("metric learning needs at least 3 labelled feature vectors, one label each",
                         source="metric learning", where="labels")
    if len(np.unique(labels)) < 2:
        raise InputError("metric learning needs at least two different action labels", source="metric learning",
                         where="labels")
    triplets = rng.integers(0, len(x), size=(4 * n_triplets, 3))
    distinct = (triplets[:, 0] != triplets[:, 1]) & (triplets[:, 0] != triplets[:, 2]) & \
               (triplets[:, 1] != triplets[:, 2])
    triplets = triplets[distinct][:n_triplets]
    d_ij, d_ik, d_jk = _triplet_distances(x, triplets)
    y = labels[triplets]
    same_ij, same_ik, same_jk = y[:, 0] == y[:, 1], y[:, 0] == y[:, 2], y[:, 1] == y[:, 2]
    signs, bounds = label_case_bounds(d_ij, d_ik, d_jk, same_ij, same_ik, same_jk)
    if phase is not None:
        p = np.asarray(phase)[triplets]
        aligned = [np.abs(p[:, a] - p[:, b]) <= phase_tolerance for a, b in ((0, 1), (0, 2), (1, 2))]
        a_signs, a_bounds = alignment_case_bounds(d_ij, d_ik, d_jk, *aligned)
        same_all = same_ij & same_ik
        signs = np.where(same_all, a_signs, signs)
        bounds = np.where(same_all, a_bounds, bounds)
    keep = bounds > 0
    return Constraints(triplets[keep, :2], signs[keep], bounds[keep])


def alignment_phases(x, labels, sequence_ids):
    """Each frame's position on a per-class reference segment, by DTW (thesis §5.3.2, alignment).

    Segments are runs of one label inside one sequence; every segment of a class is aligned by
    dynamic time warping to the class' longest segment, whose frames keep their own index; a
    frame warped onto several reference frames takes their mean.
    """
    from dtaidistance import dtw_ndim

    x = np.asarray(x, dtype=float)
    labels = np.asarray(labels)
    ids = np.asarray(sequence_ids)
    change = np.flatnonzero((labels[1:] != labels[:-1]) | (ids[1:] != ids[:-1])) + 1
    bounds = np.concatenate([[0], change, [len(labels)]])
    segments = list(zip(bounds[:-1], bounds[1:]))
    phase = np.zeros(len(x), dtype=int)
    for label in np.unique(labels):
        mine = [s for s in segments if labels[s[0]] == label]
        ref_start, ref_end = max(mine, key=lambda s: s[1] - s[0])
        reference = np.ascontiguousarray(x[ref_start:ref_end])
        for start, end in mine:
            if (start, end) == (ref_start, ref_end):
                phase[start:end] = np.arange(end - start)
                continue
            path = np.array(dtw_ndim.warping_path(np.ascontiguousarray(x[start:end]), reference, use_c=True))
            matched_sum = np.bincount(path[:, 0], weights=path[:, 1], minlength=end - start)
            phase[start:end] = np.round(matched_sum / np.bincount(path[:, 0], minlength=end - start))
    return phase


def learn_itml(x, constraints, slack=1.0, a0=None, max_sweeps=50, tolerance=1e-3):
    """ITML by Bregman projections (eq. 5.3); ``slack`` is the thesis' λ (the γ of [DKJ⁺07]).

    Returns the learned positive-definite matrix A (D×D).  Each sweep visits every
    constraint once; iteration stops when the dual variables change by less than
    ``tolerance`` relative to their size.
    """
    x = np.asarray(x, dtype=float)
    if slack <= 0:
        raise InputError(f"the slack trade-off λ must be positive (got {slack})", source="metric learning")
    A = np.asfortranarray(np.eye(x.shape[1]) if a0 is None else np.array(a0, dtype=float))
    diffs = x[constraints.pairs[:, 0]] - x[constraints.pairs[:, 1]]
    signs = constraints.signs.astype(float)
    xi = constraints.bounds.astype(float).copy()
    duals = np.zeros(len(xi))
    # rank-one updates on the upper triangle, single-threaded BLAS: tiny matrices, many steps
    with threadpool_limits(1):
        for _ in range(max_sweeps):
            previous = duals.copy()
            for c in range(len(xi)):
                v = diffs[c]
                Av = dsymv(1.0, A, v)
                p = float(v @ Av)
                if p <= 1e-12:
                    continue
                delta = signs[c]
                alpha = min(duals[c], 0.5 * delta * (1.0 / p - slack / xi[c]))
                beta = delta * alpha / (1.0 - delta * alpha * p)
                xi[c] = slack * xi[c] / (slack + delta * alpha * xi[c])
                duals[c] -= alpha
                A = dsyr(beta, Av, a=A, overwrite_a=1)
            change = np.abs(duals - previous).sum()
            if change <= tolerance * max(np.abs(duals).sum(), 1e-12):
                break
    return np.triu(A) + np.triu(A, 1).T


def metric_transform(A):
    """L with A = Lᵀ L: Euclidean distances of ``x @ L.T`` equal d_A (eq. 5.2)."""
    values, vectors = np.linalg.eigh(0.5 * (A + A.T))
    return (vectors * np.sqrt(np.maximum(values, 0.0))).T
