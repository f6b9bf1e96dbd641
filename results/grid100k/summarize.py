#!/usr/bin/env python
"""The per-group facts of the committed grid runs, and what 10⁶ steps would cost.

    python results/grid100k/summarize.py           # print the block
    python results/grid100k/summarize.py --write   # refresh it in results/grid100k/README.md

For each (task, variant) group under ``results/grid100k/runs/``: the commit and CPU kind its
``config.json`` records, the wall time of the group (the longest member's, from
``result.json``), how many runs ended and how, every run's final return with the env step it
was taken at, and their mean. A group in flight shows "running" and the env step of its last
evaluation so far; groups not started say so.

Below the table: the sum of the ended groups' wall times, and the 10⁶-step projection of each
group from its own learning-phase rate (seed 0's ``progress.csv``: the median wall time per
env step over its evaluation intervals, evaluations included).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
RUNS = HERE / "runs"
README = HERE / "README.md"
BEGIN = "<!-- summarize.py: begin -->"
END = "<!-- summarize.py: end -->"
TASKS = ("Walker2d-v4", "HalfCheetah-v4", "Ant-v4", "Hopper-v4")
VARIANTS = ("normal", "beta_omt", "beta_ad", "tanh_normal")
HORIZON = 1_000_000  # the paper's (Sec. 4.2)


def _json(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.exists() else None


def _rows(seed_dir: Path) -> list[dict[str, str]]:
    """The evaluation rows of a run's ``progress.csv`` as dicts (none: no file or no row)."""
    path = seed_dir / "progress.csv"
    lines = path.read_text().splitlines() if path.exists() else []
    if len(lines) < 2:
        return []
    head = lines[0].split(",")
    return [dict(zip(head, line.split(","))) for line in lines[1:]]


def _seeds(task: str, variant: str) -> list[Path]:
    return sorted(RUNS.glob(f"{task}/{variant}/seed_*"), key=lambda p: int(p.name[5:]))


def projected_hours(seed_dir: Path, horizon: int = HORIZON) -> float | None:
    """A group's wall time at ``horizon`` env steps, from its learning-phase rate.

    The rate is the median over evaluation intervals of wall time per env step (a pause or a
    busy hour lengthens one interval, not the median), leaving out the first learning epoch
    where there are others: it is the slowest in every group of the grid. The first
    evaluation follows the uniform-random warm-up, whose time is kept as it was. ``None``
    without two evaluations with a wall time.
    """
    rows = [
        (int(r["env_step"]), float(r["wall_time_s"]))
        for r in _rows(seed_dir)
        if r.get("wall_time_s")
    ]
    if len(rows) < 2:
        return None
    rates = [(t1 - t0) / (s1 - s0) for (s0, t0), (s1, t1) in zip(rows, rows[1:])]
    rates = sorted(rates[1:] or rates)
    mid = len(rates) // 2
    rate = rates[mid] if len(rates) % 2 else (rates[mid - 1] + rates[mid]) / 2
    s0, t0 = rows[0]
    return (t0 + rate * (horizon - s0)) / 3600


