#!/usr/bin/env python3
"""Run the paper's experiment grid with ``mujoco_sac.py`` (driver of ``run_all.sh``).

Grids (see ``paper_results.py``):

* default -- Fig. 1 / Table 2 of the paper: Ant-v4, HalfCheetah-v4, Hopper-v4,
  Walker2d-v4 x beta_ad, beta_omt, normal, tanh_normal x seeds 0-4 (80 runs);
* ``--ablation`` -- Fig. 2 of the paper: SAC-Beta-OMT on Ant-v4 without
  ablation and with ``--ablation no_clip``, ``non_concave``, ``softplus`` x
  seeds 0-4 (20 runs).

The seeds of one (task, variant) are trained in one process,
``mujoco_sac.py --seeds 0 1 2 3 4`` (``--group-size K``: K seeds a process;
``1``: one ``--seed`` process per run). ``--jobs`` counts processes.

Every run writes ``{logdir}/{task}/{variant}/seed_{n}/`` (``progress.csv``,
``config.json`` and, once it has ended, ``result.json``); a process's console
output goes to ``{logdir}/logs/{task}_{variant}_seed{n}.log`` (a group's:
``…_seeds0-1-2-3-4.log``). The sweep is idempotent: a run with a
``result.json`` is skipped, an unfinished one (a ``config.json`` but no
``result.json``) is relaunched with ``--resume``, a group member with the
seeds its ``config.json`` records.

Exit codes of a training process: 0 finished, 2 bad input, 3 some run
diverged (recorded as ``diverged``, not a failure of the sweep), anything else
a crash. Each run's status is read from its ``result.json``; a run without one
failed. The sweep itself exits 1 if any run failed (after all the others have
ended), 2 on bad arguments, 130 when interrupted, 0 otherwise.

The trainer command is ``python mujoco_sac.py`` (the interpreter running this
script); ``--train-cmd`` or the ``SAC_TRAIN_CMD`` environment variable replace
it (a shell-like string, e.g. a stub trainer for tests).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import paper_results as paper
from harness import preflight
from harness.cli import OneLineParser
from harness.exits import EXIT_DIVERGED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE
from harness.io import CHECKPOINT

REPO_ROOT = Path(__file__).resolve().parent
TRAIN_CMD_ENV = "SAC_TRAIN_CMD"

#: Flags that the sweep sets itself and that may not be passed after ``--``.
RESERVED_FLAGS = frozenset(
    {"--task", "--dist", "--seed", "--seeds", "--ablation", "--logdir", "--resume", "--overwrite"}
)


@dataclass(frozen=True)
class RunSpec:
    """One training run of the grid: task x dist (+ ablations) x seed."""

    task: str
    dist: str
    seed: int
    ablation: tuple[str, ...] = ()
    precision: str = "fp32"

    @property
    def variant(self) -> str:
        """Directory name of the variant: dist and sorted ablations joined by ``-``, then
        ``-bf16`` for ``--precision bf16`` (the naming of ``mujoco_sac.py``)."""
        suffix = () if self.precision == "fp32" else (self.precision,)
        return "-".join((self.dist, *sorted(self.ablation), *suffix))

    @property
    def name(self) -> str:
        """Short human-readable name, e.g. ``Hopper-v4/beta_ad/seed_0``."""
        return f"{self.task}/{self.variant}/seed_{self.seed}"

    def run_dir(self, root: Path) -> Path:
        """Output directory of the run under ``root`` (the ``--logdir``)."""
        return root / self.task / self.variant / f"seed_{self.seed}"

    def log_path(self, root: Path) -> Path:
        """Console log file of the run under ``root``."""
        return root / "logs" / f"{self.task}_{self.variant}_seed{self.seed}.log"

    def train_args(self) -> list[str]:
        """The run-identifying arguments of the training CLI."""
        args = ["--task", self.task, "--dist", self.dist, "--seed", str(self.seed)]
        if self.ablation:
            args += ["--ablation", *self.ablation]
        return args


def expand_grid(
    tasks: Sequence[str] | None = None,
    dists: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    ablation: bool = False,
    ablations: Sequence[str] | None = None,
    baseline: bool = True,
) -> list[RunSpec]:
    """Expand the paper's run grid (Fig. 1 / Table 2, or Fig. 2 with ``ablation``).

    Without ``ablation``: ``tasks`` x ``dists`` x ``seeds`` (defaults: the 4
    tasks, 4 distributions and 5 seeds of the paper, 80 runs). With
    ``ablation``: for each task (default Ant-v4) and dist (default beta_omt)
    the run without ablation plus one run per ablation in ``ablations``
    (default no_clip, non_concave, softplus), x ``seeds`` (20 runs); without ``baseline``,
    the ablated runs only (where a longer run of the baseline serves, as in ``results/ant1m``).

    Runs are ordered seed-major so that an interrupted sweep has complete
    seeds of every cell first.
    """
    seeds = list(paper.SEEDS if seeds is None else seeds)
    if ablation:
        tasks = list((paper.ABLATION_TASK,) if tasks is None else tasks)
        dists = list((paper.ABLATION_DIST,) if dists is None else dists)
        abls = list(paper.ABLATIONS if ablations is None else ablations)
        variants: list[tuple[str, tuple[str, ...]]] = []
        for d in dists:
            variants += [(d, ())] if baseline else []
            variants += [(d, (a,)) for a in abls]
    else:
        tasks = list(paper.TASKS if tasks is None else tasks)
        dists = list(paper.DISTS if dists is None else dists)
        variants = [(d, ()) for d in dists]
    return [
        RunSpec(task=t, dist=d, seed=s, ablation=a)
        for s in seeds
        for t in tasks
        for d, a in variants
    ]


def read_json(path: Path) -> dict[str, Any] | None:
    """Return the JSON object in ``path``, or ``None`` if missing/unreadable."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def run_state(run_dir: Path) -> str:
    """Classify a run directory.

    Returns ``"done"`` (``result.json`` present), ``"unfinished"``
    (``config.json`` but no ``result.json``: crashed or interrupted) or
    ``"new"``.
    """
    if (run_dir / "result.json").exists():
        return "done"
    if (run_dir / "config.json").exists():
        return "unfinished"
    return "new"


