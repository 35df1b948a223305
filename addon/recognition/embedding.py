"""Time-delay embeddings (thesis §4.4.1–4.4.2, §4.5): delays, dimensions, delay vectors.

* :func:`mutual_information` — the *equal-width histogram plug-in estimator* on values
  normalised to [0, 1] (Alg. 7 line 2): I = Σ p(a,b) log p(a,b) / (p(a) p(b)) in nats over a
  ``bins``×``bins`` grid.  (Libraries differ by ~2× on the same signal — adaptive partitions,
  kNN estimators, log bases —, so the estimator is fixed and named here.)
* :func:`embedding_delay` — the first minimum of I(τ) with the circular delay of Alg. 7.
* :func:`cao_e1` — Cao's E1(m) (Alg. 8, [Cao97]) with maximum-norm nearest neighbours.
* :func:`minimum_common_dimension` — E1 averaged over every series of a training set, nearest
  neighbours within each series, and the 0.9 / 0.1 rule of §4.4.2.
* :func:`delay_vectors` (eq. 4.4) and :func:`multivariate_embedding` (eq. 4.12).
"""

import numpy as np
from scipy.spatial import cKDTree

from ..body.errors import InputError

SATURATION = 0.9  # §4.4.2: E1(m + 1) must exceed this …
SETTLED = 0.1  # … and change by less than this from E1(m)


def check_series(z, source="series", min_length=2):
    """A finite, non-constant 1-D float series of at least ``min_length`` samples."""
    z = np.asarray(z, dtype=float)
    if z.ndim != 1:
        raise InputError(f"expected a 1-D series, got shape {z.shape}", source=source)
    if len(z) < min_length:
        raise InputError(f"the series has {len(z)} frames; at least {min_length} are needed", source=source)
    if not np.all(np.isfinite(z)):
        raise InputError(f"the series holds NaN or infinite values at frames "
                         f"{np.flatnonzero(~np.isfinite(z))[:5].tolist()}", source=source)
    if np.ptp(z) <= 1e-12 * max(1.0, np.abs(z).max()):
        raise InputError("the series is constant: its mutual information (and embedding) is undefined",
                         source=source)
    return z


def default_bins(n):
    """Histogram bins for n samples: Sturges' rule ⌈log2 n⌉ + 1, at least 4."""
    return max(4, int(np.ceil(np.log2(max(n, 2)))) + 1)


def _unit(z):
    return (z - z.min()) / np.ptp(z)


def _binned(z, bins):
    return np.minimum((_unit(z) * bins).astype(int), bins - 1)


def _plug_in(joint):
    """Σ p log p/(p_a p_b) (nats) of joint histograms (…×B×B)."""
    joint = joint / joint.sum(axis=(-2, -1), keepdims=True)
    outer = joint.sum(-1)[..., :, None] * joint.sum(-2)[..., None, :]
    nz = joint > 0
    return np.sum(np.where(nz, joint * np.log(np.where(nz, joint, 1) / np.where(nz, outer, 1)), 0.0), axis=(-2, -1))


def mutual_information(a, b, bins=None):
    """Equal-width histogram plug-in MI (nats) of two equally long series, each scaled to [0, 1]."""
    a = check_series(a, "mutual_information a")
    b = check_series(b, "mutual_information b")
    if len(a) != len(b):
        raise InputError(f"series of different lengths ({len(a)}, {len(b)})", source="mutual_information")
    bins = bins or default_bins(len(a))
    joint = np.bincount(_binned(a, bins) * bins + _binned(b, bins), minlength=bins * bins)
    return float(_plug_in(joint.reshape(bins, bins).astype(float)))


