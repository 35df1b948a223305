"""Recognition by a Bag of Delay-Vectors (thesis §4.4.5).

Per variable ξ, the delay vectors of all training sequences are clustered into ``n_words``
words — k-means, or Ward's agglomerative clustering with a Gaussian per cluster (a test vector
goes to its most probable cluster).  A sequence becomes the stack of its Ξ normalised word
histograms, classified by an SVM with the χ² kernel.
"""

import numpy as np
from sklearn.cluster import AgglomerativeClustering, KMeans
from sklearn.metrics.pairwise import additive_chi2_kernel
from sklearn.svm import SVC

from ..body.errors import InputError
from .base import SequenceClassifier, softmax

COVARIANCE_FLOOR = 1e-4  # added to cluster covariances (delay vectors live in [0, 1]^m)


class GaussianCodebook:
    """Words as Gaussians (means, covariances, weights) from Ward clusters; assigns by likelihood."""

    def __init__(self, means, covariances, log_weights):
        self.means, self.covariances, self.log_weights = means, covariances, log_weights
        self._inverse = np.linalg.inv(covariances)
        self._log_norm = -0.5 * np.linalg.slogdet(covariances)[1]

    @classmethod
    def from_labels(cls, points, labels):
        k, m = labels.max() + 1, points.shape[1]
        means = np.stack([points[labels == c].mean(0) for c in range(k)])
        covariances = np.stack([np.cov(points[labels == c].T, bias=True).reshape(m, m) if np.sum(labels == c) > 1
                                else np.zeros((m, m)) for c in range(k)]) + COVARIANCE_FLOOR * np.eye(m)
        weights = np.bincount(labels, minlength=k) / len(labels)
        return cls(means, covariances, np.log(weights))

    def assign(self, points):
        diff = points[:, None, :] - self.means[None]
        mahalanobis = np.einsum("nki,kij,nkj->nk", diff, self._inverse, diff)
        return np.argmax(self.log_weights + self._log_norm - 0.5 * mahalanobis, axis=1)


class BagOfDelayVectorsClassifier(SequenceClassifier):
    """BoDV (§4.4.5): ``clustering`` "kmeans" or "ward"; ``n_words`` per variable; χ²-kernel SVM.

    Ward clustering keeps at most ``max_cluster_points`` delay vectors per variable (a random,
    seeded subset — the thesis down-samples 4:1 for the same memory reason).
    """

    def __init__(self, n_words=16, clustering="kmeans", m=None, max_delay=10, max_dim=8, adaptive_delays=True,
                 C=10.0, max_cluster_points=3000, random_state=None):
        self.n_words, self.clustering, self.m = n_words, clustering, m
        self.max_delay, self.max_dim, self.adaptive_delays = max_delay, max_dim, adaptive_delays
        self.C, self.max_cluster_points, self.random_state = C, max_cluster_points, random_state

    def fit(self, X, y, sources=None):
        if self.clustering not in ("kmeans", "ward"):
            raise InputError(f"clustering must be 'kmeans' or 'ward' (got {self.clustering!r})",
                             source="BagOfDelayVectorsClassifier")
        if self.n_words < 2:
            raise InputError("n_words must be ≥ 2", source="BagOfDelayVectorsClassifier")
        sequences, self.y_ = self._fit_input(X, y)
        self._fit_embedder(sequences, sources=sources)
        tensors = [self.embedder_.embed(Z) for Z in sequences]
        rng = np.random.default_rng(self.random_state)
        self.codebooks_ = []
        for xi in range(self.n_features_in_):
            points = np.concatenate([X_[:, xi, :] for X_ in tensors])
            k = min(self.n_words, len(np.unique(points, axis=0)))
            if self.clustering == "kmeans":
                seed = int(rng.integers(2**31))
                km = KMeans(n_clusters=k, n_init=2, random_state=seed).fit(points)
                self.codebooks_.append(GaussianCodebook(km.cluster_centers_, np.broadcast_to(
                    np.eye(points.shape[1]), (k, points.shape[1], points.shape[1])).copy(), np.zeros(k)))
            else:
                if len(points) > self.max_cluster_points:
                    points = points[rng.choice(len(points), self.max_cluster_points, replace=False)]
                labels = AgglomerativeClustering(n_clusters=k, linkage="ward").fit_predict(points)
                self.codebooks_.append(GaussianCodebook.from_labels(points, labels))
        self.train_histograms_ = np.stack([self._histogram(X_) for X_ in tensors])
        self._fit_svm()
        return self

    def _fitted_state(self):
        arrays = {"y": self.y_, "histograms": self.train_histograms_}
        for i, book in enumerate(self.codebooks_):
            arrays.update({f"means_{i}": book.means, f"covariances_{i}": book.covariances,
                           f"log_weights_{i}": book.log_weights})
        return {}, arrays

    def _restore(self, settings, arrays):
        self.y_, self.train_histograms_ = arrays["y"], arrays["histograms"]
        self.codebooks_ = [GaussianCodebook(arrays[f"means_{i}"], arrays[f"covariances_{i}"],
                                            arrays[f"log_weights_{i}"]) for i in range(self.n_features_in_)]
        self._fit_svm()

    def _histogram(self, tensor):
        """Stacked, per-variable normalised word histograms of one embedded sequence."""
        parts = []
        for xi, book in enumerate(self.codebooks_):
            words = book.assign(tensor[:, xi, :])
            parts.append(np.bincount(words, minlength=self.n_words) / len(words))
        return np.concatenate(parts)

    def _kernel(self, A, B):
        return np.exp(self.gamma_ * additive_chi2_kernel(A, B))

    def _fit_svm(self):
        """χ² kernel exp(−γ χ²) with γ = 1 / mean χ² distance of the training histograms."""
        H = self.train_histograms_
        chi2 = -additive_chi2_kernel(H, H)
        self.gamma_ = 1.0 / max(chi2[~np.eye(len(H), dtype=bool)].mean(), 1e-12)
        self.svm_ = SVC(kernel="precomputed", C=self.C, random_state=self.random_state)
        self.svm_.fit(self._kernel(H, H), self.y_)

    def transform(self, X):
        """Stacked BoDV histograms (Q × Ξ·n_words) of sequences."""
        return np.stack([self._histogram(self.embedder_.embed(Z)) for Z in self._predict_input(X)])

    def predict_proba(self, X):
        histograms = self.transform(X)
        scores = self.svm_.decision_function(self._kernel(histograms, self.train_histograms_))
        if scores.ndim == 1:
            scores = np.stack([-scores, scores], axis=1)
        return softmax(scores)

