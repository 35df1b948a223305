"""Random forests in the phase space (thesis §4.5).

Training examples are patches of L frames of the multivariate embedding X̂ (eq. 4.12).  Each
node draws random relational tests (eq. 4.15) f = ‖X̂(t2, ξ2, χ) − X̂(t1, ξ1, χ)‖₂ with t1, t2
inside the patch, in one of three modes ν picked uniformly among those the data has:

* ``scalar``   — χ = 1 on scalar input variables (joint angles, silhouette measures);
* ``point``    — χ = 1 on input points: 3-D joint positions, or 2-D image points (x, y) such as
  a silhouette's reach points (``groups`` of width 3 or 2: their channels at once);
* ``embedded`` — χ = 1 : m, whole delay vectors of any variable (needs m > 1);
* ``area`` — an extension beyond the thesis, off by default (``modes=ORIENTED`` turns it on):
  the signed area swept by the point (z^ξ1, z^ξ2) of two scalar variables from t1 to t2 in the
  patch, closed by the chord back to t1 (the shoelace formula).  Eq. 4.15's distances are the
  same for a loop and its reverse (a reflection keeps every distance), so only the order of t1
  and t2 can tell them apart; the area's sign is the loop's orientation itself.  Where the data
  has 2-D points, half the area tests take one point's own (x, y) — the loop that point draws —
  and the rest any two scalar variables (an image point's coordinates count as scalars too).

Thresholds are drawn between the test's extremes at the node and the (test, threshold) of
largest information gain (eq. 4.14) splits it, down to depth D.  Leaves hold class
distributions, averaged over the M trees (eq. 4.13).  At test time patches are taken every
(L − 1)/2 frames, their votes aggregated per frame by a Gaussian Parzen window (eq. 4.16); a
sequence gets the class that is most probable in most frames, ties broken by the summed
probabilities.  Trees are stored as flat arrays and evaluated for all patches × trees at once.
"""

import numpy as np

from ..body.errors import InputError
from .base import SequenceClassifier, training_sources

MODES = ("scalar", "point", "embedded")
ORIENTED = MODES + ("area",)
ALL_MODES = ORIENTED
_TREE_ARRAYS = ("roots_", "t1_", "t2_", "idx1_", "idx2_", "mask_", "threshold_", "left_", "right_", "mode_",
                "value_")  # the flattened trees (see _store)


def entropy(counts):
    """Shannon entropy (nats) of class counts along the last axis (0 for empty sets)."""
    n = counts.sum(-1, keepdims=True)
    p = counts / np.maximum(n, 1)
    return -np.sum(np.where(p > 0, p * np.log(np.where(p > 0, p, 1)), 0.0), axis=-1)


def relational_values(patches, t1, t2, idx1, idx2, mask):
    """Eq. 4.15 for N patches (N×L×F) and K tests: N×K distances between two gathered points."""
    a = patches[:, t1[:, None], idx1]  # N×K×W
    b = patches[:, t2[:, None], idx2]
    return np.sqrt(np.sum(mask * (b - a) ** 2, axis=-1))


def swept_areas(x, y, t1, t2):
    """Signed areas (N×K) swept by the points (x, y) (N×L×K, one channel pair per test) from
    frame t1 to t2 (K,) and closed by the chord back: ½ Σ_{t1 ≤ t < t2} (x_t y_{t+1} − x_{t+1} y_t)
    + ½ (x_{t2} y_{t1} − x_{t1} y_{t2}) — positive counter-clockwise, zero when t1 = t2."""
    cross = x[:, :-1] * y[:, 1:] - x[:, 1:] * y[:, :-1]  # N×(L−1)×K
    prefix = np.concatenate([np.zeros_like(cross[:, :1]), np.cumsum(cross, axis=1)], axis=1)  # N×L×K
    k = np.arange(x.shape[2])
    a, b = prefix[:, t1, k], prefix[:, t2, k]
    chord = x[:, t2, k] * y[:, t1, k] - x[:, t1, k] * y[:, t2, k]
    return 0.5 * (b - a + chord)


