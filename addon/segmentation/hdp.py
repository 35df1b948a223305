"""High-level clustering: behaviours from an HDP over windows of primitives (thesis §5.3.3).

Sliding windows (7–15 frames, ½ overlap) are the groups G_j, their primitives the words; the
HDP (eq. 5.5) is sampled by tomotopy's Gibbs sampler in the Chinese-restaurant-franchise
representation (eq. 5.6–5.7) with concentrations γ (table → dish) and α0 (customer → table)
and a symmetric Dirichlet(0.5) base measure H over words.  Hyper-parameters stay fixed.
Each frame takes the behaviour that the windows covering it weigh most; the number of
behaviours is what the sampler keeps alive.  Several seeds run; the best likelihood wins.
"""

from dataclasses import dataclass

import numpy as np

from ..body.errors import InputError
from ..body.intervals import label_runs


@dataclass
class HDPResult:
    """Per-frame behaviour labels (T,), window starts, the chosen seed and its log-likelihood per word."""

    labels: np.ndarray
    window_starts: np.ndarray
    seed: int
    log_likelihood: float


def window_starts(frame_count, window, overlap=0.5):
    """Start frames of windows of ``window`` frames with the given overlap, the last one ending the sequence."""
    if window < 2:
        raise InputError(f"the window must be at least 2 frames (got {window})", source="segmentation",
                         where="window")
    if frame_count < window:
        raise InputError(f"the sequence has {frame_count} frames, shorter than one window of {window}",
                         source="segmentation", where="window")
    hop = max(1, int(round(window * (1.0 - overlap))))
    starts = list(range(0, frame_count - window + 1, hop))
    if starts[-1] + window < frame_count:
        starts.append(frame_count - window)
    return np.array(starts)


def _sample(words, starts, window, gamma, alpha, eta, seed, iterations):
    import tomotopy as tp

    model = tp.HDPModel(initial_k=2, alpha=alpha, gamma=gamma, eta=eta, seed=seed)
    model.optim_interval = 0
    for start in starts:
        model.add_doc([f"w{w}" for w in words[start:start + window]])
    model.train(iterations, workers=1)
    topics = np.stack([np.asarray(doc.get_topic_dist()) for doc in model.docs])
    return topics, float(model.ll_per_word)


def frame_labels_from_windows(window_topics, starts, window, frame_count, min_run=0):
    """Per-frame labels: argmax of the summed topic weights of the windows covering each frame,
    renumbered 0, 1, … in order of first appearance.

    Runs shorter than ``min_run`` frames (shortest first) join the neighbouring run whose
    behaviour the windows over them weigh more — a minimum behaviour duration, so that a
    transition between two actions does not become a behaviour of its own.
    """
    weight = np.zeros((frame_count, window_topics.shape[1]))
    for start, topics in zip(starts, window_topics):
        weight[start:start + window] += topics
    raw = weight.argmax(axis=1)
    while True:
        run_starts, run_ends = label_runs(raw)
        lengths = run_ends - run_starts
        if len(lengths) == 1 or lengths.min() >= min_run:
            break
        r = int(np.argmin(lengths))
        a, b = run_starts[r], run_ends[r]
        neighbours = [raw[a - 1]] if a > 0 else []
        neighbours += [raw[b]] if b < frame_count else []
        raw[a:b] = max(neighbours, key=lambda k: weight[a:b, k].sum())
    order = {value: index for index, value in enumerate(dict.fromkeys(raw.tolist()))}
    return np.array([order[v] for v in raw.tolist()])


def hdp_behaviours(words, window=15, overlap=0.5, gamma=0.7, alpha=1.0, eta=0.5, seeds=(0, 1, 2),
                   iterations=300, min_run=0):
    """Behaviour labels (T,) of a word sequence (T,) by the HDP over sliding windows;
    ``min_run`` is the minimum behaviour duration in frames."""
    words = np.asarray(words, dtype=int)
    if len(tuple(seeds)) == 0:
        raise InputError("give at least one HDP seed", source="segmentation", where="seeds")
    starts = window_starts(len(words), window, overlap)
    best = None
    for seed in seeds:
        topics, ll = _sample(words, starts, window, gamma, alpha, eta, int(seed), iterations)
        if best is None or ll > best[2]:
            best = (topics, int(seed), ll)
    labels = frame_labels_from_windows(best[0], starts, window, len(words), min_run)
    return HDPResult(labels, starts, best[1], best[2])
