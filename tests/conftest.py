"""Shared helpers, fixtures and markers of the test suite.

Markers (``pytest -m …``; listed by ``pytest --markers``):

- ``slow``: takes more than about two seconds here (a headless-runner subprocess, a tracked take,
  Blender renders). ``pytest -m "not slow"`` is the quick check (under a minute); the full suite
  stays the README's test command and CI's.
- ``bpy``: needs the bpy wheel, in this process or in a Blender subprocess. Set on the modules
  that use Blender and on every test that uses the ``runner`` fixture.
- ``shared_data(*paths)``: reads ``../shared/data/<path>`` for each path given; the test is
  skipped, with the missing path as the reason, where they are absent (a fresh clone).
"""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "tests" / "fixtures"
SHARED_DATA = ROOT.parent / "shared" / "data"


def run_runner(*args, script=False, timeout=120, check=False):
    """The headless runner in a subprocess: ``python -m headless_runner ARGS`` or, with ``script``,
    the Blender entry script ``headless_runner/run.py -- ARGS``. ``check`` asserts exit status 0."""
    entry = [str(ROOT / "headless_runner" / "run.py"), "--"] if script else ["-m", "headless_runner"]
    done = subprocess.run([sys.executable, *entry, *map(str, args)], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)
    if check:
        assert done.returncode == 0, done.stderr
    return done


@pytest.fixture(scope="session")
def runner():
    """:func:`run_runner`, for tests and module fixtures that start the headless runner."""
    return run_runner


@pytest.fixture(scope="session")
def shared_data():
    """``../shared/data`` (tests that read it carry the ``shared_data`` marker)."""
    return SHARED_DATA


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: takes more than about two seconds; deselect with -m 'not slow'")
    config.addinivalue_line("markers", "bpy: needs the bpy wheel (Blender in this process or a subprocess)")
    config.addinivalue_line("markers", "shared_data(*paths): reads ../shared/data/<path>; skipped where absent")


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "runner" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.bpy)


def pytest_runtest_setup(item):
    for marker in item.iter_markers("shared_data"):
        missing = [path for path in marker.args if not (SHARED_DATA / path).exists()]
        if missing:
            pytest.skip(f"../shared/data/{missing[0]} is absent")
