"""Batch runs: many takes described by one TOML file, each run as its own runner process.

A batch file has ``[defaults]``, then ``[[sessions]]`` each with ``[[sessions.takes]]``; a take
inherits every field from its session and the defaults (``args`` merge key by key, the nearest
level wins).  Fields at each level:

- ``command``: the runner command to run (any registered one, e.g. ``"import-motion"``);
- ``inputs``: the positional arguments, a list;
- ``args``: options, a table: ``true`` → ``--flag``, ``false`` → left out (switches an inherited
  option off, also one the take's command lacks), a list → ``--key v1 v2 …``, anything else →
  ``--key value``; ``_`` in keys reads ``-``;
- ``blend``: a ``.blend`` to open before the command;
- ``timeout``: seconds before the take is stopped and counted as failed.

Strings may use the ``{session}`` and ``{take}`` placeholders (``{{``/``}}`` for literal braces).
Arguments the command declares as paths, and ``blend``, are resolved against the TOML file's
folder, which is also each take's working folder.

Each take runs as ``python -m headless_runner CMD …`` in a fresh process, so a crash or Blender
state in one take never reaches another; takes run N processes at a time (a ``concurrent.futures``
pool whose threads each wait on one take's process) or as tasks on a dask.distributed cluster.
"""

import json
import os
import shlex
import socket
import subprocess
import sys
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from addon.body.errors import InputError, quote
from addon.body.fileio import write_text_atomic

LEVEL_KEYS = {"command", "inputs", "args", "blend", "timeout"}
NAMED_LEVEL_KEYS = LEVEL_KEYS | {"name"}
STDERR_TAIL_LINES = 20
PROJECT_ROOT = Path(__file__).resolve().parents[1]
NAME_CHARACTERS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_.-")


@dataclass
class Take:
    """One resolved take: which command runs with which arguments, and where."""

    session: str
    name: str
    command: str
    arguments: list
    workdir: str
    blend: str | None = None
    timeout: float | None = None

    @property
    def id(self):
        return f"{self.session}/{self.name}"

    def argv(self):
        """The process to start: the runner (opening ``blend`` first when set) in this Python."""
        python = sys.executable
        if self.blend:
            return [python, "-m", "headless_runner.batch", self.blend, self.command, *self.arguments]
        return [python, "-m", "headless_runner", self.command, *self.arguments]

    def runner_arguments(self):
        """``CMD ARGS…`` as the runner's parser reads them (``blender … -- CMD ARGS…`` on a farm)."""
        return [self.command, *self.arguments]


@dataclass
class TakeResult:
    """What one take did: status ``ok`` or ``failed``, exit code, timing, the tail of stderr."""

    session: str
    take: str
    command: str
    command_line: str
    status: str
    exit_code: int | None
    seconds: float
    started: str
    host: str
    error: str | None = None
    stderr_tail: list = field(default_factory=list)
    log: str | None = None


# --- reading the TOML file -------------------------------------------------------------------


