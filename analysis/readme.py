"""The README blocks of a campaign: its groups' table and cost in its own README, and the main
README's Results block (Table 2's cells beside the paper's means, the figures and the claims'
verdicts as ``plot.py`` wrote them, then the time taken and the 10⁶ cost).

Each block lies between two markers and is replaced whole: ``<!-- summarize.py: begin -->``
and ``<!-- summarize.py: end -->`` in ``results/<name>/README.md``, ``<!-- <name>: begin -->``
and ``<!-- <name>: end -->`` in the main README.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

import paper_results as paper
from analysis.fmt import fmt_horizon
from analysis.groups import Costs, Layout, costs, group_row, horizon

BEGIN = "<!-- summarize.py: begin -->"
END = "<!-- summarize.py: end -->"
MAIN_README = Path(__file__).resolve().parents[1] / "README.md"
#: The Table 2 columns of the main README's block, in its order.
COLUMNS = ("beta_ad", "beta_omt", "tanh_normal", "normal")
NUMBERS = {1: "one", 2: "two", 3: "three", 4: "four"}
SHARES = {2: "a half", 3: "a third", 4: "a quarter", 5: "a fifth"}


def _share(lay: Layout) -> str:
    """One run's share of a group's time: ``a fifth`` for the paper's 5 seeds."""
    n = len(lay.seeds)
    return SHARES.get(n, f"1/{n}" if n > 1 else "all")


class BlockError(SystemExit):
    """A block that cannot be written: one line for the user."""


def _seeds_label(seeds: tuple[int, ...]) -> str:
    if seeds and list(seeds) == list(range(seeds[0], seeds[-1] + 1)):
        return f"seeds {seeds[0]}-{seeds[-1]}"
    return "seeds " + ", ".join(map(str, seeds))


def block(lay: Layout) -> str:
    """The campaign README's block: the groups' table, then the cost lines."""
    lines = [
        "| task | variant | commit | CPU | wall time | ended | final return, "
        f"{_seeds_label(lay.seeds)} | mean | at env step | divergences | launches |",
        "| --- | --- | --- | --- | ---: | --- | --- | ---: | ---: | --- | ---: |",
    ]
    for task, variant in lay.groups:
        row = group_row(lay, task, variant)
        lines.append(row if row else f"| {task} | {variant} | | | | not started | | | | | |")
    return "\n".join(lines + [""] + cost_lines(lay))


def cost_lines(lay: Layout) -> list[str]:
    """The sum of the ended groups' wall times and the 10⁶-step projection."""
    c = costs(lay)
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
        lines += ["", _projection_line(lay, c, known)]
    return lines


def _projection_line(lay: Layout, c: Costs, known: dict[tuple[str, str], float]) -> str:
    spans = ", ".join(f"{v} {lo:.0f}–{hi:.0f} h" for v, (lo, hi) in c.spans().items())
    wide = [
        f"{t} {v} on {c.threads[(t, v)]} threads {h:.0f} h"
        for (t, v), h in known.items()
        if c.threads[(t, v)] > 1
    ]
    skipped = sorted({v for (t, v) in c.projected if (t, v) not in known})
    return (
        f"**At {fmt_horizon(paper.TOTAL_STEPS)} env steps** (each group's median "
        "learning-phase rate, projected; across tasks and the CPU kinds above): a group of "
        f"{len(lay.seeds)} on one core takes {spans}"
        + (f" ({'; '.join(wide)})" if wide else "")
        + f"; one run's share is {_share(lay)} of that. Projected: {len(known)} of the "
        f"{lay.noun}'s {len(lay.groups)} groups, {sum(known.values()):.0f} h summed, "
        f"{c.core_days():.1f} days of the 2 cores"
        + (
            f"; not projected ({', '.join(skipped)}): no interval after the first learning epoch."
            if skipped
            else "."
        )
    )


def replace(path: Path, begin: str, end: str, text: str) -> None:
    """Replace what lies between the markers ``begin`` and ``end`` of ``path`` with ``text``."""
    old = path.read_text()
    head, sep, rest = old.partition(begin)
    _, sep2, tail = rest.partition(end)
    if not (sep and sep2):
        raise BlockError(f"summarize: {path} lacks the markers {begin} and {end}")
    path.write_text(f"{head}{begin}\n{text}\n{end}{tail}")


# ---------------------------------------------------------------------------------------------
# The main README's block: plot.py's table and verdicts, and the cost
# ---------------------------------------------------------------------------------------------