def mutual_information_curve(z, max_delay, bins=None):
    """I(τ) for τ = 1 … max_delay between z and its circularly delayed copy (Alg. 7 line 5)."""
    z = check_series(z, "embedding delay", min_length=max_delay + 2)
    bins = bins or default_bins(len(z))
    q = _binned(z, bins)
    taus = np.arange(1, max_delay + 1)
    delayed = q[(np.arange(len(z))[None, :] + taus[:, None]) % len(z)]
    index = ((taus[:, None] - 1) * bins + q[None, :]) * bins + delayed
    joint = np.bincount(index.ravel(), minlength=max_delay * bins * bins).reshape(max_delay, bins, bins)
    return _plug_in(joint.astype(float))


def embedding_delay(z, max_delay=10, bins=None):
    """The embedding delay τ: the first local minimum of the MI curve (Alg. 7).

    Alg. 7 as listed stops at the first τ whose MI no longer decreases; the minimum itself is
    the τ before it, which is what we return.  A curve still falling at ``max_delay`` gives
    ``max_delay``.  ``max_delay`` is capped at (T − 2) so short series still get a delay.
    """
    z = np.asarray(z, dtype=float)
    max_delay = int(min(max_delay, len(z) - 2))
    if max_delay < 1:
        raise InputError(f"the series has {len(z)} frames; the embedding delay needs at least 3",
                         source="embedding delay")
    curve = mutual_information_curve(z, max_delay, bins)
    rising = np.flatnonzero(curve[1:] >= curve[:-1])
    return int(rising[0] + 1) if len(rising) else max_delay


def delay_vectors(z, tau, m):
    """Eq. 4.4: rows [z(t), z(t+τ), …, z(t+(m−1)τ)] for t = 0 … T−1−(m−1)τ."""
    z = np.asarray(z, dtype=float)
    n = len(z) - (m - 1) * tau
    if n < 1:
        raise InputError(f"the series has {len(z)} frames; embedding with m={m}, τ={tau} needs at least "
                         f"{(m - 1) * tau + 1}", source="delay vectors")
    return np.stack([z[k * tau:k * tau + n] for k in range(m)], axis=1)


def multivariate_embedding(Z, taus, m):
    """Eq. 4.12: the T'×Ξ×m tensor X̂(t, ξ, χ) = z^ξ(t + χ τ_ξ), T' = T − (m−1)·max τ."""
    Z = np.asarray(Z, dtype=float)
    taus = np.asarray(taus, dtype=int)
    n = len(Z) - (m - 1) * int(taus.max())
    if n < 1:
        raise InputError(f"the sequence has {len(Z)} frames; embedding with m={m} and delays up to "
                         f"{int(taus.max())} needs at least {(m - 1) * int(taus.max()) + 1}", source="embedding")
    rows = np.arange(n)[:, None] + np.arange(m)[None, :] * taus[:, None, None]  # Ξ×n×m
    return np.take_along_axis(Z.T[:, :, None], rows.reshape(len(taus), -1, 1), axis=1).reshape(
        len(taus), n, m).transpose(1, 0, 2)


def _nearest_other(points):
    """Index of each point's nearest neighbour (max-norm) at a non-zero distance (Cao97)."""
    tree = cKDTree(points)
    k = min(len(points), 8)
    dist, idx = tree.query(points, k=k, p=np.inf)
    dist, idx = dist.reshape(len(points), k), idx.reshape(len(points), k)
    valid = dist > 1e-12
    first = np.where(valid.any(1), valid.argmax(1), k - 1)
    return idx[np.arange(len(points)), first], dist[np.arange(len(points)), first]


def cao_e_values(z, tau, max_dim):
    """E(m) for m = 1 … max_dim + 1 (Alg. 8 line 8): mean ratio a(i, m) of neighbour distances."""
    z = _unit(check_series(z, "Cao's method", min_length=2 * tau + 3))
    E = []
    for m in range(1, max_dim + 2):
        n = len(z) - m * tau
        if n < 3:
            break
        low = delay_vectors(z[:n + (m - 1) * tau], tau, m)
        high = delay_vectors(z[:n + m * tau], tau, m + 1)
        j, d_low = _nearest_other(low)
        d_high = np.abs(high - high[j]).max(1)
        E.append(np.mean(d_high / np.maximum(d_low, 1e-12)))
    return np.array(E)


