"""A campaign's groups: one row per (task, variant) of its runs, its cost, the 10⁶ projection.

A campaign is a results folder, ``results/<name>/``, with its runs under ``runs/`` (``{task}/
{variant}/seed_{n}``) and, where the generic runner ran it, a manifest ``campaign.toml``
(:mod:`campaign.manifest`). For each group: the commit and CPU kind its ``config.json``
records, the wall time of the group (the longest member's, from ``result.json``), how many runs
ended and how, every run's final return with the env step it was taken at, their mean, and how
many times the group was launched (``config.json``'s ``launches``: more than one means it was
resumed; where ``result.json`` counts ``inexact_resumes``, "(exact)" or how many members'
resumes started new episodes). A group in flight shows "running" and the env step of its last
evaluation so far; a manifest's group with no run yet says "not started".

Order (:class:`Layout`): variant-major; variants in the order they first appear in the
manifest, tasks in the order of their last group in it (the order the campaign ran them last);
groups on disk but not in the manifest, or every group without one, follow in the paper's
order (``paper_results``).

The projection of a group to the paper's 10⁶ env steps (Sec. 4.2) uses its own learning-phase
rate: the median wall time per env step over its evaluation intervals after the first learning
epoch, evaluations included, of the seed with the most evaluations. It keeps evaluations at
their cost so far, which grows as episodes get longer: a rough figure beside
``benchmarks/throughput.py``'s. A group on more than one torch thread holds that many cores.
"""

from __future__ import annotations

import csv
import json
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import paper_results as paper
from campaign.manifest import MANIFEST
from harness.machine import describe_cpu

#: The project's VM: the cores its campaigns share (a group on one core takes half of it).
VM_CORES = 2


@dataclass(frozen=True)
class Layout:
    """A campaign's groups, in the order its tables list them (see the module docstring)."""

    name: str
    runs: Path
    tasks: tuple[str, ...]
    variants: tuple[str, ...]
    groups: tuple[tuple[str, str], ...]
    seeds: tuple[int, ...]
    planned: dict[str, int] = field(default_factory=dict)
    """Per variant, the ``--total-steps`` its manifest groups pass (the longest)."""

    @property
    def noun(self) -> str:
        """``grid`` where the groups are every task × variant of several of each, else
        ``campaign``."""
        full = len(self.groups) == len(self.tasks) * len(self.variants)
        return "grid" if full and len(self.tasks) > 1 and len(self.variants) > 1 else "campaign"

    def seed_dirs(self, task: str, variant: str) -> list[Path]:
        """The group's ``seed_{n}`` directories, by seed."""
        found = (self.runs / task / variant).glob("seed_*")
        dirs = [p for p in found if p.is_dir() and p.name[5:].isdigit()]
        return sorted(dirs, key=lambda p: int(p.name[5:]))


def _paper_order(names: set[str], known: tuple[str, ...]) -> list[str]:
    """``names`` in the order of ``known`` (the paper's), then the others alphabetically."""
    return sorted(names, key=lambda n: (known.index(n) if n in known else len(known), n))


def _on_disk(runs: Path) -> list[tuple[str, str]]:
    """``(task, variant)`` of every group with a ``seed_*`` directory under ``runs``."""
    if not runs.is_dir():
        return []
    return [
        (v.parent.name, v.name)
        for v in sorted(runs.glob("*/*"))
        if v.is_dir() and v.parent.name != "logs" and any(v.glob("seed_*"))
    ]


def _total_steps(flags: tuple[str, ...]) -> int | None:
    """The ``--total-steps`` of a group's flags (``1e6`` spellings too), if any."""
    for flag, value in zip(flags, flags[1:]):
        if flag == "--total-steps":
            return int(float(value))
    return None


