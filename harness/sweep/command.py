"""The sweep's command line (``sweep.py`` / ``run_all.sh``): its arguments, the plan it
announces, the runner it picks and its exit code (see ``sweep.py`` and ``docs/sweep.md``)."""

from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

import paper_results as paper
from harness.cli import OneLineParser
from harness.exits import EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE
from harness.sweep.checks import refusal, resolve_precision
from harness.sweep.grid import expand_grid
from harness.sweep.jobs import Job, RunOutcome
from harness.sweep.local import run_local
from harness.sweep.plan import TRAIN_CMD_ENV, plan, threads_in, train_command
from harness.sweep.ray_tasks import run_ray
from harness.sweep.report import status_lines, summary_table, write_summary

#: Flags that the sweep sets itself and that may not be passed after ``--``.
RESERVED_FLAGS = frozenset(
    {"--task", "--dist", "--seed", "--seeds", "--ablation", "--logdir", "--resume", "--overwrite"}
)


def _grid_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments that choose the runs of the grid."""
    p.add_argument("--ablation", action="store_true", help="run the Fig. 2 ablation grid")
    p.add_argument("--tasks", nargs="+", metavar="TASK", help="tasks (default: the paper's)")
    p.add_argument("--dists", nargs="+", choices=paper.DISTS, metavar="DIST", help="dists")
    p.add_argument(
        "--ablations",
        nargs="+",
        choices=paper.ABLATIONS,
        metavar="ABL",
        help="with --ablation: which ablations besides the baseline (default: all)",
    )
    p.add_argument(
        "--no-baseline",
        action="store_true",
        help="with --ablation: leave out the run without ablation (its runs exist elsewhere)",
    )
    p.add_argument("--seeds", nargs="+", type=int, metavar="N", help="seeds (default 0-4)")
    p.add_argument("--logdir", default="experiments", help="output root (default: experiments)")


def _process_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments that say how the runs are launched."""
    cores = os.cpu_count() or 1
    p.add_argument(
        "--jobs",
        type=int,
        default=cores,
        help=f"concurrent local processes (default: os.cpu_count() = {cores})",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        help="--threads of each process (default: max(1, cpu_count // jobs))",
    )
    p.add_argument(
        "--group-size",
        type=int,
        default=0,
        metavar="K",
        help="seeds of one (task, variant) trained in one process with --seeds, K at a time "
        "(default 0: all of them; 1: one process per run)",
    )
    p.add_argument("--dry-run", action="store_true", help="print the commands and exit")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="start again (mujoco_sac.py --overwrite) the runs on disk that were made with "
        "other settings; without it the sweep refuses them and starts nothing",
    )
    p.add_argument("--train-cmd", default=None, help=f"trainer command (or ${TRAIN_CMD_ENV})")
    p.add_argument("--ray", action="store_true", help="run each run as a Ray task")
    p.add_argument("--ray-address", default=None, help="address of a running Ray cluster")
    p.add_argument("--gpus-per-run", type=float, default=0.0, help="num_gpus of each Ray task")


def build_parser() -> argparse.ArgumentParser:
    """Argument parser of the sweep (arguments after ``--`` are passed to each run)."""
    p = OneLineParser(
        prog="run_all.sh",
        description="Run the paper's grid (Fig. 1/Table 2) or the Ant-v4 ablation "
        "(Fig. 2) with mujoco_sac.py. Arguments after '--' go to every run.",
    )
    _grid_arguments(p)
    _process_arguments(p)
    return p


