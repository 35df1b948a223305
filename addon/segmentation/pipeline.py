"""Temporal clustering of motion into behaviours (thesis §5.3, Fig. 5.2).

features (eq. 5.1) → metric A learned by ITML on other labelled mocap (eq. 5.2–5.4) →
Ward primitives in that metric → HDP over sliding windows of primitives (eq. 5.5–5.7) →
per-frame behaviours → intervals for the timeline.
"""

from dataclasses import asdict, dataclass, field

import numpy as np

from ..body.errors import InputError, Stopped
from ..body.intervals import intervals_from_labels
from ..body.model_io import load_model, save_model
from .features import FEATURE_FPS, check_not_constant
from .hdp import hdp_behaviours
from .itml import alignment_phases, learn_itml, metric_transform, triplet_constraints
from .motion import FeatureSpace, motion_features
from .primitives import cluster_impurity, fit_primitives, quantise, ward_labels

METRIC_KIND = "segmentation-metric"


@dataclass
class SegmentationSettings:
    """Parameters of the low- and high-level clustering (thesis §5.4.3 defaults: 21 words,
    15-frame windows with ½ overlap, (γ, α0) ∈ {(0.7, 1), (1, 2)}).  ``min_behaviour_s`` is the
    shortest behaviour kept (seconds; shorter runs join a neighbour) — not in the thesis; 2 s,
    a fixed default that no benchmark tunes.  ``window`` is in frames at ``feature_fps``; ``features`` is the :class:`FeatureSpace` kind."""

    n_primitives: int = 21
    window: int = 15
    overlap: float = 0.5
    concentrations: tuple = ((0.7, 1.0), (1.0, 2.0))
    eta: float = 0.5
    seeds: tuple = (0, 1, 2)
    iterations: int = 300
    feature_fps: float = FEATURE_FPS
    min_behaviour_s: float = 2.0
    features: str = "pose"

    def __post_init__(self):
        rate = f"{self.feature_fps:g}-Hz feature frames"
        problems = [f"primitives must be at least 2 (got {self.n_primitives})" if self.n_primitives < 2 else "",
                    f"the window must be at least 2 {rate} (got {self.window})" if self.window < 2 else "",
                    "give at least one HDP seed" if len(tuple(self.seeds)) == 0 else "",
                    "give at least one (γ, α0) pair" if len(tuple(self.concentrations)) == 0 else "",
                    f"the overlap must be in [0, 1) (got {self.overlap})" if not 0 <= self.overlap < 1 else "",
                    f"the shortest behaviour must be ≥ 0 s (got {self.min_behaviour_s})"
                    if self.min_behaviour_s < 0 else ""]
        problems = [p for p in problems if p]
        if problems:
            raise InputError("; ".join(problems), source="segmentation settings")
        self.seeds = tuple(int(s) for s in self.seeds)

    @property
    def space(self):
        """The feature kind and rate these settings ask for (the joints and body model follow the motion)."""
        return FeatureSpace(self.features, self.feature_fps)


@dataclass
class LabelledSequence:
    """Training features (T×D) with one action label per row and the sequence's name."""

    features: np.ndarray
    labels: np.ndarray
    name: str = ""
    space: FeatureSpace | None = None


