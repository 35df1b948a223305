"""Batch runs: TOML inheritance and placeholders, readable errors, real batches (local and dask)
with one broken take, dry runs, and the Flamenco job type compiled under node."""

import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from addon.body.errors import InputError
from headless_runner import batch
from headless_runner.cli import _parser, main

pytestmark = pytest.mark.bpy

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "tests" / "fixtures" / "calibration" / "rig.yml"


def runner_commands():
    parser = _parser()
    return next(action.choices for action in parser._actions if hasattr(action, "choices") and action.choices
                and "batch" in action.choices)


def write(tmp_path, text, name="batch.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


def load(tmp_path, text):
    return batch.load_batch(write(tmp_path, text), runner_commands())


def test_defaults_session_take_inheritance_and_placeholders(tmp_path):
    takes = load(tmp_path, """
        [defaults]
        command = "import-motion"
        args = { units = "cm", no_mesh = true, out = "out/{session}/{take}.blend" }
        [[sessions]]
        name = "subject13"
        args = { asf = "data/13.asf", fps = 60 }
          [[sessions.takes]]
          name = "13_29"
          inputs = ["data/{take}.amc"]
          [[sessions.takes]]
          name = "13_30"
          inputs = ["data/{take}.amc"]
          args = { units = "mm", no_mesh = false, poses = "out/{take}.npz" }
        [[sessions]]
        name = "rig"
        command = "cameras"
        args = { units = false, no_mesh = false, export_format = "anipose" }
          [[sessions.takes]]
          name = "calib"
          inputs = ["{{literal}}.yml"]
    """)
    assert [t.id for t in takes] == ["subject13/13_29", "subject13/13_30", "rig/calib"]
    first, second, rig = takes
    data = tmp_path / "data"
    assert first.runner_arguments() == [
        "import-motion", str(data / "13_29.amc"), "--units", "cm", "--no-mesh",
        "--out", str(tmp_path / "out" / "subject13" / "13_29.blend"), "--asf", str(data / "13.asf"), "--fps", "60"]
    assert second.runner_arguments() == [
        "import-motion", str(data / "13_30.amc"), "--units", "mm",
        "--out", str(tmp_path / "out" / "subject13" / "13_30.blend"), "--asf", str(data / "13.asf"), "--fps", "60",
        "--poses", str(tmp_path / "out" / "13_30.npz")]
    # inherited --out/--units switched off, a non-path option stays verbatim, {{ }} are literal braces
    assert rig.runner_arguments() == ["cameras", str(tmp_path / "{literal}.yml"), "--out",
                                      str(tmp_path / "out" / "rig" / "calib.blend"), "--export-format", "anipose"]
    assert first.argv()[:3] == [sys.executable, "-m", "headless_runner"] and first.workdir == str(tmp_path)


def test_list_values_blend_and_timeout(tmp_path):
    (take,) = load(tmp_path, """
        [defaults]
        timeout = 30
        [[sessions]]
        name = "s"
        blend = "scenes/{session}.blend"
          [[sessions.takes]]
          name = "t"
          command = "cameras"
          args = { export = ["a.toml"], export_units = "mm" }
    """)
    assert take.timeout == 30 and take.blend == str(tmp_path / "scenes" / "s.blend")
    assert take.argv()[1:4] == ["-m", "headless_runner.batch", take.blend]
    assert take.runner_arguments() == ["cameras", "--export", str(tmp_path / "a.toml"), "--export-units", "mm"]


@pytest.mark.parametrize("text, message", [
    ("[defaults]\ncommand = 'demo'\nbogus = 1\n[[sessions]]\nname='s'\n[[sessions.takes]]\nname='t'\n",
     "defaults: unknown key 'bogus'"),
    ("[[sessions]]\nname='s'\n[[sessions.takes]]\nname='t'\nargs={frames=3}\n",
     "take s/t: no command"),
    ("[[sessions]]\nname='s'\ncommand='dance'\n[[sessions.takes]]\nname='t'\n",
     "take s/t, command: unknown command 'dance'"),
    ("[[sessions]]\nname='s'\ncommand='demo'\n[[sessions.takes]]\nname='t'\nargs={frames=3, colour='red'}\n",
     "take s/t, args.colour: demo has no option --colour"),
    ("[[sessions]]\nname='s'\ncommand='demo'\n[[sessions.takes]]\nname='t'\nargs={out='o/{subject}'}\n",
     "take s/t, args.out: unknown placeholder {subject}"),
    ("[[sessions]]\nname='s'\ncommand='demo'\n[[sessions.takes]]\nname='t'\ntimeout='long'\n",
     "take s/t, timeout: must be a number of seconds"),
    ("[[sessions]]\nname='s'\ncommand='demo'\ninputs='x'\n[[sessions.takes]]\nname='t'\n",
     "session 's', inputs: must be a list"),
    ("[[sessions]]\nname='s'\ncommand='demo'\n[[sessions.takes]]\nname='t'\nargs={out={a=1}}\n",
     "take s/t, args.out: must be a string, number"),
    ("[[sessions]]\nname='s'\ncommand='demo'\n[[sessions.takes]]\nname='t'\n[[sessions.takes]]\nname='t'\n",
     "take s/t: appears twice"),
    ("[[sessions]]\nname='a b'\ncommand='demo'\n[[sessions.takes]]\nname='t'\n", "sessions[0], name: needs a name"),
    ("[[sessions]]\nname='s'\ncommand='batch'\n[[sessions.takes]]\nname='t'\n", "unknown command 'batch'"),
    ("[defaults\n", "not valid TOML"),
])
def test_errors_name_the_file_take_and_field(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(InputError) as error:
        batch.load_batch(path, runner_commands())
    assert str(error.value).startswith(f"{path}, " if "TOML" not in message else f"{path}: ")
    assert message in str(error.value)


BROKEN_BATCH = f"""
    [defaults]
    command = "cameras"
    inputs = ["{RIG}"]
    args = {{ out = "out/{{session}}_{{take}}.blend" }}
    [[sessions]]
    name = "rig"
      [[sessions.takes]]
      name = "plain"
      [[sessions.takes]]
      name = "exported"
      args = {{ export = "out/{{take}}.toml", export_format = "anipose" }}
      [[sessions.takes]]
      name = "broken"
      inputs = ["missing/rig.yml"]
"""


def batch_here(capsys, *args):
    """The batch command in this process (its takes still run in processes of their own)."""
    status = main(["batch", *map(str, args)])
    out = capsys.readouterr()
    return subprocess.CompletedProcess(args, status, out.out, out.err)


def check_broken_batch(tmp_path, done, summary_path, engine):
    assert done.returncode == 1, done.stderr
    summary = json.loads(summary_path.read_text())
    assert (summary["engine"], summary["takes_total"], summary["takes_ok"], summary["takes_failed"],
            summary["takes_pending"]) == (engine, 3, 2, 1, 0)
    takes = {t["take"]: t for t in summary["takes"]}
    assert [t["take"] for t in summary["takes"]] == ["plain", "exported", "broken"]
    for name in ("plain", "exported"):
        assert takes[name]["status"] == "ok" and takes[name]["exit_code"] == 0
        assert (tmp_path / "out" / f"rig_{name}.blend").is_file()
    assert (tmp_path / "out" / "exported.toml").is_file()
    broken = takes["broken"]
    assert broken["status"] == "failed" and broken["exit_code"] == 2
    assert "missing/rig.yml: file not found" in broken["stderr_tail"][-1]
    assert broken["command_line"].endswith(f"-m headless_runner cameras {tmp_path}/missing/rig.yml "
                                           f"--out {tmp_path}/out/rig_broken.blend")
    assert all(t["seconds"] > 0 for t in summary["takes"])
    progress = [line for line in done.stdout.splitlines() if line.startswith("[articula] [")]
    assert len(progress) == 3 and any("rig/broken FAILED (exit status 2)" in line for line in progress)
    return summary


@pytest.mark.slow
def test_local_batch_finishes_the_others_and_reports_the_broken_take(tmp_path, capsys, runner):
    path = write(tmp_path, BROKEN_BATCH)
    done = batch_here(capsys, path, "--workers", "3", "--logs", tmp_path / "logs")
    summary = check_broken_batch(tmp_path, done, tmp_path / "batch_summary.json", "local")
    with capsys.disabled():
        print(f"local batch, 3 takes on 3 workers: {summary['seconds']:.1f} s")
    broken_log = Path(summary["takes"][2]["log"])
    assert broken_log == tmp_path / "logs" / "rig__broken.log"
    assert "--- stderr" in broken_log.read_text() and "file not found" in broken_log.read_text()

    # a take that opens a .blend first (the cameras saved above), on a given dask scheduler address
    reopen = write(tmp_path, """
        [[sessions]]
        name = "again"
        command = "cameras"
        blend = "out/rig_plain.blend"
          [[sessions.takes]]
          name = "export"
          args = { export = "out/{session}.json", export_format = "opencv-json" }
    """, name="reopen.toml")
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp",
                                  dashboard_address=None) as cluster:
        done = runner("batch", reopen, "--scheduler", cluster.scheduler_address)
    assert done.returncode == 0, done.stdout + done.stderr
    assert [c["name"] for c in json.loads((tmp_path / "out" / "again.json").read_text())["cameras"]] == \
        ["cam01", "cam02"]
    summary = json.loads((tmp_path / "reopen_summary.json").read_text())
    assert (summary["engine"], summary["scheduler"], summary["workers"]) == ("dask", cluster.scheduler_address,
                                                                            None)


def test_a_take_past_its_timeout_fails_with_the_reason(tmp_path):
    (take,) = load(tmp_path, """
        [[sessions]]
        name = "s"
        command = "demo"
        timeout = 0.2
          [[sessions.takes]]
          name = "slow"
          args = { out = "demo" }
    """)
    result = batch.run_take(take)
    assert (result.status, result.exit_code, result.error) == ("failed", None, "stopped after the 0.2 s timeout")


@pytest.mark.slow
def test_dask_local_cluster_batch(tmp_path, capsys):
    pytest.importorskip("dask.distributed")
    path = write(tmp_path, BROKEN_BATCH)
    done = batch_here(capsys, path, "--engine", "dask", "--workers", "3", "--summary", tmp_path / "dask.json")
    summary = check_broken_batch(tmp_path, done, tmp_path / "dask.json", "dask")
    with capsys.disabled():
        print(f"dask LocalCluster batch, 3 takes on 3 workers: {summary['seconds']:.1f} s")


def test_dry_run_prints_the_command_lines_and_runs_nothing(tmp_path, capsys):
    path = write(tmp_path, BROKEN_BATCH)
    done = batch_here(capsys, path, "--dry-run")
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0::2] == ["# rig/plain", "# rig/exported", "# rig/broken"]
    assert lines[1].endswith(f"-m headless_runner cameras {RIG} --out {tmp_path}/out/rig_plain.blend")
    assert not (tmp_path / "out").exists() and not (tmp_path / "batch_summary.json").exists()