def cao_e1(z, tau, max_dim=8):
    """Cao's E1(m) = E(m+1)/E(m) for m = 1 … max_dim (Alg. 8; shorter when the series is short)."""
    E = cao_e_values(z, tau, max_dim)
    return E[1:] / E[:-1]


def dimension_from_e1(e1, saturation=SATURATION, settled=SETTLED):
    """§4.4.2: the first m with E1(m+1) > 0.9 and E1(m+1) − E1(m) < 0.1 (e1[0] is E1(1)).

    Returns that m + 1 — the dimension where E1 has settled (Alg. 8 line 18, m_opt = m − 1 at
    the break) — or the largest dimension with a known E1 when it never settles.
    """
    e1 = np.asarray(e1, dtype=float)
    for m in range(1, len(e1)):
        if e1[m] > saturation and abs(e1[m] - e1[m - 1]) < settled:
            return m + 1
    return max(len(e1), 1)


def minimum_common_dimension(sequences, delays, max_dim=8, saturation=SATURATION, settled=SETTLED):
    """Minimum common embedding dimension of a training set (§4.4.2).

    ``sequences``: list of T_i×Ξ arrays; ``delays``: list of (Ξ,) delays per sequence.  E1 is
    computed on every univariate series (neighbours within that series) and averaged over the
    series long enough for each m.  Returns ``(m, mean_e1)``.
    """
    curves, shortest_need = [], None
    for Z, taus in zip(sequences, delays):
        need = 2 * int(np.min(taus)) + 3
        shortest_need = need if shortest_need is None else min(shortest_need, need)
        for xi in range(Z.shape[1]):
            try:
                curves.append(cao_e1(Z[:, xi], int(taus[xi]), max_dim))
            except InputError:
                continue  # too short for this delay, or constant in this sequence
    curves = [c for c in curves if len(c)]
    if not curves:
        raise InputError(f"no training series is long enough for Cao's method: it needs at least {shortest_need} "
                         f"frames (2τ + 3); give longer examples or a fixed dimension m",
                         source="minimum common embedding dimension")
    length = max(len(c) for c in curves)
    padded = np.full((len(curves), length), np.nan)
    for i, c in enumerate(curves):
        padded[i, :len(c)] = c
    mean_e1 = np.nanmean(padded, axis=0)
    return dimension_from_e1(mean_e1, saturation, settled), mean_e1