def recorded_group(run_dir: Path) -> tuple[int, ...] | None:
    """The seeds of the group an unfinished run was trained in (``"group"`` in its
    ``config.json``, written by ``mujoco_sac.py --seeds``), or ``None`` for a single run."""
    seeds = (read_json(run_dir / "config.json") or {}).get("group")
    if isinstance(seeds, list) and len(seeds) > 1 and all(type(s) is int for s in seeds):
        return tuple(seeds)
    return None


@dataclass
class RunOutcome:
    """What the sweep did with one run and how it ended."""

    spec: RunSpec
    action: str
    result: dict[str, Any] | None = None
    status: str = "pending"
    note: str = ""

    @property
    def failed(self) -> bool:
        """Whether the run counts as a failure of the sweep."""
        return self.status == "failed"


@dataclass
class Job:
    """One trainer process: a single run (``--seed``) or a group of runs of one
    (task, variant) trained together (``--seeds``)."""

    runs: list[RunOutcome]
    action: str
    cmd: list[str]
    log: Path
    threads: int
    duration_s: float | None = None
    rc: int | None = None

    @property
    def name(self) -> str:
        """``task/variant/seed_n`` or ``task/variant/seeds_a,b,…``."""
        spec = self.runs[0].spec
        seeds = ",".join(str(r.spec.seed) for r in self.runs)
        kind = "seed" if len(self.runs) == 1 else "seeds"
        return f"{spec.task}/{spec.variant}/{kind}_{seeds}"


def train_command(cli_value: str | None = None) -> list[str]:
    """Base trainer command: ``--train-cmd``, else ``$SAC_TRAIN_CMD``, else
    ``<this python> mujoco_sac.py``."""
    value = cli_value or os.environ.get(TRAIN_CMD_ENV)
    if value:
        return shlex.split(value)
    return [sys.executable, str(REPO_ROOT / "mujoco_sac.py")]


