"""What every action classifier shares: scikit-learn conventions over lists of T_i×Ξ sequences.

``fit(X, y)`` takes a list of sequences (one action instance each) and their labels;
``predict_proba(X)`` returns Q×C class probabilities in ``classes_`` order; ``predict`` the
most probable class.  Bad input raises :class:`InputError` with the fix in its message; a class
with a single training example is accepted with a warning (it cannot be cross-checked).

A fitted classifier saves and restores itself as plain data for a model file
(:mod:`addon.recognition.models`): :meth:`SequenceClassifier.get_state` returns JSON-ready
settings and named arrays, :meth:`SequenceClassifier.from_state` rebuilds the classifier from
them.  Each subclass adds what it learned through ``_fitted_state`` and ``_restore``.
"""

import warnings

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin

from ..body.errors import InputError
from .embedding import Embedder
from .features import validate_sequences


class SequenceClassifier(ClassifierMixin, BaseEstimator):
    """Base of the phase-space classifiers: input checks, labels and the common embedding."""

    def _fit_input(self, X, y):
        sequences = validate_sequences(X, source=f"{type(self).__name__}.fit")
        y = np.asarray(y)
        if y.ndim != 1 or len(y) != len(sequences):
            raise InputError(f"got {len(sequences)} sequences but {y.size} labels", source=type(self).__name__)
        self.classes_, encoded = np.unique(y, return_inverse=True)
        if len(self.classes_) < 2:
            raise InputError(f"training needs at least 2 action classes (got {self.classes_.tolist()})",
                             source=type(self).__name__)
        counts = np.bincount(encoded)
        single = self.classes_[counts == 1]
        if len(single):
            warnings.warn(f"classes with a single training example: {single.tolist()}; their results are "
                          f"unreliable — add examples", UserWarning, stacklevel=3)
        self.n_features_in_ = sequences[0].shape[1]
        return sequences, encoded

    def _fit_embedder(self, sequences, names=None, sources=None):
        """The common embedding of the training sequences; ``sources`` names each one in messages
        (its file and frames; default "training sequence i")."""
        self.embedder_ = Embedder(self.m, self.max_delay, self.max_dim, self.adaptive_delays).fit(sequences, names)
        sources = training_sources(sources, len(sequences))
        for Z, source in zip(sequences, sources):
            self._check_length(Z, source)
        return self.embedder_

    @property
    def min_length(self):
        """Frames a sequence needs to be classified."""
        return self.embedder_.min_length

    def _check_length(self, Z, source):
        if len(Z) < self.min_length:
            raise InputError(f"the sequence has {len(Z)} frames; {type(self).__name__} needs at least "
                             f"{self.min_length} ({self.embedder_.describe()})", source=source)

    def _predict_input(self, X):
        if not hasattr(self, "classes_"):
            raise InputError(f"this {type(self).__name__} is not trained yet; call fit first",
                             source=type(self).__name__)
        sequences = validate_sequences(X, source=f"{type(self).__name__}.predict")
        if sequences[0].shape[1] != self.n_features_in_:
            raise InputError(f"the model was trained on {self.n_features_in_} channels, got "
                             f"{sequences[0].shape[1]}", source=type(self).__name__)
        for i, Z in enumerate(sequences):
            self._check_length(Z, f"sequence {i}")
        return sequences

    def predict(self, X):
        proba = self.predict_proba(X)
        return self.classes_[np.argmax(proba, axis=1)]

    def get_state(self):
        """``(settings, arrays)`` of the fitted classifier: a JSON-ready dict and named ndarrays."""
        params = {k: list(v) if isinstance(v, tuple) else v for k, v in self.get_params().items()}
        settings = {"params": params, "classes": self.classes_.tolist(), "n_features_in": int(self.n_features_in_)}
        if hasattr(self, "embedder_"):
            settings["embedding"] = self.embedder_.to_dict()
        own, arrays = self._fitted_state()
        return {**settings, **own}, arrays

    @classmethod
    def from_state(cls, settings, arrays):
        """The fitted classifier of :meth:`get_state`'s ``settings`` and ``arrays``."""
        classifier = cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in settings["params"].items()})
        classifier.classes_ = np.array(settings["classes"])
        classifier.n_features_in_ = int(settings["n_features_in"])
        if "embedding" in settings:
            classifier.embedder_ = Embedder.from_dict(settings["embedding"])
        classifier._restore(settings, arrays)
        return classifier

    def _fitted_state(self):
        """``(settings, arrays)`` of what the subclass learned, beside the parameters and classes."""
        raise NotImplementedError

    def _restore(self, settings, arrays):
        """Set what the subclass learned from :meth:`_fitted_state`'s output."""
        raise NotImplementedError


def training_sources(sources, n):
    """The names of n training sequences in messages: ``sources`` checked, or "training sequence i"."""
    if sources is None:
        return [f"training sequence {i}" for i in range(n)]
    sources = [str(s) for s in sources]
    if len(sources) != n:
        raise InputError(f"{len(sources)} source names for {n} sequences", source="training data")
    return sources


def ragged(arrays):
    """One flat array and the lengths of ``arrays`` (for a model file)."""
    return np.concatenate(arrays), np.array([len(a) for a in arrays])


def unragged(flat, lengths):
    """The arrays of :func:`ragged`."""
    return np.split(flat, np.cumsum(lengths)[:-1])


def softmax(scores, axis=-1):
    scores = scores - scores.max(axis=axis, keepdims=True)
    e = np.exp(scores)
    return e / e.sum(axis=axis, keepdims=True)
