"""Trained recognisers as safe, versioned model files (:mod:`addon.body.model_io`, no pickles).

A file holds the classifier's parameters, its embedding (delays, dimension, channel scaling)
and the feature settings it was trained with (``features``: e.g. a :class:`FeatureSpec` dict,
the channel names and the frame rate).  Classifiers that end in an SVM store their training
similarities or histograms and refit the SVM on loading (deterministic, milliseconds), since an
SVC cannot be rebuilt from arrays through scikit-learn's public API.
"""

import numpy as np

from ..body.errors import InputError
from ..body.model_io import load_model, save_model
from .baselines import DTWNearestNeighbor
from .bodv import BagOfDelayVectorsClassifier, GaussianCodebook
from .embedding import Embedder
from .forest import PhaseSpaceForest
from .trajectory import PortraitSet, TrajectoryMatchingClassifier

KIND = "articula-action-recogniser"
_CLASSES = {cls.__name__: cls for cls in (PhaseSpaceForest, TrajectoryMatchingClassifier,
                                          BagOfDelayVectorsClassifier, DTWNearestNeighbor)}
_FOREST_ARRAYS = ("roots_", "t1_", "t2_", "idx1_", "idx2_", "mask_", "threshold_", "left_", "right_", "mode_",
                  "value_")


def _json_params(classifier):
    params = classifier.get_params()
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in params.items()}


def _ragged(arrays):
    return np.concatenate(arrays), np.array([len(a) for a in arrays])


def _split(flat, lengths):
    return np.split(flat, np.cumsum(lengths)[:-1])


def save_recogniser(path, classifier, features=None):
    """Write a fitted classifier and its ``features`` settings (JSON-ready dict) to ``path``."""
    name = type(classifier).__name__
    if name not in _CLASSES:
        raise InputError(f"cannot save a {name}", source=path)
    if not hasattr(classifier, "classes_"):
        raise InputError("the classifier is not trained", source=path)
    settings = {"classifier": name, "params": _json_params(classifier), "classes": classifier.classes_.tolist(),
                "n_features_in": int(classifier.n_features_in_), "features": features or {}}
    arrays = {}
    if hasattr(classifier, "embedder_"):
        settings["embedding"] = classifier.embedder_.to_dict()
    if isinstance(classifier, PhaseSpaceForest):
        settings["modes"] = list(classifier.modes_)
        arrays = {k: getattr(classifier, k) for k in _FOREST_ARRAYS}
    elif isinstance(classifier, TrajectoryMatchingClassifier):
        arrays = {"y": classifier.y_, "scales": classifier.scales_, "train_distances": classifier.train_distances_}
        templates = classifier.templates_
        if isinstance(templates, PortraitSet):
            arrays.update(points=templates.points, lengths=templates.lengths)
            settings["portraits"] = {"n_variables": templates.n_variables, "m": templates.m}
        else:
            arrays["series"], arrays["lengths"] = _ragged(templates)
    elif isinstance(classifier, BagOfDelayVectorsClassifier):
        arrays = {"y": classifier.y_, "histograms": classifier.train_histograms_}
        for i, book in enumerate(classifier.codebooks_):
            arrays.update({f"means_{i}": book.means, f"covariances_{i}": book.covariances,
                           f"log_weights_{i}": book.log_weights})
    else:
        series, lengths = _ragged(classifier.templates_)
        arrays = {"y": classifier.y_, "low": classifier.low_, "span": classifier.span_, "series": series,
                  "lengths": lengths}
    return save_model(path, KIND, settings, arrays)


def load_recogniser(path):
    """Read a recogniser file: returns ``(classifier, features settings)``."""
    settings, arrays = load_model(path, KIND)
    try:
        cls = _CLASSES[settings["classifier"]]
        params = settings["params"]
        if cls is PhaseSpaceForest:
            params = {**params, "modes": tuple(params["modes"]),
                      "groups": None if params["groups"] is None else tuple(params["groups"])}
        classifier = cls(**params)
        classifier.classes_ = np.array(settings["classes"])
        classifier.n_features_in_ = int(settings["n_features_in"])
        if "embedding" in settings:
            classifier.embedder_ = Embedder.from_dict(settings["embedding"])
        if cls is PhaseSpaceForest:
            classifier.modes_ = list(settings["modes"])
            for k in _FOREST_ARRAYS:
                setattr(classifier, k, arrays[k])
            classifier.depth_ = classifier.max_depth
        elif cls is TrajectoryMatchingClassifier:
            classifier.y_, classifier.scales_ = arrays["y"], arrays["scales"]
            if "portraits" in settings:
                shape = settings["portraits"]
                classifier.templates_ = PortraitSet.from_points(arrays["points"], arrays["lengths"],
                                                                shape["n_variables"], shape["m"])
            else:
                classifier.templates_ = _split(arrays["series"], arrays["lengths"])
            classifier._fit_fusion(arrays["train_distances"])
        elif cls is BagOfDelayVectorsClassifier:
            classifier.y_, classifier.train_histograms_ = arrays["y"], arrays["histograms"]
            classifier.codebooks_ = [GaussianCodebook(arrays[f"means_{i}"], arrays[f"covariances_{i}"],
                                                      arrays[f"log_weights_{i}"])
                                     for i in range(classifier.n_features_in_)]
            classifier._fit_svm()
        else:
            classifier.y_, classifier.low_, classifier.span_ = arrays["y"], arrays["low"], arrays["span"]
            classifier.templates_ = [np.ascontiguousarray(s) for s in _split(arrays["series"], arrays["lengths"])]
    except (KeyError, TypeError, ValueError) as error:
        raise InputError(f"the recogniser file is incomplete or damaged ({error})", source=path) from None
    return classifier, settings.get("features", {})
