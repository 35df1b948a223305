"""Fuzz every parser for MINUTES each: random mutations of a valid file, as in tests/test_fuzz_parsers.py.

    .venv/bin/python scripts/fuzz.py MINUTES [PARSER ...]

An input that raises anything but InputError, takes over --hang seconds or lifts the peak memory over
--memory MiB is written to
tests/fixtures/bad/found/<parser>-<hash><suffix> (run by tests/test_fuzz_parsers.py from then on).
Prints, per parser, the inputs tried, the failures, hangs and memory hogs, and at the end the peak memory.
"""

import argparse
import hashlib
import random
import resource
import signal
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from input_parsers import FIXTURES, SEEDS, mutate, read_mutation  # noqa: E402

FOUND = FIXTURES / "bad" / "found"


class Hang(BaseException):
    """An input took longer than the --hang limit."""


def _alarm(signum, frame):
    raise Hang()


def save(parser, data):
    suffix = "".join(Path(SEEDS[parser][2]).suffixes)
    FOUND.mkdir(parents=True, exist_ok=True)
    path = FOUND / f"{parser}-{hashlib.sha1(data).hexdigest()[:12]}{suffix}"
    path.write_bytes(data)
    return path


def peak_mib():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def fuzz(parser, seconds, hang, memory, rng, folder):
    seed = SEEDS[parser][1].read_bytes()
    tried = failed = hangs = hogs = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        edits = [(rng.randrange(4), rng.randrange(1 << 16), rng.randrange(256)) for _ in range(rng.randint(1, 4))]
        data = mutate(seed, edits)
        tried += 1
        signal.setitimer(signal.ITIMER_REAL, hang)
        try:
            error = read_mutation(parser, data, folder)
        except Hang:
            hangs += 1
            print(f"  hang: {save(parser, data)}")
            continue
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
        if error is not None:
            failed += 1
            print(f"  {type(error).__name__}: {str(error)[:100]} -> {save(parser, data)}")
        if peak_mib() > memory:
            hogs += 1
            print(f"  peak memory {peak_mib():.0f} MiB: {save(parser, data)}")
            memory = peak_mib()
    return tried, failed, hangs, hogs, memory


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("minutes", type=float, help="fuzzing time per parser")
    parser.add_argument("parsers", nargs="*", choices=[[], *SEEDS], default=[], metavar="PARSER",
                        help=f"the parsers to fuzz (default all: {', '.join(SEEDS)})")
    parser.add_argument("--hang", type=float, default=10.0, help="seconds after which an input counts as a hang")
    parser.add_argument("--memory", type=float, default=1024, help="MiB of peak memory that count as a failure")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    signal.signal(signal.SIGALRM, _alarm)
    rng = random.Random(args.seed)
    total_failed, memory = 0, args.memory  # the peak is the process's: each rise is blamed once
    for name in args.parsers or SEEDS:
        with tempfile.TemporaryDirectory() as folder:
            tried, failed, hangs, hogs, memory = fuzz(name, args.minutes * 60, args.hang, memory, rng, Path(folder))
        total_failed += failed + hangs + hogs
        print(f"{name}: {tried} inputs, {failed} non-InputError exceptions, {hangs} hangs, {hogs} over "
              f"{args.memory:g} MiB", flush=True)
    print(f"peak memory {peak_mib():.0f} MiB")
    return 1 if total_failed else 0


if __name__ == "__main__":
    sys.exit(main())