def main_markers(lay: Layout) -> tuple[str, str]:
    """The main README's markers of this campaign's block."""
    return f"<!-- {lay.name}: begin -->", f"<!-- {lay.name}: end -->"


def horizons(lay: Layout) -> dict[str, int]:
    """Per variant, the env steps its groups were launched for (the longest; the manifest's
    where no run says)."""
    out: dict[str, int] = dict(lay.planned)
    for task, variant in lay.groups:
        h = horizon(lay.seed_dirs(task, variant))
        if h is not None:
            out[variant] = max(h, out.get(variant, 0))
    return out


def main_horizon(hz: dict[str, int]) -> int:
    """The horizon of most of the Table 2 variants (the longer on a tie)."""
    counts = Counter(h for v, h in hz.items() if v in COLUMNS)
    if not counts:
        return paper.TOTAL_STEPS
    return max(counts, key=lambda h: (counts[h], h))


def _spaced(step: int) -> str:
    return fmt_horizon(step).replace("×", " × ")


def column_label(variant: str, hz: dict[str, int], main: int) -> str:
    """``Beta-OMT``, or ``Normal (1.5 × 10⁴)`` for a variant run to another horizon."""
    name = paper.label(variant).removeprefix("SAC-")
    h = hz.get(variant, main)
    return name if h == main else f"{name} ({_spaced(h)})"


def _num(x: float) -> str:
    return f"{x:.0f}".replace("-", "−")


def _cell(cell: dict[str, Any], horizon_: int) -> str:
    """A table cell: mean ± 2 std (the paper's mean), or "not run" / "running, at N"."""
    ours, theirs_ = cell.get("ours") or {}, cell.get("paper") or {}
    theirs = f" ({_num(theirs_['mean'])})" if theirs_.get("mean") is not None else ""
    if not ours.get("n_seeds"):
        return f"not run{theirs}"
    if ours["min_final_env_step"] < horizon_ and "diverged" not in ours["statuses"]:
        return f"running, at {_spaced(ours['min_final_env_step'])}{theirs}"
    diverged = ours["statuses"].count("diverged")
    mark = f", {diverged} diverged" if diverged else ""
    return f"{_num(ours['mean'])} ± {_num(ours['two_std'])}{mark}{theirs}"


def _stat(entry: dict[str, Any]) -> str:
    lo, hi = entry["ci"]
    return f"{entry['statistic']} {entry['point']:.2f} [{lo:.2f}, {hi:.2f}]"


def _short(tasks: list[str], lay: Layout) -> str:
    if len(tasks) == len(lay.tasks) and len(tasks) > 1:
        return f"all {len(tasks)} tasks"
    return ", ".join(t.removesuffix("-v4") for t in tasks)


def claim_line(number: int, claim: dict[str, Any], lay: Layout) -> str:
    """One sentence of a claim of ``claims.json``: its verdict, with the numbers behind it."""
    head = f"{number}. {claim['title']}: **{claim['verdict']}**"
    if number == 3:
        by: dict[str, list[str]] = {}
        for task, verdict in claim["task_verdicts"].items():
            by.setdefault(verdict, []).append(task)
        if len(by) == 1:
            return f"{head} (on {_short(next(iter(by.values())), lay)})."
        return head + " (" + "; ".join(f"{v} on {_short(t, lay)}" for v, t in by.items()) + ")."
    entries = claim["across_tasks"]
    if len(entries) > 1 and len({tuple(e["tasks"]) for e in entries}) == 1:  # name it once
        stats = "; ".join(map(_stat, entries)) + f", each over {_short(entries[0]['tasks'], lay)}"
    else:
        stats = "; ".join(f"{_stat(e)} over {_short(e['tasks'], lay)}" for e in entries)
    return f"{head}, {stats}." if stats else f"{head}."


def _load_figures(figures: Path, lay: Layout) -> tuple[dict[str, Any], dict[str, Any]]:
    files = [figures / "table2.json", figures / "claims.json"]
    for f in files:
        if not f.exists():
            raise BlockError(
                f"summarize: {f} not found; run python plot.py --root {lay.runs} "
                f"--out {figures} first"
            )
    table, claims = (json.loads(f.read_text()) for f in files)
    return table, claims


def _rel(path: Path, main_readme: Path) -> Path:
    """``path`` as the main README links it: relative to its folder where it lies below."""
    base = main_readme.parent
    return path.relative_to(base) if path.is_relative_to(base) else path