class Embedder:
    """The common phase space of a training set: channel scaling, delays τ_ξ and dimension m.

    Channels are scaled to [0, 1] by their training range (Alg. 7 line 2).  The delay of each
    channel is the first MI minimum (Alg. 7) — per input sequence when ``adaptive_delays`` (the
    thesis' choice for segmented actions: a slower performance gets a longer delay), else the
    median over the training sequences.  ``m`` is the minimum common embedding dimension
    (§4.4.2) unless given.
    """

    def __init__(self, m=None, max_delay=10, max_dim=8, adaptive_delays=False, bins=None):
        self.m, self.max_delay, self.max_dim = m, max_delay, max_dim
        self.adaptive_delays, self.bins = adaptive_delays, bins

    def fit(self, sequences, names=None):
        stacked = np.concatenate(sequences)
        self.low_ = stacked.min(0)
        span = stacked.max(0) - self.low_
        constant = np.flatnonzero(span <= 1e-12 * np.maximum(1.0, np.abs(stacked).max(0)))
        if len(constant):
            labels = [names[c] if names else f"channel {c}" for c in constant]
            raise InputError(f"constant over all training data (mutual information undefined): "
                             f"{', '.join(map(str, labels))}; drop these channels", source="embedding")
        self.span_ = span
        per_sequence = np.array([self._estimate_delays(self.scale(Z), fallback=None) for Z in sequences])
        defined = ~np.isnan(per_sequence)
        median = np.array([np.median(col[ok]) if ok.any() else 1.0 for col, ok in zip(per_sequence.T, defined.T)])
        self.delays_ = np.maximum(1, np.rint(median)).astype(int)
        training_delays = (per_sequence_delays(per_sequence, self.delays_) if self.adaptive_delays
                           else [self.delays_] * len(sequences))
        if self.m is None:
            self.m_, self.e1_ = minimum_common_dimension([self.scale(Z) for Z in sequences], training_delays,
                                                         self.max_dim)
        else:
            self.m_, self.e1_ = int(self.m), np.array([])
        if self.m_ < 1:
            raise InputError(f"the embedding dimension must be ≥ 1 (got {self.m_})", source="embedding")
        return self

    def _estimate_delays(self, scaled, fallback):
        """MI delay per channel of one scaled sequence; ``fallback`` (or NaN) where undefined."""
        out = []
        for xi in range(scaled.shape[1]):
            try:
                out.append(embedding_delay(scaled[:, xi], self.max_delay, self.bins))
            except InputError:
                out.append(np.nan if fallback is None else fallback[xi])
        return out

    def scale(self, Z):
        return (np.asarray(Z, dtype=float) - self.low_) / self.span_

    def delays_for(self, Z):
        """Delays (Ξ,) used to embed the sequence Z."""
        if not self.adaptive_delays:
            return self.delays_
        taus = np.asarray(self._estimate_delays(self.scale(Z), self.delays_), dtype=int)
        if self.m_ > 1:  # keep at least half of a short sequence's frames
            taus = np.minimum(taus, max(1, (len(Z) - 1) // (2 * (self.m_ - 1))))
        return taus

    @property
    def min_length(self):
        """Frames needed to embed a sequence: (m − 1)·max τ + 1, or m with adaptive (shrinkable) delays."""
        return self.m_ if self.adaptive_delays else (self.m_ - 1) * int(self.delays_.max()) + 1

    def describe(self):
        delays = "adaptive delays" if self.adaptive_delays else f"delays up to {int(self.delays_.max())}"
        return f"embedding m={self.m_}, {delays}"

    def embed(self, Z, source="sequence"):
        """The scaled T'×Ξ×m phase-space tensor of eq. 4.12."""
        Z = np.asarray(Z, dtype=float)
        if Z.shape[1] != len(self.delays_):
            raise InputError(f"expected {len(self.delays_)} channels, got {Z.shape[1]}", source=source)
        taus = self.delays_for(Z)
        need = (self.m_ - 1) * int(taus.max()) + 1
        if len(Z) < need:
            raise InputError(f"the sequence has {len(Z)} frames; the embedding (m={self.m_}, delays up to "
                             f"{int(taus.max())}) needs at least {need}", source=source)
        return multivariate_embedding(self.scale(Z), taus, self.m_)

    def to_dict(self):
        return {"m": int(self.m_), "max_delay": self.max_delay, "max_dim": self.max_dim,
                "adaptive_delays": bool(self.adaptive_delays), "bins": self.bins,
                "delays": self.delays_.tolist(), "low": self.low_.tolist(), "span": self.span_.tolist(),
                "e1": np.asarray(self.e1_).tolist()}

    @classmethod
    def from_dict(cls, data):
        self = cls(int(data["m"]), data["max_delay"], data["max_dim"], data["adaptive_delays"], data["bins"])
        self.m_ = int(data["m"])
        self.delays_ = np.asarray(data["delays"], dtype=int)
        self.low_, self.span_ = np.asarray(data["low"], float), np.asarray(data["span"], float)
        self.e1_ = np.asarray(data["e1"], float)
        return self


def per_sequence_delays(per_sequence, fallback):
    """Rows of per-sequence delays with undefined (NaN) entries replaced by ``fallback``."""
    return [np.where(np.isnan(row), fallback, row).astype(int) for row in per_sequence]