def _value_in(extra: Sequence[str], flag: str) -> str | None:
    """The value of ``flag`` in pass-through arguments (the last one), if any."""
    value = None
    for i, arg in enumerate(extra):
        if arg == flag and i + 1 < len(extra):
            value = extra[i + 1]
        elif arg.startswith(flag + "="):
            value = arg.split("=", 1)[1]
    return value


def _resolve_precision(
    extra: list[str], threads: int, parser: argparse.ArgumentParser
) -> tuple[str, list[str]]:
    """``--precision`` after ``--``, decided once for the sweep (its runs' directories depend
    on it): ``auto`` becomes what the hardware probe picks, and ``bf16`` where it would be
    slower is a one-line error (``harness.machine.resolve_precision``)."""
    requested = _value_in(extra, "--precision") or "fp32"
    if requested == "fp32":
        return "fp32", extra
    from harness.config import resolve_device
    from harness.machine import PrecisionError, resolve_precision

    device = resolve_device(_value_in(extra, "--device") or "auto")
    try:
        precision, _ = resolve_precision(requested, device, threads)
    except (PrecisionError, ValueError) as exc:
        parser.error(str(exc))
    kept = [a for a in extra if not a.startswith("--precision=")]
    while "--precision" in kept:
        at = kept.index("--precision")
        del kept[at : at + 2]
    return precision, [*kept, "--precision", precision]


def _threads_in(extra: Sequence[str]) -> int | None:
    """The ``--threads K`` value in pass-through arguments, if any."""
    value = _value_in(extra, "--threads")
    return None if value is None else int(value)


def _chunks(items: Sequence[RunSpec], size: int) -> list[list[RunSpec]]:
    """``items`` in consecutive chunks of ``size`` (``0``: one chunk)."""
    size = size or len(items)
    return [list(items[i : i + size]) for i in range(0, len(items), size)]


def _processes(
    specs: Sequence[RunSpec], root: Path, group_size: int, restart: frozenset[RunSpec] = frozenset()
) -> tuple[list[RunOutcome], list[tuple[str, list[RunSpec], list[int]]]]:
    """Skipped runs, and the processes to launch as (action, runs, seeds of ``--seeds``).

    Finished runs are skipped. An unfinished member of a group resumes with the seeds its
    ``config.json`` records, in that order, while the group checkpoint is there (its other
    members come along even when outside ``specs``); otherwise its unfinished members start
    again as a group. New runs of one (task, variant) are grouped ``group_size`` at a time
    (``0``: all), ``1`` being one process per run. The runs of ``restart`` count as new.
    """
    skipped: list[RunOutcome] = []
    procs: list[tuple[str, list[RunSpec], list[int]]] = []
    resumed: set[RunSpec] = set()
    cells: dict[tuple[str, str], list[RunSpec]] = {}
    for spec in specs:
        state = "new" if spec in restart else run_state(spec.run_dir(root))
        if state == "done":
            skipped.append(RunOutcome(spec, "skip"))
        elif state == "new":
            cells.setdefault((spec.task, spec.variant), []).append(spec)
        elif spec not in resumed:
            group = recorded_group(spec.run_dir(root))
            if group is None:
                procs.append(("resume", [spec], [spec.seed]))
                resumed.add(spec)
                continue
            members = [dataclasses.replace(spec, seed=s) for s in group]
            todo = [m for m in members if run_state(m.run_dir(root)) != "done"]
            first = members[0].run_dir(root)
            seeds = list(group) if (first / CHECKPOINT).exists() else [m.seed for m in todo]
            procs.append(("resume", todo, seeds))
            resumed.update(todo)
    for cell in cells.values():
        fresh = [s for s in cell if s not in resumed]
        procs += [("run", chunk, [s.seed for s in chunk]) for chunk in _chunks(fresh, group_size)]
    return skipped, procs