def test_bad_batch_file_exits_2_naming_the_take(tmp_path, capsys):
    path = write(tmp_path, "[[sessions]]\nname='s'\n[[sessions.takes]]\nname='t'\n")
    done = batch_here(capsys, path)
    assert done.returncode == 2
    assert f"articula batch: error: {path}, take s/t: no command" in done.stderr


NODE_HARNESS = """
const fs = require("fs");
const nodePath = require("path");
const source = fs.readFileSync(process.argv[1], "utf8");
const job = JSON.parse(fs.readFileSync(process.argv[2], "utf8"));
const tasks = [];
const author = {
    Task: (name, type) => ({name, type, commands: [], addCommand(c) { this.commands.push(c); }}),
    Command: (name, parameters) => ({name, parameters}),
};
const jobType = new Function("author", "path", "print", source + "; return {JOB_TYPE, compileJob};")(
    author, nodePath, () => {});
jobType.compileJob({settings: job.settings, addTask: (t) => tasks.push(t)});
let error = null;
try { jobType.compileJob({settings: {takes: "[]", articula_dir: "/a"}, addTask: () => {}}); }
catch (e) { error = String(e); }
console.log(JSON.stringify({settings: jobType.JOB_TYPE.settings.map((s) => s.key), tasks, error}));
"""


