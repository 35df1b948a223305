"""The classifier registry: ``train-actions --method`` lists it, and a classifier registered from
outside (a nearest-mean toy) trains, saves and loads with no change to the model-file code."""

import sys
from pathlib import Path

import numpy as np
import pytest

from addon.body.errors import InputError
from addon.body.model_io import save_model
from addon.recognition.base import SequenceClassifier, softmax
from addon.recognition.methods import METHODS, Method, make_classifier, register
from addon.recognition.models import KIND, load_recogniser, save_recogniser
from addon.recognition.pipeline import train
from headless_runner.cli import _parser

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_recognition_classifiers import oscillators


class NearestMean(SequenceClassifier):
    """Toy classifier: the nearest class mean of the sequences' frame averages."""

    def __init__(self, temperature=1.0):
        self.temperature = temperature

    @property
    def min_length(self):
        return 1

    def fit(self, X, y):
        sequences, encoded = self._fit_input(X, y)
        averages = np.stack([Z.mean(axis=0) for Z in sequences])
        self.means_ = np.stack([averages[encoded == c].mean(axis=0) for c in range(len(self.classes_))])
        return self

    def predict_proba(self, X):
        averages = np.stack([Z.mean(axis=0) for Z in self._predict_input(X)])
        return softmax(-np.linalg.norm(averages[:, None] - self.means_[None], axis=2) / self.temperature)

    def _fitted_state(self):
        return {}, {"means": self.means_}

    def _restore(self, settings, arrays):
        self.means_ = arrays["means"]


@pytest.fixture
def nearest_mean(monkeypatch):
    method = Method("nearest-mean", "Nearest Mean", "Toy: nearest class mean", NearestMean,
                    lambda **_: NearestMean(temperature=0.5))
    monkeypatch.setitem(METHODS, method.name, method)
    return method


def test_registered_classifier_trains_saves_and_loads(nearest_mean, tmp_path):
    X, y = oscillators(n_per_class=3, seed=0)
    classifier, settings = train(X, y, [f"c{i}" for i in range(5)], [1] * 5, method="nearest-mean")
    assert type(classifier) is NearestMean and classifier.temperature == 0.5
    loaded, features = load_recogniser(save_recogniser(tmp_path / "model.npz", classifier, settings))
    assert type(loaded) is NearestMean and loaded.temperature == 0.5 and features == settings
    np.testing.assert_array_equal(loaded.classes_, classifier.classes_)
    np.testing.assert_allclose(loaded.predict_proba(X[:4]), classifier.predict_proba(X[:4]))


def test_runner_method_choices_are_the_registry(nearest_mean):
    train_actions = _parser()._subparsers._group_actions[0].choices["train-actions"]
    (method,) = [action for action in train_actions._actions if action.dest == "method"]
    assert list(method.choices) == list(METHODS) and "nearest-mean" in method.choices


def test_unknown_and_unregistered_classifiers(tmp_path):
    with pytest.raises(InputError, match="unknown method 'nope'; choose from forest, tm-svm"):
        make_classifier("nope")
    with pytest.raises(ValueError, match="registered twice"):
        register(METHODS["dtw"])
    X, y = oscillators(n_per_class=3, seed=0)
    with pytest.raises(InputError, match="cannot save a NearestMean: not a registered classifier"):
        save_recogniser(tmp_path / "toy.npz", NearestMean().fit(X, y))
    path = save_model(tmp_path / "other.npz", KIND, {"classifier": "NearestMean"}, {})
    with pytest.raises(InputError, match="unknown classifier 'NearestMean'") as error:
        load_recogniser(path)
    assert error.value.where == "classifier"
