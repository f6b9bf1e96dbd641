"""What a sweep launches: which runs are skipped, resumed or started, grouped into trainer
processes, and each process's command.

The trainer is ``python mujoco_sac.py`` (the interpreter running the sweep); ``--train-cmd``
or ``$SAC_TRAIN_CMD`` replace it. Each process runs in its own working directory
(:attr:`harness.sweep.jobs.Job.workdir`), so a relative file in the trainer command is
anchored to the sweep's working directory.
"""

from __future__ import annotations

import dataclasses
import os
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

from harness.io import CHECKPOINT, json_object
from harness.sweep.grid import RunSpec
from harness.sweep.jobs import Job, RunOutcome, recorded_group, run_state

REPO_ROOT = Path(__file__).resolve().parents[2]
TRAIN_CMD_ENV = "SAC_TRAIN_CMD"

Process = tuple[str, list[RunSpec], list[int]]
"""A process to launch: its action (``run`` or ``resume``), its runs, the seeds it trains."""


def _anchored(tokens: list[str]) -> list[str]:
    """``tokens`` with each relative path of an existing file made absolute, the first
    token aside when it has no ``/`` (the shell finds that one on ``$PATH``)."""
    out = []
    for i, token in enumerate(tokens):
        bare = i == 0 and "/" not in token
        path = Path(token)
        local = not bare and not token.startswith("-") and not path.is_absolute()
        out.append(str(path.resolve()) if local and path.is_file() else token)
    return out


def train_command(cli_value: str | None = None) -> list[str]:
    """Base trainer command: ``--train-cmd``, else ``$SAC_TRAIN_CMD``, else
    ``<this python> mujoco_sac.py``; its relative files anchored (:func:`_anchored`)."""
    value = cli_value or os.environ.get(TRAIN_CMD_ENV)
    if value:
        return _anchored(shlex.split(value))
    return [sys.executable, str(REPO_ROOT / "mujoco_sac.py")]


def value_in(extra: Sequence[str], flag: str) -> str | None:
    """The value of ``flag`` in pass-through arguments (the last one), if any."""
    value = None
    for i, arg in enumerate(extra):
        if arg == flag and i + 1 < len(extra):
            value = extra[i + 1]
        elif arg.startswith(flag + "="):
            value = arg.split("=", 1)[1]
    return value


def threads_in(extra: Sequence[str]) -> int | None:
    """The ``--threads K`` value in pass-through arguments, if any."""
    value = value_in(extra, "--threads")
    return None if value is None else int(value)


def _chunks(items: Sequence[RunSpec], size: int) -> list[list[RunSpec]]:
    """``items`` in consecutive chunks of ``size`` (``0``: one chunk)."""
    size = size or len(items)
    return [list(items[i : i + size]) for i in range(0, len(items), size)]


def _resumed(spec: RunSpec, root: Path) -> Process:
    """The process that resumes the unfinished ``spec``: alone, or its recorded group (the
    whole group while its checkpoint is there, else its unfinished members)."""
    group = recorded_group(spec.run_dir(root))
    if group is None:
        return "resume", [spec], [spec.seed]
    members = [dataclasses.replace(spec, seed=s) for s in group]
    todo = [m for m in members if run_state(m.run_dir(root)) != "done"]
    first = members[0].run_dir(root)
    seeds = list(group) if (first / CHECKPOINT).exists() else [m.seed for m in todo]
    return "resume", todo, seeds


def _processes(
    specs: Sequence[RunSpec], root: Path, group_size: int, restart: frozenset[RunSpec] = frozenset()
) -> tuple[list[RunOutcome], list[Process]]:
    """Skipped runs, and the processes to launch as (action, runs, seeds of ``--seeds``).

    Finished runs are skipped. An unfinished member of a group resumes with the seeds its
    ``config.json`` records, in that order, while the group checkpoint is there (its other
    members come along even when outside ``specs``); otherwise its unfinished members start
    again as a group. New runs of one (task, variant) are grouped ``group_size`` at a time
    (``0``: all), ``1`` being one process per run. The runs of ``restart`` count as new.
    """
    skipped: list[RunOutcome] = []
    procs: list[Process] = []
    resumed: set[RunSpec] = set()
    cells: dict[tuple[str, str], list[RunSpec]] = {}
    for spec in specs:
        state = "new" if spec in restart else run_state(spec.run_dir(root))
        if state == "done":
            skipped.append(RunOutcome(spec, "skip"))
        elif state == "new":
            cells.setdefault((spec.task, spec.variant), []).append(spec)
        elif spec not in resumed:
            procs.append(_resumed(spec, root))
            resumed.update(procs[-1][1])
    for cell in cells.values():
        fresh = [s for s in cell if s not in resumed]
        procs += [("run", chunk, [s.seed for s in chunk]) for chunk in _chunks(fresh, group_size)]
    return skipped, procs


def _read_skipped(skipped: Sequence[RunOutcome], root: Path) -> None:
    """Each skipped run's status, from its ``result.json``."""
    for run in skipped:
        run.result = json_object(run.spec.run_dir(root) / "result.json")
        if run.result is None:
            run.status, run.note = "unknown", "result.json unreadable; delete it to rerun"
        else:
            run.status = str(run.result.get("status", "unknown"))


def _job(
    proc: Process,
    root: Path,
    base_cmd: Sequence[str],
    threads: int,
    extra: Sequence[str],
    restart: frozenset[RunSpec],
) -> Job:
    """The :class:`Job` of one process: its command and its log."""
    action, members, seeds = proc
    spec = members[0]
    cmd = [*base_cmd, *spec.train_args(), "--logdir", str(root)]
    log = spec.log_path(root)
    if len(seeds) > 1:
        at = cmd.index("--seed")
        cmd[at : at + 2] = ["--seeds", *map(str, seeds)]
        log = log.with_name(f"{spec.task}_{spec.variant}_seeds{'-'.join(map(str, seeds))}.log")
    own_threads = threads_in(extra)
    if own_threads is None:
        cmd += ["--threads", str(threads)]
    if any(m in restart for m in members):
        cmd.append("--overwrite")
    elif action == "resume":
        cmd.append("--resume")
    cmd += list(extra)
    runs = [RunOutcome(m, action) for m in members]
    home = dataclasses.replace(spec, seed=seeds[0]).run_dir(root)
    return Job(runs, action, cmd, log, threads if own_threads is None else own_threads, home)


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
    skipped, procs = _processes(specs, root, group_size, restart)
    _read_skipped(skipped, root)
    jobs = [_job(p, root, base_cmd, threads, extra, restart) for p in procs]
    records = {r.spec: r for r in skipped} | {r.spec: r for j in jobs for r in j.runs}
    ordered = [records.pop(s) for s in specs if s in records]
    return ordered + list(records.values()), jobs