def plan(
    specs: Sequence[RunSpec],
    root: Path,
    base_cmd: Sequence[str],
    threads: int,
    extra: Sequence[str] = (),
    group_size: int = 0,
    restart: frozenset[RunSpec] = frozenset(),
) -> tuple[list[RunOutcome], list[Job]]:
    """Every run's outcome record, and the processes to launch with their commands.

    A run whose ``result.json`` exists is skipped (its status is taken from that file); an
    unfinished one gets ``--resume``; a process with a run of ``restart`` (made with other
    settings, ``--overwrite``) gets ``--overwrite``; see :func:`_processes` for the grouping.
    """
    extra_threads = _threads_in(extra)
    n_threads = extra_threads if extra_threads is not None else threads
    skipped, procs = _processes(specs, root, group_size, restart)
    for run in skipped:
        run.result = read_json(run.spec.run_dir(root) / "result.json")
        if run.result is None:
            run.status, run.note = "unknown", "result.json unreadable; delete it to rerun"
        else:
            run.status = str(run.result.get("status", "unknown"))
    jobs = []
    for action, members, seeds in procs:
        spec = members[0]
        cmd = [*base_cmd, *spec.train_args(), "--logdir", str(root)]
        log = spec.log_path(root)
        if len(seeds) > 1:
            at = cmd.index("--seed")
            cmd[at : at + 2] = ["--seeds", *map(str, seeds)]
            log = log.with_name(f"{spec.task}_{spec.variant}_seeds{'-'.join(map(str, seeds))}.log")
        if extra_threads is None:
            cmd += ["--threads", str(threads)]
        if any(m in restart for m in members):
            cmd.append("--overwrite")
        elif action == "resume":
            cmd.append("--resume")
        cmd += list(extra)
        runs = [RunOutcome(m, action) for m in members]
        jobs.append(Job(runs, action, cmd, log, n_threads))
    records = {r.spec: r for r in skipped} | {r.spec: r for j in jobs for r in j.runs}
    ordered = [records.pop(s) for s in specs if s in records]
    return ordered + list(records.values()), jobs


def classify(job: Job, rc: int, duration_s: float, root: Path) -> None:
    """Record the outcome of a finished process on each of its runs.

    A run's status is its ``result.json``'s when the process wrote one; otherwise the
    exit code says why it failed.
    """
    job.rc = rc
    job.duration_s = duration_s
    if rc == EXIT_USAGE:
        why = "bad input (exit 2)"
    elif rc < 0:
        why = f"killed by signal {-rc}"
    elif rc in (EXIT_OK, EXIT_DIVERGED):
        why = f"exit {rc} but no result.json"
    else:
        why = f"crashed (exit {rc})"
    for run in job.runs:
        run.result = None if rc == EXIT_USAGE else read_json(run.spec.run_dir(root) / "result.json")
        if run.result is None:
            run.status, run.note = "failed", why
        else:
            run.status = str(run.result.get("status", "finished"))
            run.note = "NaN (exit 3)" if run.status == "diverged" else ""


def _fmt_duration(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    s = round(seconds)
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"


def _fmt_return(run: RunOutcome) -> str:
    value = (run.result or {}).get("final_return_mean")
    return f"{value:.1f}" if isinstance(value, (int, float)) else "-"


def _fmt_step(run: RunOutcome) -> str:
    value = (run.result or {}).get("final_env_step")
    return str(value) if value is not None else "-"


def status_lines(job: Job, index: int, total: int) -> list[str]:
    """Live status of a finished process: one line per run, numbered from ``index``."""
    width = len(str(total))
    lines = []
    for i, run in enumerate(job.runs):
        line = (
            f"[{index + i:>{width}}/{total}] {run.spec.task} {run.spec.variant} "
            f"seed {run.spec.seed}: {run.status}  final {_fmt_return(run)} "
            f"@ {_fmt_step(run)}  ({_fmt_duration(job.duration_s)})"
        )
        if run.status == "failed":
            line += f"  {run.note}; log: {job.log}"
        elif run.note:
            line += f"  {run.note}"
        lines.append(line)
    return lines


def summary_table(runs: Sequence[RunOutcome], jobs: Sequence[Job]) -> str:
    """Plain-text table of all runs of the sweep plus the per-status counts."""
    time_of = {id(r): j.duration_s for j in jobs for r in j.runs}
    header = ["task", "variant", "seed", "action", "status", "final", "env_step", "time"]
    rows = [
        [
            r.spec.task,
            r.spec.variant,
            str(r.spec.seed),
            r.action,
            r.status,
            _fmt_return(r),
            _fmt_step(r),
            _fmt_duration(time_of.get(id(r))),
        ]
        for r in runs
    ]
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in [header, *rows]]
    lines.insert(1, "  ".join("-" * w for w in widths))
    counts: dict[str, int] = {}
    for r in runs:
        counts[r.status] = counts.get(r.status, 0) + 1
    skipped = sum(r.action == "skip" for r in runs)
    parts = ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
    lines.append(f"{len(runs)} runs: {parts} ({skipped} skipped as already ended)")
    return "\n".join(lines)


