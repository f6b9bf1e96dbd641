"""Where a campaign's groups stand: ``python -m campaign status ROOT``.

``ROOT`` is a campaign's folder (``results/ant1m``: its manifest names every group, started
or not) or any run root (a ``--logdir``, or a copy of committed runs). For each (task,
variant) group it prints the state, the env step reached, the last evaluation's mean return
over the members, the group's rate and its ETA, and, for a folder inside a git checkout,
whether its text files are committed. It reads only the files of the run directories (and,
for the committed column, git), so it works on a live tree as on a copy:

* ``not started``: no member has a ``config.json``;
* ``running``: unfinished, and a process holds the runs' lock (:mod:`harness.runlock`);
* ``stopped``: unfinished, and nobody holds them (the campaign or the run resumes it);
* ``finished`` / ``diverged``: every member has ended (``diverged (k/n)``: k did).

The rate is env steps per second of wall time over the last evaluations (at most
:data:`RATE_ROWS`, the warm-up excluded); the ETA divides what is left to ``--total-steps``
by it.
"""

from __future__ import annotations

import csv
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness import runlock
from harness.io import json_object

RATE_ROWS = 5


@dataclass
class GroupStatus:
    """One (task, variant) group's standing, read from its run directories."""

    name: str
    state: str
    step: int | None = None
    total: int | None = None
    last_return: float | None = None
    rate: float | None = None
    committed: str = ""

    @property
    def eta_s(self) -> float | None:
        if self.state in ("finished", "diverged") or not self.rate or self.step is None:
            return None
        return max(0, (self.total or 0) - self.step) / self.rate


def _rows(path: Path) -> list[dict[str, str]]:
    try:
        with open(path, newline="") as fh:
            return list(csv.DictReader(fh))
    except OSError:
        return []


def rate(rows: list[dict[str, str]], start_steps: int) -> float | None:
    """Env steps per wall second over the last :data:`RATE_ROWS` evaluations after the
    warm-up (``None`` before two of them)."""
    learning = [r for r in rows if int(r["env_step"]) > start_steps]
    recent = learning[-RATE_ROWS:]
    if len(recent) < 2:
        return None
    steps = int(recent[-1]["env_step"]) - int(recent[0]["env_step"])
    wall = float(recent[-1]["wall_time_s"]) - float(recent[0]["wall_time_s"])
    return steps / wall if wall > 0 else None


def group_status(name: str, run_dirs: list[Path]) -> GroupStatus:
    """The standing of the group whose members live in ``run_dirs``."""
    configs = [json_object(d / "config.json") for d in run_dirs]
    if not any(configs):
        return GroupStatus(name, "not started")
    results = [json_object(d / "result.json") for d in run_dirs]
    rows = [_rows(d / "progress.csv") for d in run_dirs]
    cfg = next(c for c in configs if c)
    steps = [int(r[-1]["env_step"]) for r in rows if r]
    lasts = [float(r[-1]["test_return_mean"]) for r in rows if r]
    status = GroupStatus(
        name,
        _state(run_dirs, results),
        step=min(steps) if steps else None,
        total=cfg.get("total_steps"),
        last_return=sum(lasts) / len(lasts) if lasts else None,
    )
    rates = [x for r in rows if (x := rate(r, int(cfg.get("start_steps", 0)))) is not None]
    status.rate = min(rates) if rates else None  # the group moves at its slowest member
    return status


def _state(run_dirs: list[Path], results: list[dict[str, Any] | None]) -> str:
    if all(results):
        diverged = sum(r.get("status") == "diverged" for r in results if r)
        return f"diverged ({diverged}/{len(results)})" if diverged else "finished"
    held = any(runlock.in_use(str(d)) for d in run_dirs)
    return "running" if held else "stopped"


def groups_under(runs: Path) -> dict[str, list[Path]]:
    """``task/variant`` -> its ``seed_*`` directories, for every group under ``runs``."""
    out: dict[str, list[Path]] = {}
    for d in sorted(runs.glob("*/*/seed_*")):
        if d.is_dir() and d.parent.parent.name != "logs":
            out.setdefault(f"{d.parent.parent.name}/{d.parent.name}", []).append(d)
    return out


def committed(repo: Path, run_dirs: list[Path]) -> str:
    """``yes`` (every text file committed as it is), ``at N`` (committed up to env step N,
    the tree is further), or ``no``."""
    first = run_dirs[0] / "progress.csv"
    try:
        rel = first.resolve().relative_to(repo)
    except ValueError:
        return ""
    shown = subprocess.run(
        ["git", "-C", str(repo), "show", f"HEAD:{rel}"], capture_output=True, text=True
    )
    if shown.returncode != 0:
        return "no"
    paths = [str(p) for d in run_dirs for p in d.glob("*") if p.suffix in (".json", ".csv")]
    dirty = subprocess.run(
        ["git", "-C", str(repo), "status", "--porcelain", "--", *paths],
        capture_output=True,
        text=True,
    ).stdout.strip()
    if not dirty:
        return "yes"
    lines = shown.stdout.strip().splitlines()
    return f"at {lines[-1].split(',')[0]}" if len(lines) > 1 else "no"


def _fmt_eta(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    hours = seconds / 3600
    return f"{hours / 24:.1f} d" if hours >= 48 else f"{hours:.1f} h"


def table(statuses: list[GroupStatus], with_commits: bool) -> str:
    """The status table (markdown-ish, fixed-width)."""
    head = ["group", "state", "env step", "last return", "steps/s", "ETA"]
    head += ["committed"] if with_commits else []
    lines = []
    for s in statuses:
        step = "-" if s.step is None else f"{s.step}/{s.total}"
        ret = "-" if s.last_return is None else f"{s.last_return:.1f}"
        row = [s.name, s.state, step, ret, "-" if s.rate is None else f"{s.rate:.2f}"]
        row += [_fmt_eta(s.eta_s)] + ([s.committed or "-"] if with_commits else [])
        lines.append(row)
    widths = [max(len(str(r[i])) for r in [head, *lines]) for i in range(len(head))]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join(fmt.format(*r).rstrip() for r in [head, *lines])