@dataclass
class LearnedMetric:
    """A (D×D), the chosen λ, the cross-validated impurity (eq. 5.4) of every λ tried, and the
    feature space it was learned in (None: unknown, so it is refused by :func:`segment_motion`)."""

    matrix: np.ndarray
    slack: float
    mirror: bool
    alignment: bool
    validation: dict = field(default_factory=dict)
    space: FeatureSpace | None = None

    @property
    def transform(self):
        return metric_transform(self.matrix)

    def save(self, path):
        """Write the metric in the safe versioned model format."""
        settings = {"slack": self.slack, "mirror": self.mirror, "alignment": self.alignment,
                    "validation": {str(k): v for k, v in self.validation.items()},
                    "feature_space": self.space.to_dict() if self.space else None}
        return save_model(path, METRIC_KIND, settings, {"matrix": self.matrix})

    @classmethod
    def load(cls, path):
        settings, arrays = load_model(path, METRIC_KIND)
        if "matrix" not in arrays or arrays["matrix"].ndim != 2 or \
                arrays["matrix"].shape[0] != arrays["matrix"].shape[1]:
            raise InputError("the metric file has no square 'matrix'", source=path, where="matrix")
        space = settings.get("feature_space")
        return cls(arrays["matrix"].astype(float), float(settings.get("slack", 1.0)),
                   bool(settings.get("mirror", False)), bool(settings.get("alignment", False)),
                   {float(k): v for k, v in settings.get("validation", {}).items()},
                   FeatureSpace.from_dict(space, source=path) if space else None)

    def require_space(self, space, source="metric"):
        """An InputError unless the metric was learned in ``space`` (eq. 5.2 compares one space's vectors)."""
        if self.space is None:
            raise InputError("the metric records no feature space (learned before spaces were recorded); "
                             "learn it again with learn-segmentation-metric", source=source, where="feature space")
        self.space.require(space, source=source)


def _stack(sequences, alignment):
    x = np.vstack([s.features for s in sequences])
    labels = np.concatenate([np.asarray(s.labels) for s in sequences])
    ids = np.concatenate([np.full(len(s.labels), i) for i, s in enumerate(sequences)])
    phase = alignment_phases(x, labels, ids) if alignment else None
    return x, labels, phase


def _learn(sequences, slack, alignment, n_triplets, rng, sweeps):
    x, labels, phase = _stack(sequences, alignment)
    constraints = triplet_constraints(x, labels, n_triplets, rng, phase=phase)
    return learn_itml(x, constraints, slack=slack, max_sweeps=sweeps)


def learn_metric(sequences, mirrored=(), alignment=False, slacks=(1.0, 10.0, 100.0), n_primitives=21,
                 n_triplets=3000, sweeps=20, random_state=0):
    """ITML metric from labelled sequences, λ by cross-validated cluster impurity (eq. 5.4).

    ``mirrored`` are the left/right mirrored twins of ``sequences`` (symmetry unbiasing,
    same labels); ``alignment`` adds the DTW temporal-alignment constraints.  Folds leave
    one sequence (and its twin) out; the held-out sequence is cut into ``n_primitives`` Ward
    clusters in the learned metric and scored by eq. 5.4.  With a single sequence or a single
    λ there is nothing to cross-validate and the first λ is used.
    """
    sequences = list(sequences)
    mirrored = list(mirrored)
    if not sequences or any(s.labels is None or len(s.labels) != len(s.features) for s in sequences):
        raise InputError("metric learning needs labelled sequences (one action label per frame)",
                         source="metric learning", where="labels")
    if mirrored and len(mirrored) != len(sequences):
        raise InputError("give one mirrored twin per training sequence", source="metric learning")
    spaces = {s.space for s in sequences + mirrored}
    if len(spaces) > 1:
        raise InputError("the training sequences come from different feature spaces: "
                         + "; ".join(sorted(str(s.describe() if s else "unknown") for s in spaces)),
                         source="metric learning", where="feature space")
    validation = {}
    if len(slacks) > 1 and len(sequences) > 1:
        for slack in slacks:
            costs = []
            for held in range(len(sequences)):
                rest = [s for i, s in enumerate(sequences) if i != held]
                rest += [s for i, s in enumerate(mirrored) if i != held]
                rng = np.random.default_rng(random_state)
                L = metric_transform(_learn(rest, slack, alignment, n_triplets, rng, sweeps))
                test = sequences[held]
                k = min(n_primitives, len(test.features))
                costs.append(cluster_impurity(ward_labels(test.features @ L.T, k), test.labels))
            validation[float(slack)] = float(np.mean(costs))
        best = min(validation, key=validation.get)
    else:
        best = float(slacks[0])
    A = _learn(sequences + mirrored, best, alignment, n_triplets, np.random.default_rng(random_state), sweeps)
    return LearnedMetric(A, best, bool(mirrored), alignment, validation, spaces.pop())