@pytest.mark.skipif(shutil.which("node") is None, reason="node is not installed")
def test_flamenco_job_type_compiles_the_exported_takes(tmp_path, capsys):
    path = write(tmp_path, BROKEN_BATCH + '\n[[sessions]]\nname = "scene"\nblend = "rig.blend"\n'
                                          '  [[sessions.takes]]\n  name = "from_blend"\n  inputs = []\n'
                                          '  args = { export = "o.toml", export_format = "anipose" }\n')
    done = batch_here(capsys, path, "--flamenco-job", tmp_path / "job.json", "--articula-dir", "/farm/articula")
    assert done.returncode == 0, done.stderr
    job = json.loads((tmp_path / "job.json").read_text())
    assert job["type"] == "articula-batch" and job["settings"]["articula_dir"] == "/farm/articula"
    compiled = subprocess.run(["node", "-e", NODE_HARNESS, str(ROOT / "flamenco" / "articula-batch.js"),
                               str(tmp_path / "job.json")], capture_output=True, text=True, timeout=30)
    assert compiled.returncode == 0, compiled.stderr
    result = json.loads(compiled.stdout)
    assert result["settings"] == ["takes", "articula_dir"]
    assert "non-empty" in result["error"]
    tasks = result["tasks"]
    assert [t["name"] for t in tasks] == ["take rig/plain", "take rig/exported", "take rig/broken",
                                          "take scene/from_blend"]
    assert all(t["type"] == "blender" and len(t["commands"]) == 1 for t in tasks)
    plain = tasks[0]["commands"][0]
    assert plain == {"name": "exec", "parameters": {"exe": "{blender}", "args": [
        "-b", "--python", "/farm/articula/headless_runner/run.py", "--", "cameras", str(RIG),
        "--out", f"{tmp_path}/out/rig_plain.blend"]}}
    from_blend = tasks[3]["commands"][0]
    assert from_blend["name"] == "blender-render"
    assert from_blend["parameters"]["blendfile"] == str(tmp_path / "rig.blend")
    assert from_blend["parameters"]["args"][:3] == ["--python", "/farm/articula/headless_runner/run.py", "--"]
    assert from_blend["parameters"]["args"][3:] == ["cameras", "--out", f"{tmp_path}/out/scene_from_blend.blend",
                                                    "--export", f"{tmp_path}/o.toml", "--export-format", "anipose"]
