"""Recognition by trajectory matching in phase spaces (thesis §4.4.3–4.4.4).

The distance of Alg. 9 walks one phase portrait and predicts each point by the nearest of the
next δ points along the other (wrapping round for periodic motion), symmetrised by eq. 4.8.
All portrait pairs are walked in lock-step, vectorised over pairs, so a test sequence against
every template and variable costs one pass.  With m = 1 the distance is windowed DTW
(dtaidistance), as in the thesis' m = 1 experiments.  Two classifiers build on it: similarities
(eq. 4.9) fed to an RBF-SVM, and the per-variable weighted fusion of eq. 4.10–4.11.
"""

import numpy as np
from dtaidistance import dtw
from sklearn.svm import SVC

from ..body.errors import InputError
from .base import SequenceClassifier, ragged, softmax, unragged

PAIR_CHUNK = 4096


def prediction_distances(points_a, starts_a, lengths_a, points_b, starts_b, lengths_b, delta, periodic=True):
    """Alg. 9 d(X̂_a, X̂_b) for P pairs at once: mean squared prediction error of a's points.

    ``points_*`` are N×m arrays holding many portraits; pair p walks rows
    ``starts_a[p] … starts_a[p] + lengths_a[p] − 1`` of ``points_a`` and looks ahead at most
    ``delta`` rows along its portrait in ``points_b``.
    """
    starts_a, lengths_a = np.asarray(starts_a), np.asarray(lengths_a)
    starts_b, lengths_b = np.asarray(starts_b), np.asarray(lengths_b)
    P = len(starts_a)
    position = np.zeros(P, dtype=int)  # index of x_bl inside b's portrait
    total = np.sum((points_a[starts_a] - points_b[starts_b]) ** 2, axis=1)
    look = np.arange(delta)
    for n in range(1, int(lengths_a.max())):
        active = np.flatnonzero(lengths_a > n)
        candidates = position[active, None] + look
        nb = lengths_b[active, None]
        candidates = candidates % nb if periodic else np.minimum(candidates, nb - 1)
        target = points_a[starts_a[active] + n]
        errors = np.sum((points_b[starts_b[active, None] + candidates] - target[:, None]) ** 2, axis=2)
        best = np.argmin(errors, axis=1)
        total[active] += errors[np.arange(len(active)), best]
        position[active] = candidates[np.arange(len(active)), best]
    return total / lengths_a


class PortraitSet:
    """Phase portraits of many sequences, one flat (Σ T'_s·Ξ)×m array: row s, t, ξ."""

    def __init__(self, tensors):
        self.lengths = np.array([len(X) for X in tensors])
        self.n_variables = tensors[0].shape[1]
        self.m = tensors[0].shape[2]
        self.starts = np.concatenate([[0], np.cumsum(self.lengths * self.n_variables)[:-1]]).astype(int)
        self.points = np.concatenate([X.reshape(-1, self.m) for X in tensors])

    @classmethod
    def from_points(cls, points, lengths, n_variables, m):
        """Rebuild from the flat arrays (as stored in a model file)."""
        self = cls.__new__(cls)
        self.points, self.lengths = np.asarray(points, float), np.asarray(lengths, int)
        self.n_variables, self.m = int(n_variables), int(m)
        self.starts = np.concatenate([[0], np.cumsum(self.lengths * self.n_variables)[:-1]]).astype(int)
        return self


def _walk(a, b, pairs_a, pairs_b, variables, delta, periodic):
    """d(a_i, b_j) over the variables for index arrays of pairs (strided rows: step Ξ)."""
    Xi = a.n_variables
    out = np.empty(len(pairs_a))
    for lo in range(0, len(pairs_a), PAIR_CHUNK):
        sl = slice(lo, lo + PAIR_CHUNK)
        ia, ib, v = pairs_a[sl], pairs_b[sl], variables[sl]
        # re-lay each portrait contiguously so that Alg. 9 steps by one row
        A, sa, la = _contiguous(a, ia, v, Xi)
        B, sb, lb = _contiguous(b, ib, v, Xi)
        out[sl] = prediction_distances(A, sa, la, B, sb, lb, delta, periodic)
    return out