@dataclass
class Segmentation:
    """Behaviour labels per feature frame, the words, and the HDP's choice per concentration pair."""

    labels: np.ndarray
    words: np.ndarray
    n_behaviours: int
    runs: list


def segment_features(features, metric=None, settings=None, should_stop=None):
    """Behaviours (per feature row) of a T×D feature sequence; ``metric`` None means Euclidean.

    Each (γ, α0) pair of ``settings.concentrations`` is sampled with every seed; the run with
    the best log-likelihood per word over all of them gives the labels.  ``should_stop()`` True
    before a pair raises :class:`~addon.body.errors.Stopped`.
    """
    settings = settings or SegmentationSettings()
    x = np.asarray(features, dtype=float)
    if x.ndim != 2:
        raise InputError(f"features must be T×D (got shape {x.shape})", source="segmentation")
    if len(x) < settings.window:
        raise InputError(f"the sequence has {len(x)} frames, shorter than one window of {settings.window}",
                         source="segmentation", where="window")
    check_not_constant(x, source="segmentation")
    if metric is not None:
        if metric.matrix.shape[0] != x.shape[1]:
            raise InputError(f"the metric is for {metric.matrix.shape[0]}-D features, these are {x.shape[1]}-D",
                             source="segmentation", where="metric")
        x = x @ metric.transform.T
    words = quantise(x, fit_primitives(x, min(settings.n_primitives, len(np.unique(x, axis=0)))))
    runs = []
    for gamma, alpha in settings.concentrations:
        if should_stop is not None and should_stop():
            raise Stopped("segmentation")
        result = hdp_behaviours(words, settings.window, settings.overlap, gamma, alpha, settings.eta,
                                settings.seeds, settings.iterations,
                                int(round(settings.min_behaviour_s * settings.feature_fps)))
        runs.append({"gamma": gamma, "alpha": alpha, "seed": result.seed, "log_likelihood": result.log_likelihood,
                     "labels": result.labels})
    best = max(runs, key=lambda r: r["log_likelihood"])
    return Segmentation(best["labels"], words, int(best["labels"].max() + 1),
                        [{k: v for k, v in r.items() if k != "labels"} for r in runs])


def segment_motion(source, metric=None, settings=None, label_prefix="B", source_name=None, should_stop=None,
                   **source_options):
    """Behaviours of any motion source (see :func:`motion_features`) as per-source-frame labels and intervals
    (``should_stop``: see :func:`segment_features`).

    The features come from the one feature path; a ``metric`` learned in another space is refused.
    Returns ``(per_frame_labels, intervals, segmentation)``.
    """
    settings = settings or SegmentationSettings()
    motion = motion_features(source, settings.space, **source_options)
    name = source_name or motion.name or "motion"
    if metric is not None:
        metric.require_space(motion.space, source=name)
    if len(motion.features) < settings.window:
        window_s = settings.window / settings.feature_fps
        raise InputError(f"the motion has {motion.frame_count} frames at {motion.fps:g} fps "
                         f"({motion.frame_count / motion.fps:.2f} s), shorter than one HDP window of "
                         f"{settings.window} frames at {settings.feature_fps:g} Hz ({window_s:.2f} s, "
                         f"{int(np.ceil(window_s * motion.fps))} frames of the motion)", source=name, where="window")
    result = segment_features(motion.features, metric, settings, should_stop)
    per_frame = motion.to_source_frames(result.labels)
    names = [f"{label_prefix}{i + 1}" for i in range(result.n_behaviours)]
    return per_frame, intervals_from_labels(per_frame, names=names), result


def settings_dict(settings):
    """JSON-ready settings."""
    return {k: (list(map(list, v)) if k == "concentrations" else list(v) if isinstance(v, tuple) else v)
            for k, v in asdict(settings).items()}
