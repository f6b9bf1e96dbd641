#!/usr/bin/env python
"""The per-group facts of the grid runs, and what 10⁶ steps would cost.

    python results/grid100k/summarize.py                    # print the groups' block
    python results/grid100k/summarize.py --write            # refresh it in this folder's README
    python results/grid100k/summarize.py --readme [--write] # the main README's block

``--runs DIR`` reads another copy of ``runs/``, e.g. only what is committed while a group is
in flight: ``git archive HEAD results/grid100k/runs | tar -x -C /tmp/g``, then
``--runs /tmp/g/results/grid100k/runs``; ``plot.py`` runs from that copy too (the commands:
``results/grid100k/README.md``, "The groups").

For each (task, variant) group under ``results/grid100k/runs/``: the commit and CPU kind its
``config.json`` records, the wall time of the group (the longest member's, from
``result.json``), how many runs ended and how, every run's final return with the env step it
was taken at, their mean, and how many times the group was launched (``config.json``'s
``launches``: more than one means it was resumed from a checkpoint; code that records
``inexact_resumes`` in ``result.json`` adds "(exact)" or how many members' resumes started new
episodes, whose later epochs are then not the bits of an uninterrupted run; without it, as at
the grid's pinned commit, every resume started new episodes). A group in flight
shows "running" and the env step of its last evaluation so far; groups not started say so.

Below the table: the sum of the ended groups' wall times, and the 10⁶-step projection of each
group from its own learning-phase rate (the median wall time per env step over its evaluation
intervals after the first learning epoch, evaluations included; the seed with the most
evaluations). It keeps evaluations at their 10⁵ cost, which grows as episodes get longer, so
read it as a rough figure beside ``benchmarks/throughput.py``'s. A group on more than one
torch thread holds that many cores: the VM's time counts it so, and its projection stands
apart from the one-core spans.

``--readme``: the main README's grid block, between its ``<!-- grid100k: begin/end -->``
markers: Table 2 at 10⁵ beside the paper's means and the claims' verdicts with their
statistics, as ``plot.py`` wrote them (``table2.json``, ``claims.json`` in ``--figures``,
default ``results/grid100k/figures``), then the time taken and the 10⁶ cost from the runs.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
from dataclasses import dataclass, field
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
    if _threads(cfg) > 1:
        cpu += f", {_threads(cfg)} threads"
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
        f"{'/'.join(statuses)} | {', '.join(finals)} | {mean} | {step} | {'; '.join(reasons)} | "
        f"{_launches(cfg, results)} |"
    )


def _launches(cfg: dict, results: list[dict | None]) -> str:
    """How many times the group was launched (``config.json``; blank where not recorded),
    and for a resumed group whose members have all ended with ``result.json`` files that
    count inexact resumes, how exact."""
    n = len(cfg.get("launches") or [])
    if n < 2 or not all(r and "inexact_resumes" in r for r in results):
        return str(n) if n else ""
    inexact = sum(1 for r in results if r and r["inexact_resumes"])
    return f"{n} (exact)" if not inexact else f"{n} ({inexact} inexact)"


def _threads(cfg: dict) -> int:
    """The torch threads a run used (``config.json``; one where it does not say)."""
    return int(cfg.get("resolved_threads") or cfg.get("threads") or 1)


@dataclass
class Costs:
    """The ended groups' wall hours and their 10⁶-step projections (``None``: not projectable),
    each with the torch threads the group ran on, keyed by (task, variant)."""

    walls: dict[tuple[str, str], float] = field(default_factory=dict)
    projected: dict[tuple[str, str], float | None] = field(default_factory=dict)
    threads: dict[tuple[str, str], int] = field(default_factory=dict)

    def vm_hours(self) -> float:
        """The ended groups' core-hours over the VM's 2 cores."""
        return sum(h * self.threads[k] for k, h in self.walls.items()) / 2

    def core_days(self) -> float:
        """The projected groups' core-hours over the VM's 2 cores, in days."""
        known = {k: h for k, h in self.projected.items() if h is not None}
        return sum(h * self.threads[k] for k, h in known.items()) / 48

    def spans(self) -> dict[str, tuple[float, float]]:
        """Per variant, the fewest and most projected hours of its one-thread groups."""
        out = {}
        for variant in VARIANTS:
            hours = [
                h
                for (t, v), h in self.projected.items()
                if v == variant and h is not None and self.threads[(t, v)] == 1
            ]
            if hours:
                out[variant] = (min(hours), max(hours))
        return out


def costs() -> Costs:
    """:class:`Costs` of every group whose runs have all ended."""
    out = Costs()
    for variant in VARIANTS:
        for task in TASKS:
            seeds = _seeds(task, variant)
            results = [_json(s / "result.json") for s in seeds]
            if seeds and all(results):
                key = (task, variant)
                out.walls[key] = max(r["wall_time_s"] for r in results) / 3600
                out.projected[key] = projected_hours(_longest(seeds))
                out.threads[key] = _threads(_json(seeds[0] / "config.json") or {})
    return out


def cost_lines() -> list[str]:
    """The sum of the ended groups' wall times and the 10⁶-step projection."""
    c = costs()
    if not c.walls:
        return ["No group has ended yet."]
    walls = list(c.walls.values())
    known = {k: v for k, v in c.projected.items() if v is not None}
    lines = [
        f"**Time taken**: {len(walls)} ended group{'s' * (len(walls) != 1)}, "
        f"{sum(walls):.1f} h of wall time summed over groups, i.e. about "
        f"{c.vm_hours():.1f} h of the 2-core VM (a group on one core takes half the VM)."
    ]
    if known:
        spans = ", ".join(f"{v} {lo:.0f}–{hi:.0f} h" for v, (lo, hi) in c.spans().items())
        wide = [
            f"{t} {v} on {c.threads[(t, v)]} threads {h:.0f} h"
            for (t, v), h in known.items()
            if c.threads[(t, v)] > 1
        ]
        skipped = sorted({var for k, var in c.projected if (k, var) not in known})
        lines += [
            "",
            f"**At 10⁶ env steps** (each group's median learning-phase rate, projected; "
            f"across tasks and the CPU kinds above): a group of 5 on one core takes {spans}"
            + (f" ({'; '.join(wide)})" if wide else "")
            + f"; one run's share is a fifth of that. Projected: {len(known)} of the grid's "
            f"{len(TASKS) * len(VARIANTS)} groups, {sum(known.values()):.0f} h summed, "
            f"{c.core_days():.1f} days of the 2 cores"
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
        "| mean | at env step | divergences | launches |",
        "| --- | --- | --- | --- | ---: | --- | --- | ---: | ---: | --- | ---: |",
    ]
    for variant in VARIANTS:
        for task in TASKS:
            row = group_row(task, variant)
            lines.append(row if row else f"| {task} | {variant} | | | | not started | | | | | |")
    return "\n".join(lines + [""] + cost_lines())


