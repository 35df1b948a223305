"""Random forests in the phase space (thesis §4.5).

Training examples are patches of L frames of the multivariate embedding X̂ (eq. 4.12).  Each
node draws random relational tests (eq. 4.15) f = ‖X̂(t2, ξ2, χ) − X̂(t1, ξ1, χ)‖₂ with t1, t2
inside the patch, in one of three modes ν picked uniformly among those the data has:

* ``scalar``   — χ = 1 on scalar input variables (joint angles, silhouette measures);
* ``point``    — χ = 1 on 3-D input points (joint positions: three channels at once);
* ``embedded`` — χ = 1 : m, whole delay vectors of any variable (needs m > 1).

Thresholds are drawn between the test's extremes at the node and the (test, threshold) of
largest information gain (eq. 4.14) splits it, down to depth D.  Leaves hold class
distributions, averaged over the M trees (eq. 4.13).  At test time patches are taken every
(L − 1)/2 frames, their votes aggregated per frame by a Gaussian Parzen window (eq. 4.16); a
sequence gets the class that is most probable in most frames, ties broken by the summed
probabilities.  Trees are stored as flat arrays and evaluated for all patches × trees at once.
"""

import numpy as np

from ..body.errors import InputError
from .base import SequenceClassifier

MODES = ("scalar", "point", "embedded")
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