def _open_log(job: Job) -> TextIO:
    job.log.parent.mkdir(parents=True, exist_ok=True)
    fh = open(job.log, "a", buffering=1)  # noqa: SIM115 - closed by the caller
    stamp = time.strftime("%Y-%m-%d %H:%M:%S")
    fh.write(f"# sweep.py {stamp} {job.action}: {shlex.join(job.cmd)}\n")
    return fh


def run_local(
    jobs: Sequence[Job],
    n_parallel: int,
    root: Path,
    on_done: Callable[[Job], None],
    poll_s: float = 0.1,
) -> None:
    """Run ``jobs`` as subprocesses, at most ``n_parallel`` at a time.

    Each process writes to its own log file; ``on_done`` is called as each
    one ends. On KeyboardInterrupt the running processes are terminated.
    """
    import subprocess

    pending = list(jobs)
    running: list[tuple[Job, subprocess.Popen[bytes], TextIO, float]] = []
    try:
        while pending or running:
            while pending and len(running) < n_parallel:
                job = pending.pop(0)
                fh = _open_log(job)
                proc = subprocess.Popen(
                    job.cmd,
                    stdout=fh,
                    stderr=subprocess.STDOUT,
                    stdin=subprocess.DEVNULL,
                )
                running.append((job, proc, fh, time.monotonic()))
            still = []
            for job, proc, fh, t0 in running:
                rc = proc.poll()
                if rc is None:
                    still.append((job, proc, fh, t0))
                    continue
                fh.close()
                classify(job, rc, time.monotonic() - t0, root)
                on_done(job)
            running = still
            if running:
                time.sleep(poll_s)
    except KeyboardInterrupt:
        for _job, proc, _fh, _ in running:
            proc.terminate()
        for job, proc, fh, t0 in running:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            fh.close()
            classify(job, proc.returncode, time.monotonic() - t0, root)
            for run in job.runs:
                run.note = "interrupted"
        raise


def _make_ray_runner() -> Callable[..., tuple[int, float]]:
    """The function a Ray task runs; built in a closure so that Ray pickles it
    by value (workers need not import this module)."""

    def run_subprocess(cmd: list[str], log: str, cwd: str, header: str) -> tuple[int, float]:
        import os as _os
        import subprocess as _sp
        import time as _time

        _os.makedirs(_os.path.dirname(log), exist_ok=True)
        t0 = _time.monotonic()
        with open(log, "a", buffering=1) as fh:
            fh.write(header)
            proc = _sp.run(
                cmd,
                check=False,
                stdout=fh,
                stderr=_sp.STDOUT,
                stdin=_sp.DEVNULL,
                cwd=cwd,
            )
        return proc.returncode, _time.monotonic() - t0

    return run_subprocess


