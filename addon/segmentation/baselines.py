"""Naive baselines printed beside every result table (issue 7).

Equal chunks: the sequence cut into n equal spans, each its own label — blind to the data,
yet M1/M2 reward it.  Change points: ruptures' kernel change-point detection (RBF kernel,
penalised) on standardised features, then segments merged by average-linkage clustering of
their mean features under a distance threshold (the median distance between segment means).
"""

import numpy as np
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial.distance import pdist

from ..body.errors import InputError


def equal_chunks(frame_count, n_chunks=10):
    """Labels (T,) 0 … n−1 of n equal time chunks."""
    if frame_count < n_chunks or n_chunks < 1:
        raise InputError(f"cannot cut {frame_count} frames into {n_chunks} chunks", source="baselines")
    return np.minimum(np.arange(frame_count) * n_chunks // frame_count, n_chunks - 1)


def change_point_clusters(features, penalty=10.0, min_size=15, threshold_quantile=0.5):
    """Labels (T,) from ruptures change points whose segments are clustered by a distance threshold."""
    import ruptures as rpt

    x = np.asarray(features, dtype=float)
    if len(x) < 2 * min_size:
        raise InputError(f"{len(x)} frames are too few for segments of {min_size}", source="baselines")
    scale = x.std(axis=0)
    z = (x - x.mean(axis=0)) / np.where(scale > 0, scale, 1.0)
    ends = rpt.KernelCPD(kernel="rbf", min_size=min_size).fit(z).predict(pen=penalty)
    starts = [0] + ends[:-1]
    segment_of_frame = np.repeat(np.arange(len(ends)), np.diff([0] + ends))
    if len(ends) == 1:
        return np.zeros(len(x), dtype=int)
    means = np.stack([z[a:b].mean(axis=0) for a, b in zip(starts, ends)])
    distances = pdist(means)
    clusters = fcluster(linkage(distances, method="average"), t=np.quantile(distances, threshold_quantile),
                        criterion="distance")
    return clusters[segment_of_frame] - 1