def _manifest(folder: Path) -> tuple[list[tuple[str, str]], list[int], dict[str, int]]:
    """The manifest's ``(task, variant)`` groups in run order, its seeds and the horizons its
    groups pass per variant (none: empty)."""
    if not (folder / MANIFEST).is_file():
        return [], [], {}
    from campaign.manifest import load

    groups = load(folder / MANIFEST).groups
    seeds = sorted({s for g in groups for s in g.seeds})
    planned: dict[str, int] = {}
    for g in groups:
        steps = _total_steps(g.flags)
        if steps is not None:
            planned[g.variant] = max(steps, planned.get(g.variant, 0))
    return [(g.task, g.variant) for g in groups], seeds, planned


def layout(folder: Path, runs: Path | None = None) -> Layout:
    """The :class:`Layout` of the campaign in ``folder`` (runs: ``runs`` or ``folder/runs``)."""
    runs = runs if runs is not None else folder / "runs"
    planned, seeds, horizons = _manifest(folder)
    disk = _on_disk(runs)
    variants = list(dict.fromkeys(v for _, v in planned))
    variants += _paper_order({v for _, v in disk} - set(variants), paper.DISTS)
    last = {t: i for i, (t, _) in enumerate(planned)}
    tasks = sorted(last, key=last.__getitem__)
    tasks += _paper_order({t for t, _ in disk} - set(tasks), paper.TASKS)
    present = set(planned) | set(disk)
    groups = tuple((t, v) for v in variants for t in tasks if (t, v) in present)
    if not seeds:
        seeds = sorted({int(p.name[5:]) for t, v in disk for p in (runs / t / v).glob("seed_*")})
    return Layout(folder.name, runs, tuple(tasks), tuple(variants), groups, tuple(seeds), horizons)


