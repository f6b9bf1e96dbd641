"""Loading a run tree: ``{root}/{task}/{variant}/seed_{n}/`` as ``mujoco_sac.py`` writes it.

Reads ``progress.csv`` (the columns :data:`REQUIRED_COLUMNS`), ``result.json`` where a run
has ended and ``config.json`` where present. Problems with the data (missing, partial,
malformed runs) produce a :class:`PlotWarning`, and the run is left out or used as far as it
goes: the analysis never fails because of the data.
"""

from __future__ import annotations

import csv
import math
import re
import warnings
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

import paper_results as paper
from harness.io import json_object

#: The columns the analysis needs.
REQUIRED_COLUMNS = ("env_step", "test_return_mean")
#: Top-level directories of the root that are not tasks.
NON_TASK_DIRS = frozenset({"figures", "logs"})


class PlotWarning(UserWarning):
    """A problem with the data under the root: reported, then worked around."""


def warn(message: str) -> None:
    """Emit a :class:`PlotWarning`."""
    warnings.warn(message, PlotWarning, stacklevel=2)


@dataclass
class Run:
    """One seed of one variant on one task, as read from its directory."""

    task: str
    variant: str
    seed: int
    path: Path
    env_step: np.ndarray
    test_return: np.ndarray
    status: str = "unfinished"
    result: dict[str, Any] | None = None
    config: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        """``task/variant/seed_n``, as warnings name a run."""
        return f"{self.task}/{self.variant}/seed_{self.seed}"

    @property
    def horizon(self) -> int:
        """The env steps the run was launched for (``config.json``'s ``total_steps``), else
        the env step of its last evaluation."""
        total = self.config.get("total_steps")
        return int(total) if isinstance(total, int) and total > 0 else self.final_step

    @property
    def snapshot_resumes(self) -> list[dict[str, Any]]:
        """``result.json``'s ``snapshot_resumes``: each resume from a committed snapshot
        (``env_step``, ``buffer_size`` after the refill, ``precision``); empty where none."""
        entries = (self.result or {}).get("snapshot_resumes") or []
        return [e for e in entries if isinstance(e, dict) and isinstance(e.get("env_step"), int)]

    def cut(self, horizon: int, status: str) -> Run:
        """This run's evaluations up to ``horizon`` env steps, under ``status`` (Fig. 2's
        baseline: a 10⁶ run's first 10⁵ steps). The run itself if it ends there already."""
        keep = self.env_step <= horizon
        if keep.all() or not keep.any():
            return self
        return replace(
            self, env_step=self.env_step[keep], test_return=self.test_return[keep], status=status
        )

    @property
    def final_step(self) -> int:
        """env_step of the last evaluation."""
        return int(self.env_step[-1])

    @property
    def final_return(self) -> float:
        """test_return_mean of the last evaluation ("final return", Table 2)."""
        return float(self.test_return[-1])


class MalformedCSV(ValueError):
    """``progress.csv`` cannot be used."""


class NoEvaluations(MalformedCSV):
    """``progress.csv`` has a header but no evaluation rows yet."""