class PhaseSpaceForest(SequenceClassifier):
    """Random forest on phase-space patches (§4.5); ``groups``: input point widths per channel group
    (1 a scalar, 2 an image point (x, y), 3 a 3-D point).

    ``patches_per_class`` training patches per class are drawn from its sequences (in
    proportion to their length), so classes weigh the same whatever their total duration.
    ``origin``: the scaled space's origin is also a candidate point of scalar tests, so a test
    can threshold one variable's value itself (|z^ξ(t) − 0|), not only its distance to another.
    ``sequence_scaling``: every sequence is first divided by its own mean absolute value (a size
    normalisation for pixel measures: silhouettes of taller or nearer subjects, §4.6.2).
    ``vote``: a sequence's class is the most probable one in most frames (``"majority"``,
    §4.6.1) or the one of largest mean per-frame probability (``"mean"``).

    When the embedding and the patch do not fit the shortest training sequence, τ and L shrink
    first, then m (:meth:`_fit_to_length`), with a warning; ``patch_length_`` and the embedder
    hold the settings used.  A shorter sequence to classify is padded by holding its end frames.
    """

    def __init__(self, n_trees=10, max_depth=10, patch_length=15, n_tests=200, n_thresholds=10,
                 patches_per_class=300, min_samples_split=4, modes=MODES, groups=None, m=None, max_delay=10,
                 max_dim=8, adaptive_delays=False, parzen_sigma=None, origin=False, sequence_scaling=False,
                 vote="majority", random_state=None):
        self.n_trees, self.max_depth, self.patch_length = n_trees, max_depth, patch_length
        self.n_tests, self.n_thresholds, self.patches_per_class = n_tests, n_thresholds, patches_per_class
        self.min_samples_split, self.modes, self.groups, self.m = min_samples_split, modes, groups, m
        self.max_delay, self.max_dim, self.adaptive_delays = max_delay, max_dim, adaptive_delays
        self.parzen_sigma, self.origin, self.sequence_scaling = parzen_sigma, origin, sequence_scaling
        self.vote, self.random_state = vote, random_state

    # ------------------------------------------------------------------ layout
    @property
    def min_length(self):
        return self.embedder_.min_length + self.patch_length_ - 1

    @property
    def stride(self):
        """Test patches every (L − 1)/2 frames (§4.5)."""
        return max(1, (self.patch_length_ - 1) // 2)

    def _layout(self):
        """Index arrays (into a frame's Ξ·m features, then the origin) of the candidate points of each mode."""
        m, Xi = self.embedder_.m_, self.n_features_in_
        groups = [1] * Xi if self.groups is None else list(self.groups)
        if sum(groups) != Xi or any(g not in (1, 2, 3) for g in groups):
            raise InputError(f"groups must be widths 1, 2 or 3 summing to the {Xi} channels (got {groups})",
                             source="PhaseSpaceForest")
        unknown = set(self.modes) - set(ALL_MODES)
        if unknown or self.vote not in ("majority", "mean"):
            raise InputError(f"modes must be among {ALL_MODES} and vote 'majority' or 'mean' (got "
                             f"{tuple(self.modes)}, {self.vote!r})", source="PhaseSpaceForest")
        first = np.concatenate([[0], np.cumsum(groups)[:-1]])
        width = max(3, m)
        layout = {}
        # an image point's coordinates are scalars too; a 3-D point's are not (eq. 4.15 on whole points)
        scalars = [[(c + k) * m] for c, g in zip(first, groups) if g < 3 for k in range(g)]
        points = [[(c + k) * m for k in range(g)] for c, g in zip(first, groups) if g > 1]
        # area tests on one image point's own (x, y): indices into ``scalars``
        position = {c: i for i, (c,) in enumerate(scalars)}
        self._point_pairs = np.array([[position[c * m], position[(c + 1) * m]] for c, g in zip(first, groups)
                                      if g == 2], dtype=int).reshape(-1, 2)
        embedded = [[xi * m + k for k in range(m)] for xi in range(Xi)] if m > 1 else []
        origin = [[Xi * m]] if self.origin else []  # the zero column appended by _frames
        areas = scalars if len(scalars) > 1 else []
        for mode, candidates in zip(ALL_MODES, (scalars + origin, points, embedded, areas)):
            if mode in self.modes and candidates:
                idx = np.zeros((len(candidates), width), dtype=int)
                mask = np.zeros((len(candidates), width))
                for i, c in enumerate(candidates):
                    idx[i, :len(c)], mask[i, :len(c)] = c, 1.0
                layout[mode] = (idx, mask)
        if not layout:
            raise InputError(f"no test mode of {tuple(self.modes)} applies to this data (m={m}, groups={groups})",
                             source="PhaseSpaceForest")
        self.modes_ = [mode for mode in ALL_MODES if mode in layout]
        return layout

    def _scaled(self, Z):
        Z = np.asarray(Z, dtype=float)
        return Z / max(float(np.mean(np.abs(Z))), 1e-12) if self.sequence_scaling else Z

    def _frames(self, Z, source="sequence"):
        """The T'×(Ξ·m + 1) per-frame features of one (scaled) sequence's embedding, and a zero column."""
        X = self.embedder_.embed(Z, source=source)
        X = X.reshape(len(X), -1)
        return np.column_stack([X, np.zeros(len(X))]).astype(np.float32)

    # ------------------------------------------------------------------ training
    def fit(self, X, y, sources=None):
        """Train on sequences ``X`` labelled ``y``; ``sources`` names each sequence in messages
        (e.g. its file and frames; default "training sequence i")."""
        if self.patch_length < 2 or self.max_depth < 1 or self.n_trees < 1 or self.n_tests < 1:
            raise InputError("patch_length ≥ 2, max_depth ≥ 1, n_trees ≥ 1 and n_tests ≥ 1 are required",
                             source="PhaseSpaceForest")
        sequences, encoded = self._fit_input(X, y)
        sources = training_sources(sources, len(sequences))
        sequences = [self._scaled(Z) for Z in sequences]
        shortest = int(np.argmin([len(Z) for Z in sequences]))
        self._check_length(sequences[shortest], sources[shortest])
        self.patch_length_ = int(self.patch_length)
        self.embedder_ = self._embedder().fit(sequences)
        self._fit_to_length(len(sequences[shortest]), sources[shortest])
        layout = self._layout()
        rng = np.random.default_rng(self.random_state)
        patches, labels = self._training_patches(sequences, encoded, sources, rng)
        trees = [self._grow(patches, labels, layout, rng) for _ in range(self.n_trees)]
        self._store(trees)
        return self

    def _embedder(self):
        from .embedding import Embedder

        return Embedder(self.m, self.max_delay, self.max_dim, self.adaptive_delays)

    def _fit_to_length(self, frames, source):
        """Shrink the largest delay and L (whichever spans more frames), then m, until (m − 1)·τ + L fits
        ``frames``; warn with the sizes.  Adaptive delays shrink per sequence already (only L and m here)."""
        import warnings

        emb = self.embedder_
        tau, L, m = int(emb.delays_.max()), self.patch_length_, emb.m_
        before = (m, tau, L)

        def need():
            return (m - 1) * (1 if self.adaptive_delays else tau) + L

        while need() > frames:
            if not self.adaptive_delays and tau > 1 and (m - 1) * tau >= L:
                tau -= 1
            elif L > 2:
                L -= 1
            else:
                m -= 1
        if (m, tau, L) != before:
            warnings.warn(f"{source} has {frames} frames, fewer than the forest needs ((m − 1)·τ + L = "
                          f"{(before[0] - 1) * before[1] + before[2]} with m={before[0]}, τ ≤ {before[1]}, "
                          f"L={before[2]}): trained with m={m}, τ ≤ {tau}, L={L}", UserWarning, stacklevel=3)
        emb.delays_ = np.minimum(emb.delays_, tau)
        emb.m_, self.patch_length_ = m, L

    def _training_patches(self, sequences, encoded, sources, rng):
        frames = [self._frames(Z, source) for Z, source in zip(sequences, sources)]
        L = self.patch_length_
        out, labels = [], []
        for c in range(len(self.classes_)):
            members = np.flatnonzero(encoded == c)
            spans = np.array([len(frames[i]) - L + 1 for i in members])
            owner = rng.choice(members, size=self.patches_per_class, p=spans / spans.sum())
            for i in owner:
                start = rng.integers(len(frames[i]) - L + 1)
                out.append(frames[i][start:start + L])
            labels += [c] * self.patches_per_class
        return np.stack(out), np.array(labels)

    def _random_tests(self, layout, rng, k):
        """k random tests: times, gathered indices, masks and their modes (area tests: t1 < t2, two channels)."""
        modes = rng.integers(len(self.modes_), size=k)
        width = next(iter(layout.values()))[0].shape[1]
        idx1, idx2 = np.zeros((k, width), int), np.zeros((k, width), int)
        mask = np.zeros((k, width))
        L = self.patch_length_
        t1, t2 = rng.integers(L, size=k), rng.integers(L, size=k)
        for mi, mode in enumerate(self.modes_):
            sel = np.flatnonzero(modes == mi)
            idx, msk = layout[mode]
            a = rng.integers(len(idx), size=len(sel))
            if mode == "area":  # two different channels (half the time one image point's x and y), t1 < t2
                b = (a + 1 + rng.integers(len(idx) - 1, size=len(sel))) % len(idx)
                pairs = self._point_pairs
                if len(pairs):
                    own = np.flatnonzero(rng.random(len(sel)) < 0.5)
                    chosen = pairs[rng.integers(len(pairs), size=len(own))]
                    a[own], b[own] = chosen[:, 0], chosen[:, 1]
                t1[sel] = rng.integers(L - 1, size=len(sel))
                t2[sel] = t1[sel] + 1 + (rng.random(len(sel)) * (L - 1 - t1[sel])).astype(int)
            else:
                b = rng.integers(len(idx), size=len(sel))
            idx1[sel], idx2[sel], mask[sel] = idx[a], idx[b], msk[a]
        return t1, t2, idx1, idx2, mask, modes

    def _area_mode(self):
        return self.modes_.index("area") if "area" in self.modes_ else -1

    def _test_values(self, patches, t1, t2, idx1, idx2, mask, modes):
        """Values (N×K) of K tests on N patches: eq. 4.15's distances, or swept areas for area tests."""
        area = modes == self._area_mode()
        values = np.empty((len(patches), len(t1)), dtype=np.float32)
        d = ~area
        values[:, d] = relational_values(patches, t1[d], t2[d], idx1[d], idx2[d], mask[d])
        if area.any():
            values[:, area] = swept_areas(patches[:, :, idx1[area, 0]], patches[:, :, idx2[area, 0]],
                                          t1[area], t2[area])
        return values

    def _grow(self, patches, labels, layout, rng):
        """One tree on a bootstrap sample, grown depth-first; nodes are dicts (test, children, distribution)."""
        C, H = len(self.classes_), self.n_thresholds
        sample = rng.integers(len(labels), size=len(labels))
        nodes = []
        stack = [(sample, 0, None)]
        while stack:
            members, depth, parent = stack.pop()
            node = len(nodes)
            if parent is not None:
                nodes[parent[0]][parent[1]] = node
            counts = np.bincount(labels[members], minlength=C).astype(float)
            nodes.append({"value": counts / counts.sum(), "left": node, "right": node, "test": None})
            if depth >= self.max_depth or len(members) < self.min_samples_split or np.count_nonzero(counts) < 2:
                continue
            t1, t2, idx1, idx2, mask, modes = self._random_tests(layout, rng, self.n_tests)
            values = self._test_values(patches[members], t1, t2, idx1, idx2, mask, modes)  # n×K
            low, high = values.min(0), values.max(0)
            # thresholds in the values' float32, so that the histogram below and the split compare alike
            # (a float64 threshold is rounded when compared with one float32 value: an empty child)
            thresholds = (low[:, None] + (high - low)[:, None] * np.sort(rng.random((self.n_tests, H)), axis=1)
                          ).astype(values.dtype)
            bins = np.sum(values[:, :, None] >= thresholds[None], axis=2)  # n×K in 0..H
            K = self.n_tests
            flat = (np.arange(K)[None, :] * (H + 1) + bins) * C + labels[members][:, None]
            hist = np.bincount(flat.ravel(), minlength=K * (H + 1) * C).reshape(K, H + 1, C)
            left = np.cumsum(hist, axis=1)[:, :H]  # values < threshold h
            right = counts[None, None] - left
            nl, nr = left.sum(-1), right.sum(-1)
            gain = -(nl * entropy(left) + nr * entropy(right)) / len(members)  # eq. 4.14
            gain = np.where((nl > 0) & (nr > 0), gain, -np.inf)
            k, h = np.unravel_index(np.argmax(gain), gain.shape)
            if not np.isfinite(gain[k, h]) or gain[k, h] <= -entropy(counts) + 1e-12:
                continue
            goes_left = values[:, k] < thresholds[k, h]
            nodes[node]["test"] = (t1[k], t2[k], idx1[k], idx2[k], mask[k], thresholds[k, h], modes[k])
            stack.append((members[~goes_left], depth + 1, (node, "right")))
            stack.append((members[goes_left], depth + 1, (node, "left")))
        return nodes

    def _store(self, trees):
        """Flatten the trees into arrays (global node ids; a leaf points to itself)."""
        width = max(3, self.embedder_.m_)
        sizes = [len(t) for t in trees]
        self.roots_ = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(int)
        n = sum(sizes)
        self.t1_, self.t2_ = np.zeros(n, int), np.zeros(n, int)
        self.idx1_, self.idx2_ = np.zeros((n, width), int), np.zeros((n, width), int)
        self.mask_ = np.zeros((n, width), np.float32)
        self.threshold_ = np.full(n, np.inf, np.float32)
        self.left_, self.right_ = np.zeros(n, int), np.zeros(n, int)
        self.mode_ = np.full(n, -1, int)
        self.value_ = np.zeros((n, len(self.classes_)))
        for root, tree in zip(self.roots_, trees):
            for i, node in enumerate(tree):
                g = root + i
                self.left_[g], self.right_[g] = root + node["left"], root + node["right"]
                self.value_[g] = node["value"]
                if node["test"] is not None:
                    t1, t2, i1, i2, msk, thr, mode = node["test"]
                    self.t1_[g], self.t2_[g], self.idx1_[g], self.idx2_[g] = t1, t2, i1, i2
                    self.mask_[g], self.threshold_[g], self.mode_[g] = msk, thr, mode
        self.depth_ = self.max_depth

    def _fitted_state(self):
        return {"modes": list(self.modes_), "patch_length": int(self.patch_length_)}, \
            {k: getattr(self, k) for k in _TREE_ARRAYS}

    def _restore(self, settings, arrays):
        self.modes_ = list(settings["modes"])
        self.patch_length_ = int(settings.get("patch_length", self.patch_length))
        for k in _TREE_ARRAYS:
            setattr(self, k, arrays[k])
        self.depth_ = self.max_depth

    # ------------------------------------------------------------------ testing
    def patch_proba(self, patches):
        """Eq. 4.13: class distributions P×C of patches (P×L×F), averaged over the trees."""
        P = len(patches)
        nodes = np.broadcast_to(self.roots_, (P, len(self.roots_))).copy()
        rows = np.arange(P)[:, None]
        area_mode = self._area_mode()
        for _ in range(self.depth_):
            t1, t2 = self.t1_[nodes], self.t2_[nodes]
            a = patches[rows[..., None], t1[..., None], self.idx1_[nodes]]
            b = patches[rows[..., None], t2[..., None], self.idx2_[nodes]]
            value = np.sqrt(np.sum(self.mask_[nodes] * (b - a) ** 2, axis=-1))
            area = self.mode_[nodes] == area_mode
            if area.any():
                p, k = np.nonzero(area)
                x = patches[p, :, self.idx1_[nodes[p, k], 0]].T[None]  # 1×L×n
                y = patches[p, :, self.idx2_[nodes[p, k], 0]].T[None]
                value[p, k] = swept_areas(x, y, t1[p, k], t2[p, k])[0]
            nodes = np.where(value < self.threshold_[nodes], self.left_[nodes], self.right_[nodes])
        return self.value_[nodes].mean(axis=1)

    def _padded(self, Z, source):
        """Z with its first and last frames held so that it spans :attr:`min_length` (a warning says so)."""
        missing = self.min_length - len(Z)
        if missing <= 0:
            return Z
        import warnings

        warnings.warn(f"{source} has {len(Z)} frames, fewer than the forest's {self.min_length}; its end frames "
                      f"are held to fill the patch", UserWarning, stacklevel=3)
        return np.concatenate([np.repeat(Z[:1], missing // 2, 0), Z, np.repeat(Z[-1:], missing - missing // 2, 0)])

    def frame_proba(self, Z, source="sequence"):
        """Per-frame class probabilities (T×C) over the input frames of one sequence (eq. 4.16).

        Patch centres are placed at the middle of the input frames their delay vectors span, so
        the Parzen window labels every input frame, the ends included.
        """
        Z = self._scaled(Z)
        T = len(Z)
        held = (self.min_length - T) // 2 if T < self.min_length else 0
        Z = self._padded(Z, source)
        frames = self._frames(Z, source)
        L, s = self.patch_length_, self.stride
        starts = np.arange(0, len(frames) - L + 1, s)
        patches = frames[starts[:, None] + np.arange(L)]
        votes = self.patch_proba(patches)
        taus = self.embedder_.delays_for(Z)
        centres = starts + (L - 1) / 2 + (self.embedder_.m_ - 1) * int(taus.max()) / 2 - held
        sigma = self.parzen_sigma or float(s)
        weights = np.exp(-0.5 * ((np.arange(T)[:, None] - centres[None]) / sigma) ** 2)
        weights /= np.maximum(weights.sum(axis=1, keepdims=True), 1e-300)
        return weights @ votes

    def _check_length(self, Z, source):
        """Any sequence of 3 frames or more: shorter ones than :attr:`min_length` are padded (:meth:`_padded`)."""
        if len(Z) < 3:
            raise InputError(f"the sequence has {len(Z)} frames; the forest needs at least 3", source=source)

    def predict_proba(self, X):
        """Mean per-frame probabilities of each sequence (Q×C)."""
        return np.stack([self.frame_proba(Z, f"sequence {i}").mean(0)
                         for i, Z in enumerate(self._predict_input(X))])

    def predict(self, X):
        """Majority of per-frame argmax labels, ties to the larger summed probability (§4.6.1); or,
        with ``vote="mean"``, the largest mean per-frame probability."""
        out = []
        for i, Z in enumerate(self._predict_input(X)):
            proba = self.frame_proba(Z, f"sequence {i}")
            if self.vote == "mean":
                out.append(np.argmax(proba.sum(0)))
                continue
            votes = np.bincount(proba.argmax(1), minlength=len(self.classes_))
            tied = votes == votes.max()
            out.append(np.argmax(np.where(tied, proba.sum(0), -np.inf)))
        return self.classes_[np.array(out)]

    # ------------------------------------------------------------------ inspection
    def selection_counts(self, names=None):
        """How often split nodes test each mode and each channel (Figs. 4.7–4.9, 4.13–4.17).

        Returns ``{"modes": {mode: n}, "channels": {name: n}}``; a channel counts once per node
        that reads it (either point of the test).
        """
        m = self.embedder_.m_
        names = names or [f"channel {c}" for c in range(self.n_features_in_)]
        split = self.mode_ >= 0
        modes = {mode: int(np.sum(self.mode_[split] == i)) for i, mode in enumerate(self.modes_)}
        channels = np.zeros(self.n_features_in_, int)
        for g in np.flatnonzero(split):
            used = self.idx1_[g][self.mask_[g] > 0].tolist() + self.idx2_[g][self.mask_[g] > 0].tolist()
            if self.mode_[g] == self._area_mode():
                used = [self.idx1_[g][0], self.idx2_[g][0]]
            channels[sorted({i // m for i in used if i < self.n_features_in_ * m})] += 1
        return {"modes": modes, "channels": dict(zip(names, channels.tolist()))}
