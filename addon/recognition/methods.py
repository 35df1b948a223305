"""The action classifiers by name: one registry for ``train-actions --method``, the UI's list and model files.

A :class:`Method` names a :class:`~addon.recognition.base.SequenceClassifier` subclass, a label
and a description for the UI, and ``make(**options)``, which builds the classifier from the
runner's common options (see :func:`make_classifier`; it ignores the options it does not use).
Adding a classifier is its module (the estimator, saving itself through ``_fitted_state`` and
``_restore``) and one :func:`register` call here.
"""

from collections.abc import Callable
from dataclasses import dataclass

from ..body.errors import InputError
from .baselines import DTWNearestNeighbor
from .bodv import BagOfDelayVectorsClassifier
from .forest import PhaseSpaceForest
from .trajectory import TrajectoryMatchingClassifier


@dataclass(frozen=True)
class Method:
    """One ``--method``: its name, UI label and description, estimator class and factory."""

    name: str
    label: str
    description: str
    estimator: type
    make: Callable


METHODS = {}


def register(method):
    """Add ``method`` to :data:`METHODS` (its name must be new)."""
    if method.name in METHODS:
        raise ValueError(f"method {method.name!r} is registered twice")
    METHODS[method.name] = method
    return method


def make_classifier(method, m=None, max_delay=10, trees=10, depth=10, patch_length=15, words=16, delta=10,
                    seed=0, groups=None):
    """A classifier by name (see :data:`METHODS`) with the runner's common options."""
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; choose from {', '.join(METHODS)}", source="recognition")
    return METHODS[method].make(m=m, max_delay=max_delay, trees=trees, depth=depth, patch_length=patch_length,
                                words=words, delta=delta, seed=seed, groups=groups)


def estimator_class(name):
    """The registered classifier class called ``name`` (as model files store it), or None."""
    return next((method.estimator for method in METHODS.values() if method.estimator.__name__ == name), None)


register(Method("forest", "Phase-Space Forest", "Random forest on phase-space patches (§4.5)", PhaseSpaceForest,
                lambda trees, depth, patch_length, m, max_delay, groups, seed, **_: PhaseSpaceForest(
                    n_trees=trees, max_depth=depth, patch_length=patch_length, m=m, max_delay=max_delay,
                    groups=groups, random_state=seed)))
register(Method("tm-svm", "Trajectory Matching (SVM)", "Phase-portrait distances → RBF-SVM (eq. 4.9)",
                TrajectoryMatchingClassifier, lambda m, delta, max_delay, seed, **_: TrajectoryMatchingClassifier(
                    "svm", m=m, delta=delta, max_delay=max_delay, random_state=seed)))
register(Method("tm-weighted", "Trajectory Matching (Weighted)", "Per-variable weighted fusion (eq. 4.11)",
                TrajectoryMatchingClassifier, lambda m, delta, max_delay, seed, **_: TrajectoryMatchingClassifier(
                    "weighted", m=m, delta=delta, max_delay=max_delay, random_state=seed)))
register(Method("bodv-kmeans", "BoDV (k-means)", "Bag of delay vectors, k-means words (§4.4.5)",
                BagOfDelayVectorsClassifier, lambda words, m, max_delay, seed, **_: BagOfDelayVectorsClassifier(
                    n_words=words, clustering="kmeans", m=m, max_delay=max_delay, random_state=seed)))
register(Method("bodv-ward", "BoDV (Ward)", "Bag of delay vectors, Ward clusters with Gaussians",
                BagOfDelayVectorsClassifier, lambda words, m, max_delay, seed, **_: BagOfDelayVectorsClassifier(
                    n_words=words, clustering="ward", m=m, max_delay=max_delay, random_state=seed)))
register(Method("dtw", "DTW-1NN", "Baseline: nearest neighbour under windowed DTW", DTWNearestNeighbor,
                lambda **_: DTWNearestNeighbor()))