def _headline(lay: Layout, folder: Path, main: int, main_readme: Path) -> str:
    if set(lay.tasks) == set(paper.TASKS):
        tasks = f"All {NUMBERS.get(len(lay.tasks), len(lay.tasks))} tasks"
    else:
        tasks = ", ".join(lay.tasks)
    return (
        f"**{tasks} at {fmt_horizon(main)} steps**, {len(lay.seeds)} seeds "
        f"([{_rel(folder, main_readme)}/]({_rel(folder / 'README.md', main_readme)}): "
        "commands, per-seed returns, CPUs, wall times): mean final return ± 2 std (the "
        f"paper's mean, at {fmt_horizon(paper.TOTAL_STEPS)}):"
    )


def _figure_lines(
    lay: Layout, figures: Path, rel: Path, hz: dict[str, int], main: int
) -> list[str]:
    """Fig. 1's panels at the block's horizon, and each Fig. 2 at its ablations' horizon."""
    lines = []
    if (figures / "fig1_mujoco.png").exists():
        lines += ["", f"![Fig. 1 at {fmt_horizon(main)} steps]({rel}/fig1_mujoco.png)"]
    ablations = [h for v, h in hz.items() if v not in COLUMNS]
    for fig in sorted(figures.glob("fig2_ablation_*.png")):
        at = f" at {fmt_horizon(max(ablations))} steps" if ablations else ""
        lines += ["", f"![Fig. 2{at}]({rel}/{fig.name})"]
    return lines


def readme_block(lay: Layout, folder: Path, figures: Path, main_readme: Path = MAIN_README) -> str:
    """The main README's block of a campaign, from ``plot.py``'s ``table2.json`` and
    ``claims.json`` in ``figures`` and the runs' wall times: Table 2's cells of the campaign's
    tasks and paper variants beside the paper's means (Table 2, at 10⁶), the figures, the
    claims checked (``docs/claims.md``), then the time taken and the 10⁶ cost."""
    table, claims = _load_figures(figures, lay)
    rel = _rel(figures, main_readme)
    hz = horizons(lay)
    main = main_horizon(hz)
    columns = [v for v in COLUMNS if v in lay.variants]
    lines = [
        _headline(lay, folder, main, main_readme),
        "",
        "| task | " + " | ".join(column_label(v, hz, main) for v in columns) + " |",
        "| --- |" + " ---: |" * len(columns),
    ]
    for task, cells in table["tasks"].items():
        if task in lay.tasks:
            row = [_cell(cells.get(v, {}), hz.get(v, main)) for v in columns]
            lines.append(f"| {task.removesuffix('-v4')} | " + " | ".join(row) + " |")
    lines += _figure_lines(lay, figures, rel, hz, main)
    lines += [
        "",
        f"Claims, by `plot.py`'s rules ([claims.md]({rel}/claims.md), "
        "[docs/claims.md](docs/claims.md)):",
        "",
    ]
    checked = [n for n in (1, 2, 3) if claims[f"claim{n}"]["verdict"] != "not checked"]
    lines += [claim_line(n, claims[f"claim{n}"], lay) for n in checked] or ["None checked yet."]
    lines += readme_cost(lay, costs(lay), hz, main)
    return "\n".join(lines)


def readme_cost(lay: Layout, c: Costs, hz: dict[str, int], main: int) -> list[str]:
    """The block's last line: the time taken and, where groups project, the 10⁶ cost."""
    if not c.walls:
        return []
    line = (
        f"Time taken: {len(c.walls)} group{'s' * (len(c.walls) != 1)}, "
        f"{sum(c.walls.values()):.0f} h ({c.vm_hours():.0f} h of the 2 cores)."
    )
    n = sum(h is not None for h in c.projected.values())
    spans = ", ".join(
        f"{column_label(v, hz, main)} {lo:.0f}–{hi:.0f} h" for v, (lo, hi) in c.spans().items()
    )
    at = fmt_horizon(paper.TOTAL_STEPS)
    if spans:
        group = f"a {len(lay.seeds)}-seed group on one core (a run: {_share(lay)})"
        line += f" At {at} steps {group}: {spans};"
    if n:
        total = len(lay.groups)
        line += (
            f"{f' At {at} steps' if not spans else ''} the {lay.noun} about "
            f"{c.core_days() / n * total:.1f} days of the 2 cores ({total} × the mean of the {n} "
            "projected)."
        )
    return ["", line]
