"""Every reader of user files, by name, for the bad-input corpus, the fuzz tests and ``scripts/fuzz.py``.

:data:`READERS` maps a reader name to ``read(path, format=None)``; :data:`SEEDS` maps a fuzzed
parser to its reader, a valid file to mutate and the file name a mutation is written under.
"""

from pathlib import Path

FIXTURES = Path(__file__).resolve().parent / "fixtures"


def _asf(path, format=None):
    from addon.body.motion_io import read_asf

    return read_asf(path)


def _amc(path, format=None):
    from addon.body.motion_io import read_amc, read_asf

    return read_amc(path, read_asf(FIXTURES / "motion" / "arm.asf"))


def _bvh(path, format=None):
    from addon.body.motion_io import read_bvh

    return read_bvh(path)


def _calibration(path, format=None):
    from addon.body.calibration_io import read_calibration

    return read_calibration(path, format=format)


def _model(path, format=None):
    from addon.recognition.models import load_recogniser

    return load_recogniser(path)


def _motion_npz(path, format=None):
    from addon.recognition.pipeline import motion_features

    return motion_features(path)


def _labels(path, format=None):
    from addon.recognition.pipeline import read_frame_labels

    return read_frame_labels(path, 10)


def _mocap_labels(path, format=None):
    from addon.segmentation.datasets import read_label_file

    return read_label_file(path, 24, 10.0, 120.0)


def _batch(path, format=None):
    import argparse

    from headless_runner import batch
    from headless_runner.commands import add_commands

    subparsers = argparse.ArgumentParser().add_subparsers()
    add_commands(subparsers)
    return batch.load_batch(path, subparsers.choices)


def _pose(path, format=None):
    from addon.body.pose_files import read_pose_file

    return read_pose_file(path)


READERS = {"bvh": _bvh, "asf": _asf, "amc": _amc, "calibration": _calibration, "model": _model,
           "motion-npz": _motion_npz, "labels": _labels, "mocap-labels": _mocap_labels, "batch": _batch,
           "pose": _pose}


def _calibration_as(format):
    return lambda path, _=None: _calibration(path, format)


def _easymocap(path, format=None):
    """The mutated ``intri.yml`` beside a valid ``extri.yml``."""
    extri = path.parent / "extri.yml"
    if not extri.exists():
        extri.write_bytes((FIXTURES / "calibration" / "easymocap" / "extri.yml").read_bytes())
    return _calibration(path, "easymocap")


CALIBRATION = FIXTURES / "calibration"
SEEDS = {
    "bvh": (_bvh, FIXTURES / "motion" / "chain.bvh", "seed.bvh"),
    "asf": (_asf, FIXTURES / "motion" / "arm.asf", "seed.asf"),
    "amc": (_amc, FIXTURES / "motion" / "arm.amc", "seed.amc"),
    "opencv-yaml": (_calibration_as("opencv-yaml"), CALIBRATION / "rig.yml", "seed.yml"),
    "opencv-json": (_calibration_as("opencv-json"), CALIBRATION / "rig.json", "seed.json"),
    "easymocap": (_easymocap, CALIBRATION / "easymocap" / "intri.yml", "intri.yml"),
    "pose2sim": (_calibration_as("pose2sim"), CALIBRATION / "Calib.toml", "Calib.toml"),
    "anipose": (_calibration_as("anipose"), CALIBRATION / "calibration.toml", "calibration.toml"),
    "qualisys": (_calibration_as("qualisys"), CALIBRATION / "session.qca.txt", "seed.qca.txt"),
    "panoptic": (_calibration_as("panoptic"), CALIBRATION / "calibration_panoptic.json", "seed.json"),
    "model": (_model, FIXTURES / "recognition" / "forest.npz", "seed.npz"),
    "batch": (_batch, FIXTURES / "bad" / "seeds" / "batch.toml", "seed.toml"),
    "labels": (_labels, FIXTURES / "bad" / "seeds" / "labels.json", "seed.json"),
}


INSERTIONS = (b"nan", b"inf", b"-inf", b"1e999", b"-1", b"99999999999999999999", b"0", b"[" * 3000, b"{" * 3000,
              b"\x00", b"\xff\xfe", b"\r\n", b"    ", b"JOINT j { OFFSET 0 0 0 CHANNELS 0 " * 300)


def mutate(data, edits):
    """``data`` after ``edits``: ``(kind, position, value)`` with kind 0 a byte flip, 1 a truncation, 2 an
    insertion of ``INSERTIONS[value]`` and 3 a deletion of ``value`` bytes; positions wrap to the data."""
    data = bytearray(data)
    for kind, position, value in edits:
        at = position % (len(data) + 1)
        if kind == 0 and data:
            data[at % len(data)] ^= 1 << (value % 8)
        elif kind == 1:
            del data[at:]
        elif kind == 2:
            data[at:at] = INSERTIONS[value % len(INSERTIONS)]
        else:
            del data[at:at + value % 64]
    return bytes(data)


def read_mutation(parser, data, folder):
    """Run ``parser`` on ``data`` written in ``folder``; returns the exception if it is not an InputError."""
    import warnings

    from addon.body.errors import InputError

    read, _, name = SEEDS[parser]
    path = folder / name
    path.write_bytes(data)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            read(path)
    except InputError:
        return None
    except Exception as error:  # the fuzz finding itself
        return error
    return None