def split_passthrough(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Split ``argv`` at the first ``--`` into (sweep arguments, training arguments)."""
    argv = list(argv)
    if "--" in argv:
        i = argv.index("--")
        return argv[:i], argv[i + 1 :]
    return argv, []


def _check(args: argparse.Namespace, extra: list[str], parser: argparse.ArgumentParser) -> int:
    """Refuse bad arguments (exit 2, one line); the ``--threads`` of each process."""
    bad = sorted({a.split("=", 1)[0] for a in extra} & RESERVED_FLAGS)
    if bad:
        parser.error(f"set by the sweep, not allowed after '--': {' '.join(bad)}")
    if args.jobs < 1:
        parser.error("--jobs must be >= 1")
    if args.group_size < 0:
        parser.error("--group-size must be >= 0")
    if args.seeds and len(set(args.seeds)) != len(args.seeds):
        parser.error(f"--seeds repeat: {' '.join(map(str, args.seeds))}")
    if (args.ablations or args.no_baseline) and not args.ablation:
        parser.error("--ablations and --no-baseline need --ablation")
    try:
        threads_in(extra)
    except ValueError:
        parser.error("--threads after '--' needs an integer")
    cores = os.cpu_count() or 1
    threads = args.threads if args.threads is not None else max(1, cores // args.jobs)
    if threads < 1:
        parser.error("--threads must be >= 1")
    return threads


@dataclasses.dataclass
class Sweep:
    """A sweep ready to run: its root, its runs and the processes to launch."""

    root: Path
    runs: list[RunOutcome]
    jobs: list[Job]
    threads: int


def _prepare(
    args: argparse.Namespace, extra: list[str], threads: int, parser: argparse.ArgumentParser
) -> Sweep | str:
    """The sweep's plan, after the precision and the preflight; or the refusal text."""
    root = Path(args.logdir).resolve()
    specs = expand_grid(
        args.tasks, args.dists, args.seeds, args.ablation, args.ablations, not args.no_baseline
    )
    precision, extra = resolve_precision(extra, threads, parser)
    if precision != "fp32":
        specs = [dataclasses.replace(s, precision=precision) for s in specs]
    base = train_command(args.train_cmd)
    runs, jobs = plan(specs, root, base, threads, extra, args.group_size)
    refused = refusal(runs, root, extra, args.overwrite)
    if isinstance(refused, str):
        return refused
    if refused:
        runs, jobs = plan(specs, root, base, threads, extra, args.group_size, refused)
    return Sweep(root, runs, jobs, threads)


def _announce(sweep: Sweep, args: argparse.Namespace) -> None:
    """The sweep's first line: what it skips, resumes and starts, and how."""
    runs, jobs = sweep.runs, sweep.jobs
    n_skip = sum(r.action == "skip" for r in runs)
    n_resume = sum(r.action == "resume" for r in runs)
    mode = (
        f"ray ({args.ray_address or 'local'})"
        if args.ray
        else f"local, {min(args.jobs, max(1, len(jobs)))} at a time"
    )
    print(
        f"sweep: {len(runs)} runs in {sweep.root}: {n_skip} already ended (skipped), "
        f"{n_resume} to resume, {len(runs) - n_skip - n_resume} new; "
        f"{len(jobs)} processes, {mode}; "
        f"--threads {jobs[0].threads if jobs else sweep.threads} per process",
        flush=True,
    )


def _dry_run(sweep: Sweep) -> int:
    """Print the runs it would skip and the commands it would run."""
    for run in sweep.runs:
        if run.action == "skip":
            print(f"# skip {run.spec.name}: {run.status} {run.note}".rstrip())
    for job in sweep.jobs:
        print(shlex.join(job.cmd))
    return EXIT_OK


def _ray_missing() -> bool:
    """Whether ``--ray`` lacks its package (then says so on stderr)."""
    try:
        import ray  # noqa: F401
    except ImportError:
        print("sweep: --ray needs the 'ray' package (pip install ray)", file=sys.stderr)
        return True
    return False


def _execute(sweep: Sweep, args: argparse.Namespace) -> bool:
    """Run every job, a status line per run as it ends; whether it was interrupted."""
    counter = [1]
    n_todo = sum(r.action != "skip" for r in sweep.runs)

    def on_done(job: Job) -> None:
        for line in status_lines(job, counter[0], n_todo):
            print(line, flush=True)
        counter[0] += len(job.runs)

    try:
        if args.ray:
            run_ray(sweep.jobs, sweep.root, on_done, args.ray_address, args.gpus_per_run)
        else:
            run_local(sweep.jobs, args.jobs, sweep.root, on_done)
    except KeyboardInterrupt:
        print("sweep: interrupted", file=sys.stderr)
        return True
    return False


def _finish(sweep: Sweep, interrupted: bool) -> int:
    """The table, ``sweep_summary.json``, the failed runs; the sweep's exit code."""
    print()
    print(summary_table(sweep.runs, sweep.jobs))
    write_summary(sweep.runs, sweep.jobs, sweep.root)
    if interrupted:
        return EXIT_INTERRUPTED
    log_of = {id(r): j.log for j in sweep.jobs for r in j.runs}
    failed = [r for r in sweep.runs if r.failed]
    if not failed:
        return EXIT_OK
    print(f"sweep: {len(failed)} run(s) failed:", file=sys.stderr)
    for r in failed:
        print(f"  {r.spec.name}: {r.note} (log: {log_of[id(r)]})", file=sys.stderr)
    return 1


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns the process exit code."""
    own, extra = split_passthrough(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(own)
    threads = _check(args, extra, parser)
    args.ray = args.ray or bool(args.ray_address)
    sweep = _prepare(args, extra, threads, parser)
    if isinstance(sweep, str):
        print(sweep, file=sys.stderr, flush=True)
        return EXIT_USAGE
    _announce(sweep, args)
    if args.dry_run:
        return _dry_run(sweep)
    if args.ray and _ray_missing():
        return EXIT_USAGE
    return _finish(sweep, _execute(sweep, args))