def _contiguous(portraits, sequences, variables, Xi):
    keys, inverse = np.unique(np.stack([sequences, variables], 1), axis=0, return_inverse=True)
    inverse = inverse.ravel()
    lengths = portraits.lengths[keys[:, 0]]
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(int)
    rows = np.concatenate([portraits.starts[s] + v + Xi * np.arange(n) for (s, v), n in zip(keys, lengths)])
    return portraits.points[rows], starts[inverse], lengths[inverse]


def portrait_distances(a, b, delta, periodic=True, symmetric_same=False):
    """e(X̂_a^ξ, X̂_b^ξ) of eq. 4.8 for every sequence of ``a`` × every sequence of ``b`` × ξ: Qa×Qb×Ξ.

    ``symmetric_same`` (a is b): only the upper triangle is walked, the diagonal is 0.
    """
    Qa, Qb, Xi = len(a.lengths), len(b.lengths), a.n_variables
    ii, jj, vv = np.meshgrid(np.arange(Qa), np.arange(Qb), np.arange(Xi), indexing="ij")
    keep = (ii < jj) if symmetric_same else np.ones_like(ii, dtype=bool)
    ii, jj, vv = ii[keep], jj[keep], vv[keep]
    forward = _walk(a, b, ii, jj, vv, delta, periodic)
    backward = _walk(b, a, jj, ii, vv, delta, periodic)
    E = np.zeros((Qa, Qb, Xi))
    E[ii, jj, vv] = 0.5 * (forward + backward)
    if symmetric_same:
        E[jj, ii, vv] = E[ii, jj, vv]
    return E


def dtw_distances(series_a, series_b, window_fraction, same=False):
    """Windowed DTW (dtaidistance) per channel, as a mean squared error: Qa×Qb×Ξ (m = 1)."""
    Qa, Qb, Xi = len(series_a), len(series_b), series_a[0].shape[1]
    longest = max(len(Z) for Z in list(series_a) + list(series_b))
    window = max(2, int(round(window_fraction * longest)))
    E = np.empty((Qa, Qb, Xi))
    for xi in range(Xi):
        if same:
            channel = [np.ascontiguousarray(Z[:, xi]) for Z in series_a]
            D = dtw.distance_matrix_fast(channel, window=window, compact=False)
            np.fill_diagonal(D, 0.0)
        else:
            channel = [np.ascontiguousarray(Z[:, xi]) for Z in list(series_a) + list(series_b)]
            D = dtw.distance_matrix_fast(channel, window=window, block=((0, Qa), (Qa, Qa + Qb)),
                                         compact=False)[:Qa, Qa:]
        lengths = np.array([max(len(a), len(b)) for a in series_a for b in series_b]).reshape(Qa, Qb)
        E[:, :, xi] = D ** 2 / lengths
    return E