def write(readme: Path = README, text: str | None = None) -> None:
    """Replace the text between the ``BEGIN`` and ``END`` markers of ``readme`` with ``text``
    (default: :func:`block`)."""
    _replace(readme, BEGIN, END, block() if text is None else text)


def _replace(path: Path, begin: str, end: str, text: str) -> None:
    old = path.read_text()
    head, sep, rest = old.partition(begin)
    _, sep2, tail = rest.partition(end)
    if not (sep and sep2):
        raise SystemExit(f"summarize.py: {path} lacks the markers {begin} and {end}")
    path.write_text(f"{head}{begin}\n{text}\n{end}{tail}")


# ---------------------------------------------------------------------------------------------
# The main README's block: plot.py's table and verdicts, and the cost
# ---------------------------------------------------------------------------------------------

MAIN_README = HERE.parents[1] / "README.md"
FIGURES = HERE / "figures"
MAIN_BEGIN = "<!-- grid100k: begin -->"
MAIN_END = "<!-- grid100k: end -->"
#: The env steps each variant's runs go to (SAC-Normal settles within 5e3 learning steps).
HORIZONS = {"normal": 15_000, "beta_omt": 100_000, "beta_ad": 100_000, "tanh_normal": 100_000}
COLUMNS = {
    "beta_ad": "Beta-AD",
    "beta_omt": "Beta-OMT",
    "tanh_normal": "TanhNormal",
    "normal": "Normal (1.5 × 10⁴)",
}


def _num(x: float) -> str:
    return f"{x:.0f}".replace("-", "−")


def _cell(cell: dict, variant: str) -> str:
    """A table cell: mean ± 2 std (the paper's mean), or "not run" / "running"."""
    ours, paper = cell.get("ours") or {}, cell.get("paper") or {}
    theirs = f" ({_num(paper['mean'])})" if paper.get("mean") is not None else ""
    if not ours.get("n_seeds"):
        return f"not run{theirs}"
    if ours["min_final_env_step"] < HORIZONS[variant] and "diverged" not in ours["statuses"]:
        return f"running{theirs}"
    diverged = ours["statuses"].count("diverged")
    mark = f", {diverged} diverged" if diverged else ""
    return f"{_num(ours['mean'])} ± {_num(ours['two_std'])}{mark}{theirs}"


def _stat(entry: dict) -> str:
    lo, hi = entry["ci"]
    return f"{entry['statistic']} {entry['point']:.2f} [{lo:.2f}, {hi:.2f}]"


def _short(tasks: list[str]) -> str:
    if len(tasks) == len(TASKS):
        return f"all {len(TASKS)} tasks"
    return ", ".join(t.removesuffix("-v4") for t in tasks)


