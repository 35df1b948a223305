"""Property-based fuzzing of every parser: mutations of a valid file (byte flips, truncations, deletions,
insertions of NaN, infinities, huge numbers and deep nesting) raise nothing but InputError.

A few seconds per parser here; ``-m slow`` runs the longer variant, ``scripts/fuzz.py`` as long as asked.
"""

import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from input_parsers import SEEDS, mutate, read_mutation

EDITS = st.lists(st.tuples(st.integers(0, 3), st.integers(0, 1 << 16), st.integers(0, 255)), min_size=1, max_size=4)
QUICK = settings(max_examples=25, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
LONG = settings(max_examples=150, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])


def check(parser, edits):
    seed = SEEDS[parser][1].read_bytes()
    with tempfile.TemporaryDirectory() as folder:
        error = read_mutation(parser, mutate(seed, edits), Path(folder))
    assert error is None, f"{parser}: {type(error).__name__}: {error}"


@pytest.mark.parametrize("parser", SEEDS)
@QUICK
@given(edits=EDITS)
def test_mutated_files_raise_only_input_errors(parser, edits):
    check(parser, edits)


@pytest.mark.slow
@pytest.mark.parametrize("parser", SEEDS)
@LONG
@given(edits=EDITS)
def test_mutated_files_raise_only_input_errors_long(parser, edits):
    check(parser, edits)


FOUND = sorted((Path(__file__).parent / "fixtures" / "bad" / "found").glob("*"))


@pytest.mark.parametrize("path", FOUND, ids=[path.name for path in FOUND])
def test_inputs_found_by_scripts_fuzz_raise_only_input_errors(path, tmp_path):
    parser = path.name.rsplit("-", 1)[0]
    assert read_mutation(parser, path.read_bytes(), tmp_path) is None