def _json(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.exists() else None


def _rows(seed_dir: Path) -> list[dict[str, str]]:
    """The evaluation rows of a run's ``progress.csv`` as dicts (none: no file or no row)."""
    path = seed_dir / "progress.csv"
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _learning_rates(rows: list[tuple[int, float]]) -> list[float]:
    """Wall seconds per env step of each evaluation interval but the first learning epoch
    (the slowest in every group of the grid), skipping intervals of no steps."""
    pairs = list(zip(rows, rows[1:]))[1:]
    return [(t1 - t0) / (s1 - s0) for (s0, t0), (s1, t1) in pairs if s1 > s0]


def projected_hours(seed_dir: Path, horizon: int = paper.TOTAL_STEPS) -> float | None:
    """A group's wall time at ``horizon`` env steps, from its learning-phase rate.

    The rate is the median over evaluation intervals, after the first learning epoch, of wall
    time per env step (a pause or a busy hour lengthens one interval, not the median); the
    time to the first evaluation (the uniform-random warm-up) is kept as it was. ``None``
    where there is no interval after the first learning epoch (SAC-Normal's 1.5e4 runs).
    """
    rows = [
        (int(r["env_step"]), float(r["wall_time_s"]))
        for r in _rows(seed_dir)
        if r.get("wall_time_s")
    ]
    rates = _learning_rates(rows)
    if not rates:
        return None
    s0, t0 = rows[0]
    return (t0 + statistics.median(rates) * (horizon - s0)) / 3600


def longest(seeds: list[Path]) -> Path:
    """The seed directory with the most evaluations (a group shares one wall clock, but a
    seed that diverged early stops recording)."""
    return max(seeds, key=lambda s: len(_rows(s)))


def _fmt(value: float | None) -> str:
    return "none" if value is None else f"{value:.1f}"


def threads(cfg: dict[str, Any]) -> int:
    """The torch threads a run used (``config.json``; one where it does not say)."""
    return int(cfg.get("resolved_threads") or cfg.get("threads") or 1)


def horizon(seeds: list[Path]) -> int | None:
    """The env steps a group was launched for (``config.json``'s ``total_steps``)."""
    steps = [(_json(s / "config.json") or {}).get("total_steps") for s in seeds]
    steps = [s for s in steps if isinstance(s, int)]
    return max(steps) if steps else None


def group_row(lay: Layout, task: str, variant: str) -> str | None:
    """One table row, or ``None`` where the group has not started."""
    seeds = lay.seed_dirs(task, variant)
    configs = [_json(s / "config.json") for s in seeds]
    if not any(configs):
        return None
    results = [_json(s / "result.json") for s in seeds]
    cfg = next(c for c in configs if c)
    cpu = describe_cpu(cfg.get("machine", {}))
    if threads(cfg) > 1:
        cpu += f", {threads(cfg)} threads"
    ended = [r for r in results if r]
    wall = max((r["wall_time_s"] for r in ended), default=None)
    finals = [_fmt(r["final_return_mean"]) if r else "running" for r in results]
    values = [r["final_return_mean"] for r in ended if r["final_return_mean"] is not None]
    steps = sorted({r["final_env_step"] for r in ended})
    mean = ""
    if ended and len(ended) == len(results) and values:
        mean = _fmt(sum(values) / len(values)) + (" (steps differ)" if len(steps) > 1 else "")
    statuses = sorted({r["status"] for r in ended})
    reasons = [f"seed {r['seed']}: {r['reason']} at {r['last_step']}" for r in ended if r["reason"]]
    if ended:
        step = "/".join(str(s) for s in steps)
    else:
        rows = _rows(longest(seeds))
        statuses, step = ["running"], f"{rows[-1]['env_step']} so far" if rows else ""
    return (
        f"| {task} | {variant} | {cfg['git_commit'][:7]} | {cpu} | "
        f"{'' if wall is None else f'{wall / 3600:.2f} h'} | {len(ended)}/{len(seeds)} "
        f"{'/'.join(statuses)} | {', '.join(finals)} | {mean} | {step} | {'; '.join(reasons)} | "
        f"{launches(cfg, results)} |"
    )


def launches(cfg: dict[str, Any], results: list[dict[str, Any] | None]) -> str:
    """How many times the group was launched (``config.json``; blank where not recorded),
    and for a resumed group whose members have all ended with ``result.json`` files that
    count inexact resumes, how exact."""
    n = len(cfg.get("launches") or [])
    if n < 2 or not all(r and "inexact_resumes" in r for r in results):
        return str(n) if n else ""
    inexact = sum(1 for r in results if r and r["inexact_resumes"])
    return f"{n} (exact)" if not inexact else f"{n} ({inexact} inexact)"


@dataclass
class Costs:
    """The ended groups' wall hours and their 10⁶-step projections (``None``: not projectable),
    each with the torch threads the group ran on, keyed by (task, variant)."""

    variants: tuple[str, ...] = ()
    walls: dict[tuple[str, str], float] = field(default_factory=dict)
    projected: dict[tuple[str, str], float | None] = field(default_factory=dict)
    threads: dict[tuple[str, str], int] = field(default_factory=dict)

    def vm_hours(self) -> float:
        """The ended groups' core-hours over the VM's cores."""
        return sum(h * self.threads[k] for k, h in self.walls.items()) / VM_CORES

    def core_days(self) -> float:
        """The projected groups' core-hours over the VM's cores, in days."""
        known = {k: h for k, h in self.projected.items() if h is not None}
        return sum(h * self.threads[k] for k, h in known.items()) / (24 * VM_CORES)

    def spans(self) -> dict[str, tuple[float, float]]:
        """Per variant, the fewest and most projected hours of its one-thread groups."""
        out = {}
        for variant in self.variants:
            hours = [
                h
                for (t, v), h in self.projected.items()
                if v == variant and h is not None and self.threads[(t, v)] == 1
            ]
            if hours:
                out[variant] = (min(hours), max(hours))
        return out


def costs(lay: Layout) -> Costs:
    """:class:`Costs` of every group whose runs have all ended."""
    out = Costs(lay.variants)
    for task, variant in lay.groups:
        seeds = lay.seed_dirs(task, variant)
        results = [_json(s / "result.json") for s in seeds]
        if seeds and all(results):
            key = (task, variant)
            out.walls[key] = max(r["wall_time_s"] for r in results) / 3600
            out.projected[key] = projected_hours(longest(seeds))
            out.threads[key] = threads(_json(seeds[0] / "config.json") or {})
    return out