class PhaseSpaceForest(SequenceClassifier):
    """Random forest on phase-space patches (§4.5); ``groups``: input point widths (1 or 3) per channel group.

    ``patches_per_class`` training patches per class are drawn from its sequences (in
    proportion to their length), so classes weigh the same whatever their total duration.
    """

    def __init__(self, n_trees=10, max_depth=10, patch_length=15, n_tests=200, n_thresholds=10,
                 patches_per_class=300, min_samples_split=4, modes=MODES, groups=None, m=None, max_delay=10,
                 max_dim=8, adaptive_delays=False, parzen_sigma=None, random_state=None):
        self.n_trees, self.max_depth, self.patch_length = n_trees, max_depth, patch_length
        self.n_tests, self.n_thresholds, self.patches_per_class = n_tests, n_thresholds, patches_per_class
        self.min_samples_split, self.modes, self.groups, self.m = min_samples_split, modes, groups, m
        self.max_delay, self.max_dim, self.adaptive_delays = max_delay, max_dim, adaptive_delays
        self.parzen_sigma, self.random_state = parzen_sigma, random_state

    # ------------------------------------------------------------------ layout
    @property
    def min_length(self):
        return self.embedder_.min_length + self.patch_length - 1

    @property
    def stride(self):
        """Test patches every (L − 1)/2 frames (§4.5)."""
        return max(1, (self.patch_length - 1) // 2)

    def _layout(self):
        """Index arrays (into a frame's Ξ·m features) of the candidate points of each mode."""
        m, Xi = self.embedder_.m_, self.n_features_in_
        groups = [1] * Xi if self.groups is None else list(self.groups)
        if sum(groups) != Xi or any(g not in (1, 3) for g in groups):
            raise InputError(f"groups must be widths 1 or 3 summing to the {Xi} channels (got {groups})",
                             source="PhaseSpaceForest")
        first = np.concatenate([[0], np.cumsum(groups)[:-1]])
        width = max(3, m)
        layout = {}
        scalars = [[c * m] for c, g in zip(first, groups) if g == 1]
        points = [[(c + k) * m for k in range(3)] for c, g in zip(first, groups) if g == 3]
        embedded = [[xi * m + k for k in range(m)] for xi in range(Xi)] if m > 1 else []
        for mode, candidates in zip(MODES, (scalars, points, embedded)):
            if mode in self.modes and candidates:
                idx = np.zeros((len(candidates), width), dtype=int)
                mask = np.zeros((len(candidates), width))
                for i, c in enumerate(candidates):
                    idx[i, :len(c)], mask[i, :len(c)] = c, 1.0
                layout[mode] = (idx, mask)
        if not layout:
            raise InputError(f"no test mode of {tuple(self.modes)} applies to this data (m={m}, groups={groups})",
                             source="PhaseSpaceForest")
        self.modes_ = [mode for mode in MODES if mode in layout]
        return layout

    def _frames(self, Z, source="sequence"):
        """The T'×(Ξ·m) per-frame features of one sequence's embedding."""
        X = self.embedder_.embed(Z, source=source)
        return X.reshape(len(X), -1).astype(np.float32)

    # ------------------------------------------------------------------ training
    def fit(self, X, y):
        if self.patch_length < 2 or self.max_depth < 1 or self.n_trees < 1 or self.n_tests < 1:
            raise InputError("patch_length ≥ 2, max_depth ≥ 1, n_trees ≥ 1 and n_tests ≥ 1 are required",
                             source="PhaseSpaceForest")
        sequences, encoded = self._fit_input(X, y)
        self._fit_embedder(sequences)
        layout = self._layout()
        rng = np.random.default_rng(self.random_state)
        patches, labels = self._training_patches(sequences, encoded, rng)
        trees = [self._grow(patches, labels, layout, rng) for _ in range(self.n_trees)]
        self._store(trees)
        return self

    def _training_patches(self, sequences, encoded, rng):
        frames = [self._frames(Z, f"training sequence {i}") for i, Z in enumerate(sequences)]
        L = self.patch_length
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
        """k random tests of eq. 4.15: times, gathered indices, masks and their modes."""
        modes = rng.integers(len(self.modes_), size=k)
        width = next(iter(layout.values()))[0].shape[1]
        idx1, idx2 = np.zeros((k, width), int), np.zeros((k, width), int)
        mask = np.zeros((k, width))
        for mi, mode in enumerate(self.modes_):
            sel = np.flatnonzero(modes == mi)
            idx, msk = layout[mode]
            a, b = rng.integers(len(idx), size=len(sel)), rng.integers(len(idx), size=len(sel))
            idx1[sel], idx2[sel], mask[sel] = idx[a], idx[b], msk[a]
        t1 = rng.integers(self.patch_length, size=k)
        t2 = rng.integers(self.patch_length, size=k)
        return t1, t2, idx1, idx2, mask, modes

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
            values = relational_values(patches[members], t1, t2, idx1, idx2, mask)  # n×K
            low, high = values.min(0), values.max(0)
            thresholds = low[:, None] + (high - low)[:, None] * np.sort(rng.random((self.n_tests, H)), axis=1)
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
        return {"modes": list(self.modes_)}, {k: getattr(self, k) for k in _TREE_ARRAYS}

    def _restore(self, settings, arrays):
        self.modes_ = list(settings["modes"])
        for k in _TREE_ARRAYS:
            setattr(self, k, arrays[k])
        self.depth_ = self.max_depth

    # ------------------------------------------------------------------ testing
    def patch_proba(self, patches):
        """Eq. 4.13: class distributions P×C of patches (P×L×F), averaged over the trees."""
        P = len(patches)
        nodes = np.broadcast_to(self.roots_, (P, len(self.roots_))).copy()
        rows = np.arange(P)[:, None]
        for _ in range(self.depth_):
            a = patches[rows[..., None], self.t1_[nodes][..., None], self.idx1_[nodes]]
            b = patches[rows[..., None], self.t2_[nodes][..., None], self.idx2_[nodes]]
            value = np.sqrt(np.sum(self.mask_[nodes] * (b - a) ** 2, axis=-1))
            nodes = np.where(value < self.threshold_[nodes], self.left_[nodes], self.right_[nodes])
        return self.value_[nodes].mean(axis=1)

    def frame_proba(self, Z, source="sequence"):
        """Per-frame class probabilities (T×C) over the input frames of one sequence (eq. 4.16).

        Patch centres are placed at the middle of the input frames their delay vectors span, so
        the Parzen window labels every input frame, the ends included.
        """
        frames = self._frames(Z, source)
        L, s = self.patch_length, self.stride
        starts = np.arange(0, len(frames) - L + 1, s)
        patches = frames[starts[:, None] + np.arange(L)]
        votes = self.patch_proba(patches)
        taus = self.embedder_.delays_for(Z)
        centres = starts + (L - 1) / 2 + (self.embedder_.m_ - 1) * int(taus.max()) / 2
        sigma = self.parzen_sigma or float(s)
        weights = np.exp(-0.5 * ((np.arange(len(Z))[:, None] - centres[None]) / sigma) ** 2)
        weights /= np.maximum(weights.sum(axis=1, keepdims=True), 1e-300)
        return weights @ votes

    def predict_proba(self, X):
        """Mean per-frame probabilities of each sequence (Q×C)."""
        return np.stack([self.frame_proba(Z, f"sequence {i}").mean(0)
                         for i, Z in enumerate(self._predict_input(X))])

    def predict(self, X):
        """Majority of per-frame argmax labels; ties go to the larger summed probability (§4.6.1)."""
        out = []
        for i, Z in enumerate(self._predict_input(X)):
            proba = self.frame_proba(Z, f"sequence {i}")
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
            used = set((self.idx1_[g][self.mask_[g] > 0] // m).tolist()) | set(
                (self.idx2_[g][self.mask_[g] > 0] // m).tolist())
            channels[list(used)] += 1
        return {"modes": modes, "channels": dict(zip(names, channels.tolist()))}
