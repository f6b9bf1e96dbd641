#!/usr/bin/env python
"""The per-group and per-seed facts of the committed grid runs, as Markdown.

    python results/grid100k/summarize.py > results/grid100k/groups.md

For each (task, variant) group under ``results/grid100k/runs/``: the commit and CPU kind its
``config.json`` records, the wall time of the group (the longest member's, from
``result.json``), how many runs ended and how, and every run's final return with the env step
it was taken at. A group in flight shows "running" and the env step of its last evaluation
so far; groups not started say so.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

RUNS = Path(__file__).resolve().parent / "runs"
TASKS = ("Walker2d-v4", "HalfCheetah-v4", "Ant-v4", "Hopper-v4")
VARIANTS = ("normal", "beta_omt", "beta_ad", "tanh_normal")


def _json(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.exists() else None


def _last_step(seed_dir: Path) -> int | None:
    """The env step of a run's last evaluation row in ``progress.csv`` (``None``: no row)."""
    path = seed_dir / "progress.csv"
    rows = path.read_text().splitlines()[1:] if path.exists() else []
    return int(rows[-1].split(",")[0]) if rows else None


def group_row(task: str, variant: str) -> str | None:
    """One table row, or ``None`` where the group has not started."""
    seeds = sorted(RUNS.glob(f"{task}/{variant}/seed_*"), key=lambda p: int(p.name[5:]))
    if not seeds:
        return None
    configs = [_json(s / "config.json") for s in seeds]
    results = [_json(s / "result.json") for s in seeds]
    cfg = next(c for c in configs if c)
    machine = cfg.get("machine", {})
    cpu = f"{machine.get('cpu_model', '?')} ({machine.get('cpu_capability', '?')})"
    ended = [r for r in results if r]
    wall = max((r["wall_time_s"] for r in ended), default=None)
    finals = [f"{r['final_return_mean']:.1f}" if r else "running" for r in results]
    statuses = sorted({r["status"] for r in ended})
    reasons = [f"seed {r['seed']}: {r['reason']} at {r['last_step']}" for r in ended if r["reason"]]
    if ended:
        step = str(ended[0]["final_env_step"])
    else:
        last = _last_step(seeds[0])
        statuses, step = ["running"], "" if last is None else f"{last} so far"
    return (
        f"| {task} | {variant} | {cfg['git_commit'][:7]} | {cpu} | "
        f"{'' if wall is None else f'{wall / 3600:.2f} h'} | {len(ended)}/{len(seeds)} "
        f"{'/'.join(statuses)} | {', '.join(finals)} | {step} | {'; '.join(reasons)} |"
    )


def main() -> int:
    lines = [
        "| task | variant | commit | CPU | wall time | ended | final return, seeds 0-4 "
        "| at env step | divergences |",
        "| --- | --- | --- | --- | ---: | --- | --- | ---: | --- |",
    ]
    for variant in VARIANTS:
        for task in TASKS:
            row = group_row(task, variant)
            lines.append(row if row else f"| {task} | {variant} | | | | not started | | | |")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