def load_batch(path, command_parsers):
    """Read a batch file into its takes; ``command_parsers`` maps command names to sub-parsers.

    Raises InputError naming the file and the take (or level) and field for any problem.
    """
    path = Path(os.path.abspath(path))
    try:
        document = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError("batch file not found", source=path) from None
    except tomllib.TOMLDecodeError as error:
        raise InputError(f"not valid TOML: {quote(error, 80)}", source=path) from None
    except RecursionError:
        raise InputError("not valid TOML: nested too deeply", source=path) from None
    except UnicodeDecodeError as error:
        raise InputError(f"not UTF-8 text (byte {error.start})", source=path) from None
    except OSError as error:
        raise InputError(f"cannot read the batch file ({error.strerror})", source=path) from None
    _check_keys(document, {"defaults", "sessions"}, path, "top level")
    defaults = _table(document.get("defaults", {}), path, "defaults")
    _check_level(defaults, LEVEL_KEYS, path, "defaults")
    sessions = document.get("sessions")
    if not isinstance(sessions, list) or not sessions:
        raise InputError("needs at least one [[sessions]] with [[sessions.takes]]", source=path)
    takes, seen = [], set()
    for s_index, session in enumerate(sessions):
        session = _table(session, path, f"sessions[{s_index}]")
        session_name = _name(session, path, f"sessions[{s_index}]")
        where = f"session {session_name!r}"
        _check_level(session, NAMED_LEVEL_KEYS | {"takes"}, path, where)
        session_takes = session.get("takes")
        if not isinstance(session_takes, list) or not session_takes:
            raise InputError("has no [[sessions.takes]]", source=path, where=where)
        for t_index, take in enumerate(session_takes):
            take = _table(take, path, f"{where}, takes[{t_index}]")
            take_name = _name(take, path, f"{where}, takes[{t_index}]")
            where_take = f"take {session_name}/{take_name}"
            if (session_name, take_name) in seen:
                raise InputError("appears twice", source=path, where=where_take)
            seen.add((session_name, take_name))
            _check_level(take, NAMED_LEVEL_KEYS, path, where_take)
            takes.append(_resolve(path, command_parsers, session_name, take_name, [defaults, session, take]))
    return takes


def _resolve(path, command_parsers, session_name, take_name, levels):
    where = f"take {session_name}/{take_name}"
    merged = {"args": {}}
    for level in levels:
        for key, value in level.items():
            if key == "args":
                merged["args"].update(value)
            elif key not in {"name", "takes"}:
                merged[key] = value
    if "command" not in merged:
        raise InputError("no command (set it in [defaults], the session or the take)", source=path, where=where)
    command = merged["command"]
    if command == "batch" or command not in command_parsers:
        known = ", ".join(sorted(set(command_parsers) - {"batch"}))
        raise InputError(f"unknown command {command!r} (one of: {known})", source=path, where=f"{where}, command")
    names = {"session": session_name, "take": take_name}
    path_options = _path_options(command_parsers[command])
    folder = path.parent
    arguments = []
    for value in merged.get("inputs", []):
        text = _fill(value, names, path, f"{where}, inputs")
        arguments.append(_as_path(text, folder) if path_options.get(None) else text)
    for key, value in merged["args"].items():
        option = "--" + key.replace("_", "-")
        field_where = f"{where}, args.{key}"
        if value is False:
            continue
        if option not in path_options:
            raise InputError(f"{command} has no option {option}", source=path, where=field_where)
        arguments.append(option)
        if value is True:
            continue
        values = value if isinstance(value, list) else [value]
        for item in values:
            text = _fill(item, names, path, field_where)
            arguments.append(_as_path(text, folder) if path_options.get(option) else text)
    blend = merged.get("blend")
    if blend is not None:
        blend = _as_path(_fill(blend, names, path, f"{where}, blend"), folder)
    return Take(session=session_name, name=take_name, command=command, arguments=arguments,
                workdir=str(folder), blend=blend, timeout=merged.get("timeout"))


def _path_options(sub_parser):
    """Which options (and ``None`` for the positionals) of a command take paths."""
    options = {}
    for action in sub_parser._actions:
        is_path = isinstance(action.type, type) and issubclass(action.type, Path)
        if action.option_strings:
            options.update({option: is_path for option in action.option_strings})
        elif is_path:
            options[None] = True
    return options


def _as_path(text, folder):
    """Absolute and normalised, symbolic links kept (a farm mounts shared storage by its own name)."""
    return os.path.abspath(folder / Path(text).expanduser())


def _fill(value, names, path, where):
    """A TOML scalar as argument text, with ``{session}``/``{take}`` filled in."""
    if isinstance(value, bool):
        raise InputError("true/false only as a whole option value (a flag)", source=path, where=where)
    if not isinstance(value, (str, int, float)):
        raise InputError(f"expected a string or number, got {type(value).__name__}", source=path, where=where)
    if not isinstance(value, str):
        return str(value)
    try:
        return value.format_map(names)
    except KeyError as error:
        raise InputError(f"unknown placeholder {{{error.args[0]}}} in {value!r} (use {{session}} or {{take}})",
                         source=path, where=where) from None
    except (ValueError, IndexError, AttributeError) as error:
        raise InputError(f"bad placeholder in {value!r}: {error}", source=path, where=where) from None


