"""The bad-input corpus (tests/fixtures/bad/cases.toml) through every reader and the CLI, and outputs that
cannot be written: each gives its documented message, exit 2 and one line, and leaves nothing behind."""

import errno
import os
import re
import tomllib
import warnings

import numpy as np
import pytest
from input_parsers import READERS

from addon.body.errors import InputError

from conftest import FIXTURES

BAD = FIXTURES / "bad"
CASES = tomllib.loads((BAD / "cases.toml").read_text(encoding="utf-8"))["case"]
MOTION = FIXTURES / "motion"


def test_the_corpus_covers_every_reader_with_over_100_files():
    assert len(CASES) >= 100
    assert {case["reader"] for case in CASES} == set(READERS)
    assert all((BAD / case["file"]).is_file() for case in CASES)


@pytest.mark.parametrize("case", CASES, ids=[case["file"] for case in CASES])
def test_each_bad_file_gives_its_message(case):
    path = BAD / case["file"]
    read = READERS[case["reader"]]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if "message" in case:
            with pytest.raises(InputError) as error:
                read(path, case.get("format"))
            message = str(error.value)
            assert re.search(case["message"], message), message
            assert message.startswith(str(path.parent)) and "\n" not in message
            assert len(message) - len(str(path)) < 300  # one line, whatever the checkout's path
        else:
            read(path, case.get("format"))
    if "warning" in case:
        texts = [str(warning.message) for warning in caught]
        assert any(re.search(case["warning"], text) for text in texts), texts


def _cli_arguments(case, out):
    path = BAD / case["file"]
    blend = ["--no-mesh", "--out", out / "x.blend"]
    return {
        "bvh": ["import-motion", path, *blend],
        "asf": ["import-motion", MOTION / "arm.amc", "--asf", path, *blend],
        "amc": ["import-motion", path, "--asf", MOTION / "arm.asf", *blend],
        "calibration": ["cameras", path, *(["--format", case["format"]] if "format" in case else []),
                        "--out", out / "x.blend"],
        "model": ["recognize", path, MOTION / "chain.bvh", "--out", out / "x.json"],
        "motion-npz": ["recognize", FIXTURES / "recognition" / "dtw.npz", path, "--out", out / "x.json"],
        "batch": ["batch", path, "--dry-run"],
    }[case["reader"]]


def run_cli(arguments, capsys):
    from headless_runner.cli import main

    capsys.readouterr()
    code = main([str(argument) for argument in arguments])
    return code, capsys.readouterr().err.strip()


CLI_CASES = [case for case in CASES if case.get("cli")]


@pytest.mark.bpy
@pytest.mark.parametrize("case", CLI_CASES, ids=[case["file"] for case in CLI_CASES])
def test_each_bad_file_exits_2_with_one_line_through_the_cli(case, tmp_path, capsys):
    pytest.importorskip("bpy")
    out = tmp_path / "out"
    code, err = run_cli(_cli_arguments(case, out), capsys)
    assert code == 2, err
    assert "\n" not in err and err.startswith("articula ")
    assert re.search(case.get("cli_message", case.get("message", "")), err), err
    assert not out.exists()


# ---------------------------------------------------------------- outputs that cannot be written

BVH = MOTION / "chain.bvh"
CALIBRATION = FIXTURES / "calibration" / "rig.yml"


@pytest.mark.parametrize("make_target, needle", [
    (lambda tmp: tmp, "not a regular file"),
    (lambda tmp: (os.mkfifo(tmp / "fifo.json"), tmp / "fifo.json")[1], "not a regular file"),
    (lambda tmp: (tmp / "file").touch() or tmp / "file" / "x.json", "is not a folder"),
    (lambda tmp: "/dev/null", "not a regular file"),
    (lambda tmp: "/sys/articula.json", "cannot write in /sys"),
])
def test_unwritable_targets_exit_2_before_any_work(tmp_path, capsys, make_target, needle):
    target = make_target(tmp_path)
    before = sorted(tmp_path.rglob("*"))
    code, err = run_cli(["cameras", CALIBRATION, "--export", target, "--export-format", "opencv-json"], capsys)
    assert code == 2 and "\n" not in err and needle in err, err
    assert sorted(tmp_path.rglob("*")) == before
    assert not os.path.isfile("/dev/null")


def test_the_atomic_writer_never_renames_over_a_device_or_fifo(tmp_path):
    from addon.body.fileio import atomic_path

    fifo = tmp_path / "fifo"
    with pytest.raises(InputError, match="not a regular file"):
        with atomic_path(tmp_path / "later") as tmp:
            tmp.write_text("x")
            os.mkfifo(tmp_path / "later")
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="not a regular file"):
        with atomic_path(fifo):
            pass
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fifo", "later"]


def full_disk(*args, **kwargs):
    """What zipfile does on a full disk: the ENOSPC, then a ValueError from closing the broken archive."""
    try:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    except OSError:
        raise ValueError("seek of closed file") from None


@pytest.mark.bpy
def test_a_full_disk_writing_poses_exits_2_naming_the_path(tmp_path, capsys, monkeypatch):
    pytest.importorskip("bpy")
    monkeypatch.setattr(np, "savez_compressed", full_disk)
    out = tmp_path / "new" / "folder"
    code, err = run_cli(["import-motion", MOTION / "chain_crlf_tabs.bvh", "--no-mesh", "--out", tmp_path / "x.blend",
                         "--poses", out / "poses.npz"], capsys)
    assert code == 2, err  # the chain is not a body: fails before --poses; a body BVH is below
    human = tmp_path / "human.bvh"
    _write_human_bvh(human)
    code, err = run_cli(["import-motion", human, "--no-mesh", "--out", tmp_path / "x.blend", "--poses",
                         out / "poses.npz"], capsys)
    assert code == 2 and "\n" not in err, err
    assert f"{out / 'poses.npz'}, output: cannot write: No space left on device" in err
    assert not (tmp_path / "new").exists()


def _write_human_bvh(path):
    from addon.body.motion_io import write_bvh
    from addon.body.skeleton import default_skeleton

    skeleton = default_skeleton()
    poses = np.zeros((2, skeleton.n_dofs))
    poses[:, 2] = 1.0
    write_bvh(path, skeleton, poses)


@pytest.mark.bpy
def test_a_full_disk_in_synth_leaves_no_folders_behind(tmp_path, capsys, monkeypatch):
    pytest.importorskip("bpy")
    from pathlib import Path

    writes = []
    real_write_bytes = Path.write_bytes

    def fill_up(self, data):
        writes.append(self)
        if len(writes) > 3:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self))
        return real_write_bytes(self, data)

    monkeypatch.setattr(Path, "write_bytes", fill_up)
    out = tmp_path / "synth"
    code, err = run_cli(["synth", "--out", out, "--actions", "clap:2", "--cameras", "2", "--width", "48",
                         "--height", "36", "--workers", "1"], capsys)
    assert code == 2 and "\n" not in err and "No space left on device" in err, err
    assert not out.exists()


def test_a_read_only_folder_is_refused_before_work(tmp_path, capsys, monkeypatch):
    import tempfile

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(tempfile, "TemporaryFile", read_only)
    code, err = run_cli(["cameras", CALIBRATION, "--export", tmp_path / "x.json", "--export-format", "opencv-json"],
                        capsys)
    assert code == 2 and "\n" not in err and "Read-only file system" in err, err
    assert not list(tmp_path.iterdir())