def load_progress(path: Path) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Read ``env_step`` and ``test_return_mean`` from a ``progress.csv``.

    Returns ``(env_step, test_return, notes)``, sorted by env_step. Tolerated,
    with a note: a truncated last line (a run killed while writing), rows with
    a non-finite return, and repeated env_steps (a resumed run; the last row
    wins). Anything else wrong raises :class:`MalformedCSV`.
    """
    notes: list[str] = []
    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise MalformedCSV(f"cannot read: {exc}") from exc
    if not rows:
        raise MalformedCSV("empty file")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise MalformedCSV(f"header lacks {', '.join(missing)}")
    i_step, i_ret = header.index("env_step"), header.index("test_return_mean")
    data = [r for r in rows[1:] if any(c.strip() for c in r)]
    n_headers = sum([c.strip() for c in r] == header for r in data)
    if n_headers:
        data = [r for r in data if [c.strip() for c in r] != header]
        notes.append(f"skipped {n_headers} repeated header line(s)")
    by_step: dict[int, float] = {}
    dropped_nonfinite = 0
    for k, row in enumerate(data):
        last = k == len(data) - 1
        try:
            if len(row) != len(header):
                raise ValueError(f"{len(row)} fields, header has {len(header)}")
            step_f = float(row[i_step])
            ret = float(row[i_ret])
            if not math.isfinite(step_f) or step_f != int(step_f):
                raise ValueError(f"env_step {row[i_step]!r}")
        except ValueError as exc:
            if last and k > 0:
                notes.append(f"dropped a truncated last row ({exc})")
                continue
            raise MalformedCSV(f"data row {k + 1}: {exc}") from exc
        if not math.isfinite(ret):
            dropped_nonfinite += 1
            continue
        step = int(step_f)
        if step in by_step:
            notes.append(f"repeated env_step {step} (resumed run?): kept the last row")
        by_step[step] = ret
    if dropped_nonfinite:
        notes.append(f"dropped {dropped_nonfinite} row(s) with a non-finite test return")
    if not by_step:
        if not data:
            raise NoEvaluations("no evaluation rows yet")
        raise MalformedCSV("no usable data rows")
    steps = np.array(sorted(by_step), dtype=np.int64)
    returns = np.array([by_step[int(s)] for s in steps], dtype=float)
    return steps, returns, notes


def discover_runs(root: Path) -> list[Run]:
    """Load every ``{root}/{task}/{variant}/seed_{n}/progress.csv``.

    Runs without a usable ``progress.csv`` are left out with a warning; runs
    without ``result.json`` are kept (status ``unfinished``) with a warning.
    """
    runs: list[Run] = []
    if not root.is_dir():
        warn(f"root {root} does not exist or is not a directory: nothing to plot")
        return runs
    for task_dir in sorted(p for p in root.iterdir() if p.is_dir()):
        if task_dir.name in NON_TASK_DIRS or task_dir.name.startswith((".", "_")):
            continue
        for var_dir in sorted(p for p in task_dir.iterdir() if p.is_dir()):
            for seed_dir in sorted(p for p in var_dir.iterdir() if p.is_dir()):
                m = re.fullmatch(r"seed_(\d+)", seed_dir.name)
                if not m:
                    continue
                run = _load_run(task_dir.name, var_dir.name, int(m.group(1)), seed_dir)
                if run is not None:
                    runs.append(run)
    if not runs:
        warn(f"no runs with a usable progress.csv under {root}")
    return runs


def _load_run(task: str, variant: str, seed: int, run_dir: Path) -> Run | None:
    name = f"{task}/{variant}/seed_{seed}"
    csv_path = run_dir / "progress.csv"
    if not csv_path.is_file():
        warn(f"{name}: no progress.csv (not started?): left out")
        return None
    try:
        steps, returns, notes = load_progress(csv_path)
    except NoEvaluations:
        warn(f"{name}: progress.csv has no evaluations yet (crashed or just started): left out")
        return None
    except MalformedCSV as exc:
        warn(f"{name}: malformed progress.csv ({exc}): left out")
        return None
    for note in notes:
        warn(f"{name}: {note}")
    result = json_object(run_dir / "result.json")
    if result is None:
        status = "unfinished"
        if (run_dir / "result.json").exists():
            warn(f"{name}: unreadable result.json: treated as unfinished")
        warn(f"{name}: unfinished (no result.json): used up to env_step {int(steps[-1])}")
    else:
        status = str(result.get("status", "unknown"))
    config = json_object(run_dir / "config.json") or {}
    return Run(task, variant, seed, run_dir, steps, returns, status, result, config)


def group_runs(runs: Iterable[Run]) -> dict[str, dict[str, list[Run]]]:
    """``{task: {variant: [runs sorted by seed]}}``."""
    out: dict[str, dict[str, list[Run]]] = {}
    for r in runs:
        out.setdefault(r.task, {}).setdefault(r.variant, []).append(r)
    for variants in out.values():
        for lst in variants.values():
            lst.sort(key=lambda r: r.seed)
    return out


def ordered_tasks(tasks: Iterable[str]) -> list[str]:
    """The paper's tasks in the paper's order, then any others alphabetically."""
    tasks = set(tasks)
    return [t for t in paper.TASKS if t in tasks] + sorted(tasks - set(paper.TASKS))


# --------------------------------------------------------------------- statistics