def _check_level(level, allowed, path, where):
    _check_keys(level, allowed, path, where)
    checks = {"command": (str, "a string"), "inputs": (list, "a list"), "args": (dict, "a table"),
              "blend": (str, "a string"), "timeout": ((int, float), "a number of seconds")}
    for key, (kind, described) in checks.items():
        if key in level and (not isinstance(level[key], kind) or isinstance(level[key], bool)):
            raise InputError(f"must be {described}, got {level[key]!r}", source=path, where=f"{where}, {key}")
    if "timeout" in level and level["timeout"] <= 0:
        raise InputError("must be positive", source=path, where=f"{where}, timeout")
    for key, value in level.get("args", {}).items():
        if isinstance(value, dict) or (isinstance(value, list) and not value):
            raise InputError("must be a string, number, true/false or a non-empty list",
                             source=path, where=f"{where}, args.{key}")


def _check_keys(table, allowed, path, where):
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise InputError(f"unknown key{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} "
                         f"(allowed: {', '.join(sorted(allowed))})", source=path, where=where)


def _table(value, path, where):
    if not isinstance(value, dict):
        raise InputError(f"must be a table, got {value!r}", source=path, where=where)
    return value


def _name(table, path, where):
    name = table.get("name")
    if not isinstance(name, str) or not name or not set(name) <= NAME_CHARACTERS:
        raise InputError(f"needs a name of letters, digits, '_', '.', '-' (got {name!r})", source=path,
                         where=f"{where}, name")
    return name


# --- running ----------------------------------------------------------------------------------


def run_take(take, log_dir=None):
    """Run one take in its own process and report how it went; never raises for a failed take.

    With ``log_dir`` the take's command line, stdout and stderr go to ``SESSION__TAKE.log`` there.
    """
    argv = take.argv()
    environment = dict(os.environ, PYTHONPATH=os.pathsep.join(
        filter(None, [str(PROJECT_ROOT), os.environ.get("PYTHONPATH")])))
    start = time.perf_counter()
    result = dict(session=take.session, take=take.name, command=take.command, command_line=shlex.join(argv),
                  started=datetime.now(timezone.utc).isoformat(timespec="seconds"), host=socket.gethostname())
    stdout = stderr = ""
    try:
        done = subprocess.run(argv, cwd=take.workdir, env=environment, capture_output=True, text=True,
                              timeout=take.timeout)
        stdout, stderr = done.stdout, done.stderr
        if done.returncode == 0:
            outcome = dict(status="ok", exit_code=0)
        else:
            error = (f"killed by signal {-done.returncode}" if done.returncode < 0
                     else f"exit status {done.returncode}")
            outcome = dict(status="failed", exit_code=done.returncode, error=error, stderr_tail=_tail(stderr))
    except subprocess.TimeoutExpired as expired:
        stdout, stderr = _text(expired.stdout), _text(expired.stderr)
        outcome = dict(status="failed", exit_code=None, error=f"stopped after the {take.timeout:g} s timeout",
                       stderr_tail=_tail(stderr))
    except OSError as error:
        outcome = dict(status="failed", exit_code=None, error=f"could not start: {error}")
    if log_dir is not None:
        log = Path(log_dir) / f"{take.session}__{take.name}.log"
        write_text_atomic(log, f"$ {result['command_line']}\n\n--- stdout\n{stdout}\n--- stderr\n{stderr}")
        result["log"] = str(log)
    return TakeResult(**result, **outcome, seconds=_since(start))


def _text(output):
    return output.decode(errors="replace") if isinstance(output, bytes) else (output or "")


def _since(start):
    return round(time.perf_counter() - start, 3)


def _tail(text):
    return text.rstrip().splitlines()[-STDERR_TAIL_LINES:]