def group_row(task: str, variant: str) -> str | None:
    """One table row, or ``None`` where the group has not started."""
    seeds = _seeds(task, variant)
    if not seeds:
        return None
    configs = [_json(s / "config.json") for s in seeds]
    results = [_json(s / "result.json") for s in seeds]
    cfg = next(c for c in configs if c)
    machine = cfg.get("machine", {})
    ident = f" {machine['cpu_id']}" if machine.get("cpu_id") else ""
    cpu = f"{machine.get('cpu_model', '?')}{ident} ({machine.get('cpu_capability', '?')})"
    ended = [r for r in results if r]
    wall = max((r["wall_time_s"] for r in ended), default=None)
    finals = [f"{r['final_return_mean']:.1f}" if r else "running" for r in results]
    mean = (
        f"{sum(r['final_return_mean'] for r in ended) / len(ended):.1f}"
        if ended and len(ended) == len(results)
        else ""
    )
    statuses = sorted({r["status"] for r in ended})
    reasons = [f"seed {r['seed']}: {r['reason']} at {r['last_step']}" for r in ended if r["reason"]]
    if ended:
        step = str(ended[0]["final_env_step"])
    else:
        rows = _rows(seeds[0])
        statuses, step = ["running"], f"{rows[-1]['env_step']} so far" if rows else ""
    return (
        f"| {task} | {variant} | {cfg['git_commit'][:7]} | {cpu} | "
        f"{'' if wall is None else f'{wall / 3600:.2f} h'} | {len(ended)}/{len(seeds)} "
        f"{'/'.join(statuses)} | {', '.join(finals)} | {mean} | {step} | {'; '.join(reasons)} |"
    )


def cost_lines() -> list[str]:
    """The sum of the ended groups' wall times and the 10⁶-step projection."""
    walls, projections = [], {}
    for variant in VARIANTS:
        for task in TASKS:
            seeds = _seeds(task, variant)
            results = [_json(s / "result.json") for s in seeds]
            if seeds and all(results):
                walls.append(max(r["wall_time_s"] for r in results) / 3600)
                projections[(task, variant)] = projected_hours(seeds[0])
    if not walls:
        return ["No group has ended yet."]
    known = {k: v for k, v in projections.items() if v is not None}
    lines = [
        f"**Time taken**: {len(walls)} ended group{'s' * (len(walls) != 1)}, "
        f"{sum(walls):.1f} h of wall time summed over groups, i.e. about "
        f"{sum(walls) / 2:.1f} h of the 2-core VM at two groups at a time."
    ]
    if known:
        per_variant = {v: [h for (_, var), h in known.items() if var == v] for v in VARIANTS}
        spans = ", ".join(
            f"{v} {min(h):.0f}–{max(h):.0f} h"
            + (" (from its one, first, learning epoch)" if v == "normal" else "")
            for v, h in per_variant.items()
            if h
        )
        lines.append(
            f"**At 10⁶ env steps** (each group's median learning-phase rate, projected): "
            "a group of 5 "
            f"on one core takes {spans}; one run's share is a fifth of that. "
            f"The {len(known)} groups projected take {sum(known.values()):.0f} h summed, "
            f"{sum(known.values()) / 48:.1f} days at two groups at a time"
            + (
                "."
                if len(known) == len(TASKS) * len(VARIANTS)
                else f" (of the grid's {len(TASKS) * len(VARIANTS)} groups)."
            )
        )
    return lines


def block() -> str:
    """The Markdown block: the groups' table, then the cost lines."""
    lines = [
        "| task | variant | commit | CPU | wall time | ended | final return, seeds 0-4 "
        "| mean | at env step | divergences |",
        "| --- | --- | --- | --- | ---: | --- | --- | ---: | ---: | --- |",
    ]
    for variant in VARIANTS:
        for task in TASKS:
            row = group_row(task, variant)
            lines.append(row if row else f"| {task} | {variant} | | | | not started | | | | |")
    return "\n".join(lines + [""] + cost_lines())


def write(readme: Path = README) -> None:
    """Replace the text between the ``BEGIN`` and ``END`` markers of ``readme``."""
    text = readme.read_text()
    head, sep, rest = text.partition(BEGIN)
    _, sep2, tail = rest.partition(END)
    if not (sep and sep2):
        raise SystemExit(f"summarize.py: {readme} lacks the markers {BEGIN} and {END}")
    readme.write_text(f"{head}{BEGIN}\n{block()}\n{END}{tail}")


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args not in ([], ["--write"]):
        print("usage: summarize.py [--write]", file=sys.stderr)
        return 2
    if args:
        write()
    else:
        print(block())
    return 0


if __name__ == "__main__":
    sys.exit(main())
