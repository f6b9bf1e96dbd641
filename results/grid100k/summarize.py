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
group from its own learning-phase rate (the median wall time per env step over its evaluation
intervals after the first learning epoch, evaluations included; the seed with the most
evaluations). It keeps evaluations at their 10⁵ cost, which grows as episodes get longer, so
read it as a rough figure beside ``benchmarks/throughput.py``'s.
"""

from __future__ import annotations

import csv
import json
import statistics
import sys
from pathlib import Path

from harness.machine import describe_cpu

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
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _seeds(task: str, variant: str) -> list[Path]:
    return sorted(RUNS.glob(f"{task}/{variant}/seed_*"), key=lambda p: int(p.name[5:]))


def _learning_rates(rows: list[tuple[int, float]]) -> list[float]:
    """Wall seconds per env step of each evaluation interval but the first learning epoch
    (the slowest in every group of the grid), skipping intervals of no steps."""
    pairs = list(zip(rows, rows[1:]))[1:]
    return [(t1 - t0) / (s1 - s0) for (s0, t0), (s1, t1) in pairs if s1 > s0]


def projected_hours(seed_dir: Path, horizon: int = HORIZON) -> float | None:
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


def _longest(seeds: list[Path]) -> Path:
    """The seed directory with the most evaluations (a group shares one wall clock, but a
    seed that diverged early stops recording)."""
    return max(seeds, key=lambda s: len(_rows(s)))


def _fmt(value: float | None) -> str:
    return "none" if value is None else f"{value:.1f}"


def group_row(task: str, variant: str) -> str | None:
    """One table row, or ``None`` where the group has not started."""
    seeds = _seeds(task, variant)
    if not seeds:
        return None
    configs = [_json(s / "config.json") for s in seeds]
    results = [_json(s / "result.json") for s in seeds]
    cfg = next(c for c in configs if c)
    cpu = describe_cpu(cfg.get("machine", {}))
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
        rows = _rows(_longest(seeds))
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
                projections[(task, variant)] = projected_hours(_longest(seeds))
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
        spans = ", ".join(f"{v} {min(h):.0f}–{max(h):.0f} h" for v, h in per_variant.items() if h)
        skipped = sorted({var for k, var in projections if (k, var) not in known})
        lines += [
            "",
            f"**At 10⁶ env steps** (each group's median learning-phase rate, projected; "
            f"across tasks and the CPU kinds above): a group of 5 on one core takes {spans}; "
            f"one run's share is a fifth of that. Projected: {len(known)} of the grid's "
            f"{len(TASKS) * len(VARIANTS)} groups, {sum(known.values()):.0f} h summed, "
            f"{sum(known.values()) / 48:.1f} days at two groups at a time"
            + (
                f"; not projected ({', '.join(skipped)}): no interval after the first "
                "learning epoch."
                if skipped
                else "."
            ),
        ]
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
