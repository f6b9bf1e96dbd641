"""A run directory's state, the records of runs and trainer processes, and their outcome.

A run directory is ``done`` (``result.json``), ``unfinished`` (``config.json`` but no
``result.json``: crashed or interrupted) or ``new``. A finished process's exit code
(:mod:`harness.exits`) and each run's ``result.json`` give the run's status.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.exits import EXIT_DIVERGED, EXIT_OK, EXIT_USAGE
from harness.io import json_object
from harness.sweep.grid import RunSpec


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
    seeds = (json_object(run_dir / "config.json") or {}).get("group")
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
    home: Path
    """The run directory the trainer keeps MuJoCo's warnings in: its first seed's."""
    duration_s: float | None = None
    rc: int | None = None

    @property
    def name(self) -> str:
        """``task/variant/seed_n`` or ``task/variant/seeds_a,b,…``."""
        spec = self.runs[0].spec
        seeds = ",".join(str(r.spec.seed) for r in self.runs)
        kind = "seed" if len(self.runs) == 1 else "seeds"
        return f"{spec.task}/{spec.variant}/{kind}_{seeds}"

    @property
    def workdir(self) -> Path:
        """The process's own working directory, beside its log and named as it
        (``logs/Hopper-v4_beta_omt_seeds0-1/``): what a trainer writes into its working
        directory (MuJoCo's ``MUJOCO_LOG.TXT``) is never another process's."""
        return self.log.with_name(self.log.name.removesuffix(".log"))


def _failure(rc: int) -> str:
    """Why a run without a ``result.json`` failed, from its process's exit code."""
    if rc == EXIT_USAGE:
        return "bad input (exit 2)"
    if rc < 0:
        return f"killed by signal {-rc}"
    if rc in (EXIT_OK, EXIT_DIVERGED):
        return f"exit {rc} but no result.json"
    return f"crashed (exit {rc})"


def classify(job: Job, rc: int, duration_s: float, root: Path) -> None:
    """Record the outcome of a finished process on each of its runs.

    A run's status is its ``result.json``'s when the process wrote one; otherwise the
    exit code says why it failed.
    """
    job.rc = rc
    job.duration_s = duration_s
    why = _failure(rc)
    for run in job.runs:
        result = run.spec.run_dir(root) / "result.json"
        run.result = None if rc == EXIT_USAGE else json_object(result)
        if run.result is None:
            run.status, run.note = "failed", why
        else:
            run.status = str(run.result.get("status", "finished"))
            run.note = "NaN (exit 3)" if run.status == "diverged" else ""