def run_ray(
    jobs: Sequence[Job],
    root: Path,
    on_done: Callable[[Job], None],
    address: str | None = None,
    gpus_per_run: float = 0.0,
) -> None:
    """Submit each job as a Ray task running the same command as a subprocess.

    ``address`` ``None`` starts a local Ray instance with ``os.cpu_count()``
    CPUs (at least the largest ``--threads``); otherwise it connects to a
    running cluster (e.g. ``auto`` or ``ray://host:10001``). Each task asks
    for ``num_cpus`` = the run's threads and ``num_gpus`` = ``gpus_per_run``.
    A shared filesystem is assumed: ``root`` is an absolute path and the
    command is the same on every node.
    """
    import ray

    max_threads = max((j.threads for j in jobs), default=1)
    init_kwargs: dict[str, Any] = {
        "include_dashboard": False,
        "log_to_driver": False,
        "ignore_reinit_error": True,
    }
    if address is None:
        init_kwargs["num_cpus"] = max(os.cpu_count() or 1, max_threads)
        init_kwargs["object_store_memory"] = 100 * 1024**2
    else:
        init_kwargs["address"] = address
    ray.init(**init_kwargs)
    try:
        remote = ray.remote(_make_ray_runner())
        cwd = os.getcwd()
        refs = {}
        for job in jobs:
            opts: dict[str, Any] = {"num_cpus": job.threads, "max_retries": 0}
            if gpus_per_run:
                opts["num_gpus"] = gpus_per_run
            stamp = time.strftime("%Y-%m-%d %H:%M:%S")
            header = f"# sweep.py {stamp} {job.action} (ray): {shlex.join(job.cmd)}\n"
            ref = remote.options(**opts).remote(job.cmd, str(job.log), cwd, header)
            refs[ref] = (job, time.monotonic())
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1)
            job, t0 = refs.pop(done[0])
            try:
                rc, duration = ray.get(done[0])
            except Exception as exc:  # noqa: BLE001 - a lost worker is a failed run
                classify(job, 1, time.monotonic() - t0, root)
                for run in job.runs:
                    if run.failed:
                        run.note = f"ray task error: {type(exc).__name__}: {exc}"[:300]
            else:
                classify(job, rc, duration, root)
            on_done(job)
    finally:
        ray.shutdown()


def build_parser() -> argparse.ArgumentParser:
    """Argument parser of the sweep (arguments after ``--`` are passed to each run)."""
    cores = os.cpu_count() or 1
    p = OneLineParser(
        prog="run_all.sh",
        description="Run the paper's grid (Fig. 1/Table 2) or the Ant-v4 ablation "
        "(Fig. 2) with mujoco_sac.py. Arguments after '--' go to every run.",
    )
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
    return p