def not_run(take, status, error=None):
    """The entry of a take still ``pending``, or ``failed`` because its runner (not the take) broke."""
    return TakeResult(session=take.session, take=take.name, command=take.command,
                      command_line=shlex.join(take.argv()), status=status, exit_code=None, seconds=0.0,
                      started="", host="", error=error)


def run_local(takes, workers, on_result, log_dir=None):
    """Run the takes, ``workers`` processes at a time; ``on_result`` sees each result as it finishes."""
    results = {}
    with ThreadPoolExecutor(max_workers=workers) as pool:  # each thread only waits on its take's process
        futures = {pool.submit(run_take, take, log_dir): take for take in takes}
        for future in as_completed(futures):
            results[futures[future].id] = _result_or_lost(future, futures[future])
            on_result(results[futures[future].id])
    return [results[take.id] for take in takes]


def run_dask(takes, workers, scheduler, on_result, log_dir=None):
    """Run the takes as dask.distributed tasks: on a new LocalCluster, or on ``scheduler`` (a farm)."""
    from dask.distributed import Client, LocalCluster, as_completed as dask_completed

    if scheduler:
        try:
            client, cluster = Client(scheduler), None
        except (OSError, ValueError) as error:  # unreachable, timed out, or not an address
            raise InputError(f"cannot reach the dask scheduler: {error}", source=scheduler) from None
    else:
        # Threads suffice: every take is its own process, the worker only waits on it.
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=False, dashboard_address=None)
        client = Client(cluster)
    try:
        futures = {client.submit(run_take, take, log_dir, pure=False,
                                 key=f"articula-{take.session}-{take.name}-{time.time_ns()}"): take
                   for take in takes}
        results = {}
        for future in dask_completed(futures):
            results[futures[future].id] = _result_or_lost(future, futures[future])
            on_result(results[futures[future].id])
        return [results[take.id] for take in takes]
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _result_or_lost(future, take):
    try:
        return future.result()
    except Exception as error:  # a lost dask worker or a broken runner: the take counts as failed
        return not_run(take, "failed", f"not run to the end: {type(error).__name__}: {error}")


def summary(batch_path, engine, workers, scheduler, takes, results, seconds):
    """The JSON-ready summary of a batch; ``results`` maps take ids to the results so far."""
    entries = [results.get(take.id) or not_run(take, "pending") for take in takes]
    count = {status: sum(e.status == status for e in entries) for status in ("ok", "failed", "pending")}
    return {"batch": str(batch_path), "engine": engine, "workers": workers, "scheduler": scheduler,
            "seconds": round(seconds, 3), "takes_total": len(takes), "takes_ok": count["ok"],
            "takes_failed": count["failed"], "takes_pending": count["pending"],
            "takes": [asdict(e) for e in entries]}


# --- Flamenco ---------------------------------------------------------------------------------


def flamenco_job(batch_path, takes, articula_dir=None, priority=50):
    """A Flamenco Manager job submission (``POST /api/v3/jobs``) for the ``articula-batch`` job type."""
    return {"name": f"articula batch {Path(batch_path).stem}", "type": "articula-batch", "priority": priority,
            "submitter_platform": "windows" if os.name == "nt" else ("darwin" if sys.platform == "darwin"
                                                                      else "linux"),
            "settings": {"articula_dir": str(articula_dir or PROJECT_ROOT),
                         "takes": json.dumps(flamenco_takes(takes))}}


def flamenco_takes(takes):
    """The takes as the Flamenco job type reads them: name, optional .blend, the runner arguments."""
    return [{"name": take.id, "blend": take.blend or "", "args": take.runner_arguments()} for take in takes]


def _open_blend_and_run(argv):
    """``python -m headless_runner.batch FILE.blend CMD …``: open the .blend, then run the command."""
    from addon.blender.commands import open_blend
    from headless_runner.cli import main

    open_blend(argv[0])
    return main(argv[1:])


if __name__ == "__main__":
    sys.exit(_open_blend_and_run(sys.argv[1:]))
