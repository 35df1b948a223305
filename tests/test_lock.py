"""The environment under test is requirements.lock, and the lock satisfies pyproject.toml's ranges."""

import importlib.metadata
import re
import tomllib

from packaging.requirements import Requirement

from conftest import ROOT

PIN = re.compile(r"^([A-Za-z0-9._-]+)==([^ \\;]+)")


def _locked():
    pins = {}
    for line in (ROOT / "requirements.lock").read_text(encoding="utf-8").splitlines():
        match = PIN.match(line)
        if match:
            pins[match[1].lower()] = match[2]
    return pins


def test_every_locked_package_is_installed_at_its_locked_version():
    locked = _locked()
    assert {"bpy", "numpy", "scipy", "scikit-learn", "pytest"} <= set(locked)
    wrong = {name: (version, importlib.metadata.version(name)) for name, version in locked.items()
             if importlib.metadata.version(name) != version}
    assert not wrong  # {name: (locked, installed)}: run scripts/setup.sh --fresh


def test_the_lock_satisfies_the_ranges_of_pyproject():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    locked = _locked()
    for text in [*project["dependencies"], *project["optional-dependencies"]["test"]]:
        requirement = Requirement(text)
        name = requirement.name.lower()
        assert name in locked, f"{name} is not in requirements.lock: run scripts/refresh_lock.sh --keep"
        assert requirement.specifier.contains(locked[name]), f"{name}=={locked[name]} is outside {requirement}"