def split_passthrough(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Split ``argv`` at the first ``--`` into (sweep arguments, training arguments)."""
    argv = list(argv)
    if "--" in argv:
        i = argv.index("--")
        return argv[:i], argv[i + 1 :]
    return argv, []


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns the process exit code."""
    own, extra = split_passthrough(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(own)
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
    if args.ray_address and not args.ray:
        args.ray = True
    try:
        _threads_in(extra)
    except ValueError:
        parser.error("--threads after '--' needs an integer")
    cores = os.cpu_count() or 1
    threads = args.threads if args.threads is not None else max(1, cores // args.jobs)
    if threads < 1:
        parser.error("--threads must be >= 1")

    root = Path(args.logdir).resolve()
    specs = expand_grid(
        args.tasks, args.dists, args.seeds, args.ablation, args.ablations, not args.no_baseline
    )
    precision, extra = _resolve_precision(extra, threads, parser)
    if precision != "fp32":
        specs = [dataclasses.replace(s, precision=precision) for s in specs]
    base = train_command(args.train_cmd)
    runs, jobs = plan(specs, root, base, threads, extra, args.group_size)
    refusal = _preflight(runs, root, extra, args.overwrite)
    if isinstance(refusal, str):
        print(refusal, file=sys.stderr, flush=True)
        return EXIT_USAGE
    if refusal:
        runs, jobs = plan(specs, root, base, threads, extra, args.group_size, refusal)
    n_skip = sum(r.action == "skip" for r in runs)
    n_resume = sum(r.action == "resume" for r in runs)
    mode = (
        f"ray ({args.ray_address or 'local'})"
        if args.ray
        else f"local, {min(args.jobs, max(1, len(jobs)))} at a time"
    )
    print(
        f"sweep: {len(runs)} runs in {root}: {n_skip} already ended (skipped), "
        f"{n_resume} to resume, {len(runs) - n_skip - n_resume} new; "
        f"{len(jobs)} processes, {mode}; "
        f"--threads {jobs[0].threads if jobs else threads} per process",
        flush=True,
    )

    if args.dry_run:
        for run in runs:
            if run.action == "skip":
                print(f"# skip {run.spec.name}: {run.status} {run.note}".rstrip())
        for job in jobs:
            print(shlex.join(job.cmd))
        return EXIT_OK

    if args.ray:
        try:
            import ray  # noqa: F401
        except ImportError:
            print(
                "sweep: --ray needs the 'ray' package (pip install ray)",
                file=sys.stderr,
            )
            return EXIT_USAGE

    counter = [1]
    n_todo = len(runs) - n_skip

    def on_done(job: Job) -> None:
        for line in status_lines(job, counter[0], n_todo):
            print(line, flush=True)
        counter[0] += len(job.runs)

    interrupted = False
    try:
        if args.ray:
            run_ray(jobs, root, on_done, args.ray_address, args.gpus_per_run)
        else:
            run_local(jobs, args.jobs, root, on_done)
    except KeyboardInterrupt:
        interrupted = True
        print("sweep: interrupted", file=sys.stderr)

    print()
    print(summary_table(runs, jobs))
    _write_summary(runs, jobs, root)
    if interrupted:
        return EXIT_INTERRUPTED
    log_of = {id(r): j.log for j in jobs for r in j.runs}
    failed = [r for r in runs if r.failed]
    if failed:
        print(f"sweep: {len(failed)} run(s) failed:", file=sys.stderr)
        for r in failed:
            print(f"  {r.spec.name}: {r.note} (log: {log_of[id(r)]})", file=sys.stderr)
        return 1
    return EXIT_OK


def _preflight(
    runs: Sequence[RunOutcome], root: Path, extra: Sequence[str], overwrite: bool
) -> str | frozenset[RunSpec]:
    """:mod:`harness.preflight` before anything starts: the refusal text (a run another
    process holds; runs made with other settings, unless ``overwrite``), or the runs to start
    again with ``--overwrite``."""
    locked = preflight.held([r.spec.run_dir(root) for r in runs])
    if locked:
        return f"sweep: error: {locked[0]}" + (
            f" (and {len(locked) - 1} more runs)" if len(locked) > 1 else ""
        )
    on_disk = [
        preflight.Planned(
            r.spec.name,
            r.spec.run_dir(root),
            [*r.spec.train_args(), "--logdir", str(root), *extra],
            r.action == "skip",
        )
        for r in runs
        if r.action in ("skip", "resume")
    ]
    lines = preflight.conflicts(on_disk)
    if not lines:
        return frozenset()
    names = {line.split(":", 1)[0] for line in lines}
    if overwrite:
        return frozenset(r.spec for r in runs if r.spec.name in names)
    return "\n".join(
        [
            f"sweep: error: {len(lines)} runs in {root} were made with other settings "
            "(a run's settings are fixed once it starts):",
            *(f"  {line}" for line in lines),
            "  nothing started: pass --overwrite to start these runs again, choose another "
            "--logdir, or, where a finished run kept its buffer, continue it to the longer "
            "horizon with mujoco_sac.py --resume",
        ]
    )


def _write_summary(runs: Sequence[RunOutcome], jobs: Sequence[Job], root: Path) -> None:
    """Write ``{root}/logs/sweep_summary.json``: one record per run of this sweep, with the
    return code, duration, log and command of the process that ran it (``null`` if skipped)."""
    job_of = {id(r): j for j in jobs for r in j.runs}
    records = []
    for r in runs:
        job = job_of.get(id(r))
        records.append(
            {
                "task": r.spec.task,
                "variant": r.spec.variant,
                "seed": r.spec.seed,
                "action": r.action,
                "status": r.status,
                "returncode": job.rc if job else None,
                "duration_s": job.duration_s if job else None,
                "note": r.note,
                "log": str(job.log) if job else None,
                "command": job.cmd if job else None,
                "group": [g.spec.seed for g in job.runs] if job and len(job.runs) > 1 else None,
                "final_return_mean": (r.result or {}).get("final_return_mean"),
                "final_env_step": (r.result or {}).get("final_env_step"),
            }
        )
    path = root / "logs" / "sweep_summary.json"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(records, indent=2) + "\n")
    except OSError as exc:
        print(f"sweep: could not write {path}: {exc}", file=sys.stderr)


if __name__ == "__main__":
    try:
        sys.exit(main())
    except BrokenPipeError:  # e.g. `--dry-run | head`
        sys.stdout = None  # type: ignore[assignment]
        sys.exit(EXIT_OK)