class TrajectoryMatchingClassifier(SequenceClassifier):
    """Trajectory matching in phase space (§4.4.4): ``approach`` "svm" (eq. 4.9) or "weighted" (eq. 4.10–4.11).

    Distances e are divided by their median over the training pairs of each variable before
    exp(−e), so that every variable's similarity spans the same range.
    """

    def __init__(self, approach="svm", m=None, delta=10, periodic=True, max_delay=10, max_dim=8,
                 adaptive_delays=True, dtw_window=0.1, C=10.0, random_state=None):
        self.approach, self.m, self.delta, self.periodic = approach, m, delta, periodic
        self.max_delay, self.max_dim, self.adaptive_delays = max_delay, max_dim, adaptive_delays
        self.dtw_window, self.C, self.random_state = dtw_window, C, random_state

    def _templates(self, sequences):
        if self.embedder_.m_ == 1:
            return [self.embedder_.scale(Z) for Z in sequences]
        return PortraitSet([self.embedder_.embed(Z) for Z in sequences])

    def _distances(self, tests, same=False):
        if self.embedder_.m_ == 1:
            return dtw_distances(tests, self.templates_, self.dtw_window, same)
        return portrait_distances(tests, self.templates_, self.delta, self.periodic, symmetric_same=same)

    def fit(self, X, y, sources=None):
        if self.approach not in ("svm", "weighted"):
            raise InputError(f"approach must be 'svm' or 'weighted' (got {self.approach!r})",
                             source="TrajectoryMatchingClassifier")
        if self.delta < 1:
            raise InputError("delta must be ≥ 1", source="TrajectoryMatchingClassifier")
        sequences, self.y_ = self._fit_input(X, y)
        self._fit_embedder(sequences, sources=sources)
        self.templates_ = self._templates(sequences)
        E = self._distances(self.templates_, same=True)
        Q = len(sequences)
        off = ~np.eye(Q, dtype=bool)
        self.scales_ = np.maximum(np.median(E[off], axis=0), 1e-12)
        self._fit_fusion(E)
        return self

    def _fitted_state(self):
        arrays = {"y": self.y_, "scales": self.scales_, "train_distances": self.train_distances_}
        if self.embedder_.m_ == 1:
            arrays["series"], arrays["lengths"] = ragged(self.templates_)
            return {}, arrays
        arrays.update(points=self.templates_.points, lengths=self.templates_.lengths)
        return {"portraits": {"n_variables": self.templates_.n_variables, "m": self.templates_.m}}, arrays

    def _restore(self, settings, arrays):
        self.y_, self.scales_ = arrays["y"], arrays["scales"]
        if "portraits" in settings:
            shape = settings["portraits"]
            self.templates_ = PortraitSet.from_points(arrays["points"], arrays["lengths"], shape["n_variables"],
                                                      shape["m"])
        else:
            self.templates_ = unragged(arrays["series"], arrays["lengths"])
        self._fit_fusion(arrays["train_distances"])

    def _fit_fusion(self, E):
        """The SVM on eq. 4.9 similarities, or the eq. 4.10 weights, from training distances Q×Q×Ξ."""
        self.train_distances_ = E
        S = np.exp(-E / self.scales_)
        if self.approach == "svm":
            self.train_similarities_ = S.mean(axis=2)  # eq. 4.9
            self.svm_ = SVC(kernel="rbf", C=self.C, gamma="scale", random_state=self.random_state)
            self.svm_.fit(self.train_similarities_, self.y_)
        else:
            self.weights_ = self._variable_weights(E)

    def _variable_weights(self, E):
        """Eq. 4.10: w(ξ, y) ∝ tp / (tp + fp + fn) of leave-one-out 1-NN on variable ξ, Σ_ξ w = 1."""
        Q, _, Xi = E.shape
        C = len(self.classes_)
        masked = E + np.where(np.eye(Q, dtype=bool), np.inf, 0.0)[:, :, None]
        predicted = self.y_[np.argmin(masked, axis=1)]  # Q×Ξ
        truth = self.y_[:, None]
        w = np.zeros((Xi, C))
        for c in range(C):
            tp = np.sum((predicted == c) & (truth == c), axis=0)
            fp = np.sum((predicted == c) & (truth != c), axis=0)
            fn = np.sum((predicted != c) & (truth == c), axis=0)
            w[:, c] = tp / np.maximum(tp + fp + fn, 1)
        totals = w.sum(axis=0)
        return np.where(totals > 0, w / np.where(totals > 0, totals, 1), 1.0 / Xi)

    def predict_proba(self, X):
        sequences = self._predict_input(X)
        E = self._distances(self._templates(sequences))
        S = np.exp(-E / self.scales_)
        if self.approach == "svm":
            scores = self.svm_.decision_function(S.mean(axis=2))
            if scores.ndim == 1:
                scores = np.stack([-scores, scores], axis=1)
            return softmax(scores)
        C = len(self.classes_)
        best = np.stack([S[:, self.y_ == c, :].max(axis=1) for c in range(C)], axis=2)  # Q×Ξ×C
        fused = np.einsum("qxc,xc->qc", best, self.weights_)  # eq. 4.11
        return fused / np.maximum(fused.sum(axis=1, keepdims=True), 1e-300)
