"""``articula batch FILE.toml``: run many takes, each in its own process, locally or on dask."""

import json
import os
import shlex
import time
from pathlib import Path

from headless_runner.arguments import OutputFile, OutputFolder


def register(subparsers):
    """Add the ``batch`` command; it can run any command registered beside it."""
    sub = subparsers.add_parser(
        "batch", help="run many takes described by a TOML file, each in its own process",
        description="Run the takes of a TOML batch file ([defaults] → [[sessions]] → [[sessions.takes]]), "
                    "each as its own runner process, in parallel; one failing take never stops the others.")
    sub.add_argument("batch_file", type=Path, metavar="FILE.toml", help="the batch file")
    sub.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="N",
                     help="takes run at once, locally or on the LocalCluster (default: the CPU cores)")
    sub.add_argument("--engine", choices=("local", "dask"),
                     help="local worker processes, or dask.distributed (default: local; dask with --scheduler)")
    sub.add_argument("--scheduler", metavar="ADDRESS",
                     help="a running dask scheduler, e.g. tcp://host:8786 (default: a new LocalCluster)")
    sub.add_argument("--summary", type=OutputFile, metavar="JSON",
                     help="the JSON summary to write (default: FILE_summary.json beside the batch file)")
    sub.add_argument("--logs", type=OutputFolder, metavar="DIR",
                     help="write each take's command line, stdout and stderr to DIR/SESSION__TAKE.log")
    sub.add_argument("--dry-run", action="store_true", help="print each take's command line, run nothing")
    sub.add_argument("--flamenco-job", type=Path, metavar="JOB.json",
                     help="write a Flamenco job submission (job type articula-batch) instead of running")
    sub.add_argument("--articula-dir", type=Path, metavar="DIR",
                     help="the Articula checkout as the Flamenco workers see it (default: this one)")
    sub.set_defaults(handler=_batch, command_parser=sub, runner_commands=subparsers.choices)


def _batch(args, parser):
    from addon.body.fileio import write_text_atomic
    from headless_runner import batch
    from headless_runner.cli import progress

    if args.workers < 1:
        parser.error("--workers must be at least 1")
    if args.scheduler and args.engine == "local":
        parser.error("--scheduler needs --engine dask")
    engine = args.engine or ("dask" if args.scheduler else "local")
    takes = batch.load_batch(args.batch_file, args.runner_commands)
    if args.dry_run:
        for take in takes:
            print(f"# {take.id}\n{shlex.join(take.argv())}")
        return 0
    if args.flamenco_job:
        job = batch.flamenco_job(args.batch_file.absolute(), takes, articula_dir=args.articula_dir)
        write_text_atomic(args.flamenco_job, json.dumps(job, indent=2))
        progress(f"wrote {args.flamenco_job}: {_count(takes, 'take')} for the articula-batch Flamenco job type")
        return 0
    where = args.scheduler or _count(range(args.workers), "worker")
    progress(f"running {_count(takes, 'take')} from {args.batch_file} on {engine} ({where})")
    summary_path = args.summary or args.batch_file.with_name(f"{args.batch_file.stem}_summary.json")
    workers = None if args.scheduler else args.workers
    results = {}
    start = time.perf_counter()

    def write_summary():
        data = batch.summary(args.batch_file.absolute(), engine, workers, args.scheduler, takes, results,
                             time.perf_counter() - start)
        write_text_atomic(summary_path, json.dumps(data, indent=2))
        return data

    def report(result):
        results[f"{result.session}/{result.take}"] = result
        write_summary()  # kept current, so a long batch stopped half-way still says what ran
        outcome = "ok" if result.status == "ok" else f"FAILED ({result.error})"
        last = f": {result.stderr_tail[-1]}" if result.stderr_tail else ""
        progress(f"[{len(results)}/{len(takes)}] {result.session}/{result.take} {outcome} "
                 f"in {result.seconds:.1f} s{last}")

    log_dir = args.logs.absolute() if args.logs else None
    write_summary()
    if engine == "dask":
        batch.run_dask(takes, args.workers, args.scheduler, report, log_dir=log_dir)
    else:
        batch.run_local(takes, args.workers, report, log_dir=log_dir)
    data = write_summary()
    progress(f"{data['takes_ok']} of {len(takes)} takes ok in {data['seconds']:.1f} s; wrote {summary_path}")
    return 1 if data["takes_failed"] else 0

def _count(items, noun):
    return f"{len(items)} {noun}{'' if len(items) == 1 else 's'}"
