"""Low-level clustering: Ward primitives in the learned metric (thesis §5.3.2–5.3.3).

Features are mapped by L (A = LᵀL) so that Euclidean distances are d_A; Ward's hierarchical
clustering [War63] cuts them into K primitives ("words"); every frame is then quantised to the
nearest primitive centre, so frames Ward did not see (a long sequence is subsampled) get a word too.
"""

import numpy as np
from sklearn.cluster import AgglomerativeClustering

from ..body.errors import InputError

MAX_WARD_FRAMES = 3000


def ward_labels(points, n_clusters):
    """Ward cluster index (N,) of each row."""
    return AgglomerativeClustering(n_clusters=n_clusters, linkage="ward").fit_predict(points)


def fit_primitives(points, n_primitives, max_frames=MAX_WARD_FRAMES):
    """Primitive centres (K×D) by Ward on at most ``max_frames`` evenly spaced rows."""
    points = np.asarray(points, dtype=float)
    if not 2 <= n_primitives <= len(points):
        raise InputError(f"cannot cut {len(points)} frames into {n_primitives} primitives", source="primitives")
    step = max(1, int(np.ceil(len(points) / max_frames)))
    sample = points[::step]
    labels = ward_labels(sample, min(n_primitives, len(sample)))
    return np.stack([sample[labels == k].mean(axis=0) for k in range(labels.max() + 1)])


def quantise(points, centres):
    """Index of the nearest primitive centre (N,) for every row."""
    points = np.asarray(points, dtype=float)
    d2 = (points ** 2).sum(1)[:, None] - 2 * points @ centres.T + (centres ** 2).sum(1)[None]
    return np.argmin(d2, axis=1)


def cluster_impurity(cluster_labels, class_labels):
    """Eq. 5.4: C = 1 − (1/K) Σ_k max_y(n_k^y) / n_k over the K non-empty clusters."""
    cluster_labels = np.asarray(cluster_labels)
    class_labels = np.asarray(class_labels)
    purities = []
    for k in np.unique(cluster_labels):
        members = class_labels[cluster_labels == k]
        purities.append(np.unique(members, return_counts=True)[1].max() / len(members))
    return 1.0 - float(np.mean(purities))