def claim_line(number: int, claim: dict) -> str:
    """One sentence of a claim of ``claims.json``: its verdict, with the numbers behind it."""
    head = f"{number}. {claim['title']}: **{claim['verdict']}**"
    if number == 3:
        by = {}
        for task, verdict in claim["task_verdicts"].items():
            by.setdefault(verdict, []).append(task)
        if len(by) == 1:
            return f"{head} (on {_short(next(iter(by.values())))})."
        return head + " (" + "; ".join(f"{v} on {_short(t)}" for v, t in by.items()) + ")."
    entries = claim["across_tasks"]
    if len(entries) > 1 and len({tuple(e["tasks"]) for e in entries}) == 1:  # name it once
        stats = "; ".join(map(_stat, entries)) + f", each over {_short(entries[0]['tasks'])}"
    else:
        stats = "; ".join(f"{_stat(e)} over {_short(e['tasks'])}" for e in entries)
    return f"{head}, {stats}." if stats else f"{head}."


def _load_figures(figures: Path) -> tuple[dict, dict]:
    files = [figures / "table2.json", figures / "claims.json"]
    for f in files:
        if not f.exists():
            raise SystemExit(
                f"summarize.py: {f} not found; run python plot.py --root "
                "results/grid100k/runs --out results/grid100k/figures first"
            )
    return tuple(json.loads(f.read_text()) for f in files)


def _rel(path: Path) -> Path:
    """``path`` as the main README links it: relative to its folder where it lies below."""
    base = MAIN_README.parent
    return path.relative_to(base) if path.is_relative_to(base) else path


def readme_block(figures: Path = FIGURES) -> str:
    """The main README's grid block, from ``plot.py``'s ``table2.json`` and ``claims.json``
    in ``figures`` and the committed runs' wall times."""
    table, claims = _load_figures(figures)
    rel = _rel(figures)
    lines = [
        f"**All four tasks at 10⁵ steps**, 5 seeds ([results/grid100k/]({_rel(README)}): "
        "commands, per-seed returns, CPUs, wall times): mean final return ± 2 std (the "
        "paper's mean, at 10⁶):",
        "",
        "| task | " + " | ".join(COLUMNS.values()) + " |",
        "| --- |" + " ---: |" * len(COLUMNS),
    ]
    for task, cells in table["tasks"].items():
        row = [_cell(cells.get(v, {}), v) for v in COLUMNS]
        lines.append(f"| {task.removesuffix('-v4')} | " + " | ".join(row) + " |")
    if (figures / "fig1_mujoco.png").exists():
        lines += ["", f"![Fig. 1 at 10⁵ steps]({rel}/fig1_mujoco.png)"]
    lines += [
        "",
        f"Claims, by `plot.py`'s rules ([claims.md]({rel}/claims.md), "
        "[docs/claims.md](docs/claims.md)):",
        "",
    ]
    lines += [claim_line(n, claims[f"claim{n}"]) for n in (1, 2, 3)]
    lines += _readme_cost(costs())
    return "\n".join(lines)


def _readme_cost(c: Costs) -> list[str]:
    """The block's last line: the time taken and, where groups project, the 10⁶ cost."""
    if not c.walls:
        return []
    line = (
        f"Time taken: {len(c.walls)} group{'s' * (len(c.walls) != 1)}, "
        f"{sum(c.walls.values()):.0f} h ({c.vm_hours():.0f} h of the 2 cores)."
    )
    n = sum(h is not None for h in c.projected.values())
    spans = ", ".join(f"{COLUMNS[v]} {lo:.0f}–{hi:.0f} h" for v, (lo, hi) in c.spans().items())
    if spans:
        line += f" At 10⁶ steps a 5-seed group on one core (a run: a fifth): {spans};"
    if n:
        line += (
            f"{' At 10⁶ steps' if not spans else ''} the grid about "
            f"{c.core_days() / n * 16:.1f} days of the 2 cores (16 × the mean of the {n} "
            "projected)."
        )
    return ["", line]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--write", action="store_true", help="write the block, not print it")
    parser.add_argument(
        "--readme",
        action="store_true",
        help="the main README's block (from plot.py's figures), not results/grid100k/README.md's",
    )
    parser.add_argument("--figures", type=Path, default=FIGURES, help="plot.py's --out")
    parser.add_argument("--runs", type=Path, help="the run root (default: runs/ beside this file)")
    try:
        args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    if args.runs is not None:
        if not args.runs.is_dir():
            raise SystemExit(f"summarize.py: --runs {args.runs}: no such folder")
        global RUNS  # noqa: PLW0603 - the run root the readers above use, set once here
        RUNS = args.runs.resolve()
    if args.readme:
        text = readme_block(args.figures.resolve())
        if args.write:
            _replace(MAIN_README, MAIN_BEGIN, MAIN_END, text)
        else:
            print(text)
    elif args.write:
        write()
    else:
        print(block())
    return 0


if __name__ == "__main__":
    sys.exit(main())
