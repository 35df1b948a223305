"""Trained recognisers as safe, versioned model files (:mod:`addon.body.model_io`, no pickles).

A file holds the classifier's class name, the state it saves of itself
(:meth:`~addon.recognition.base.SequenceClassifier.get_state`: parameters, classes, embedding
and what it learned) and the feature settings it was trained with (``features``: e.g. a
:class:`FeatureSpec` dict, the channel names and the frame rate).  Classifiers that end in an
SVM store their training similarities or histograms and refit the SVM on loading
(deterministic, milliseconds), since an SVC cannot be rebuilt from arrays through
scikit-learn's public API.
"""

from ..body.errors import InputError, quote
from ..body.model_io import load_model, save_model
from .methods import estimator_class

KIND = "articula-action-recogniser"


def save_recogniser(path, classifier, features=None):
    """Write a fitted classifier and its ``features`` settings (JSON-ready dict) to ``path``."""
    name = type(classifier).__name__
    if estimator_class(name) is not type(classifier):
        raise InputError(f"cannot save a {name}: not a registered classifier", source=path)
    if not hasattr(classifier, "classes_"):
        raise InputError("the classifier is not trained", source=path)
    state, arrays = classifier.get_state()
    return save_model(path, KIND, {"classifier": name, **state, "features": features or {}}, arrays)


def load_recogniser(path):
    """Read a recogniser file: returns ``(classifier, features settings)``."""
    settings, arrays = load_model(path, KIND)
    cls = estimator_class(settings.get("classifier"))
    if cls is None:
        raise InputError(f"unknown classifier {quote(settings.get('classifier'))}", source=path, where="classifier")
    try:
        classifier = cls.from_state(settings, arrays)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as error:
        raise InputError(f"the recogniser file is incomplete or damaged ({type(error).__name__}: "
                         f"{quote(error, 60)})", source=path) from None
    return classifier, settings.get("features", {})
