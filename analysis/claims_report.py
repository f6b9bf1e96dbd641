"""``claims.md`` and ``claims.json``: the rules, then per claim the statistics per task and
across tasks, with the env step of the final returns each number uses."""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import paper_results as paper
from analysis.claims import (
    CLAIM_RULES,
    NOT_CHECKED,
    ClaimResult,
    Comparison,
    check_claims,
)
from analysis.curves import Cell
from analysis.fmt import fmt_horizon
from analysis.runs import ordered_tasks, warn


def _horizon_of(table: dict[str, dict[str, Cell]], variant: str, tasks: Iterable[str]) -> str:
    """``5×10⁴`` or ``1.5×10⁴–5×10⁴``: the env steps of ``variant``'s final returns."""
    steps = sorted(
        {s for t in tasks if variant in table.get(t, {}) for s in table[t][variant].final_steps}
    )
    if not steps:
        return "-"
    if len(steps) == 1:
        return fmt_horizon(steps[0])
    return f"{fmt_horizon(steps[0])}–{fmt_horizon(steps[-1])}"


def _runs_note(
    table: dict[str, dict[str, Cell]], variant: str, tasks: Sequence[str], k: int
) -> str:
    """``beta_ad: 5 seeds/task @ 5×10⁴ (1 diverged)``: what a number uses of ``variant``."""
    statuses = [s for t in tasks if variant in table.get(t, {}) for s in table[t][variant].statuses]
    extra = [f"{statuses.count(s)} {s}" for s in ("diverged", "unfinished") if s in statuses]
    per = "seeds" if len(tasks) == 1 else "seeds/task"
    more = f"; {', '.join(extra)}" if extra else ""
    return f"{variant} {k} {per} @ {_horizon_of(table, variant, tasks)}{more}"


def _comparison_row(label: str, c: Comparison, table: dict[str, dict[str, Cell]]) -> str:
    runs = "; ".join(
        (_runs_note(table, c.x, c.tasks, c.n_x), _runs_note(table, c.y, c.tasks, c.n_y))
    )
    return (
        f"| {label} | {c.key} | {c.point:.3f} [{c.ci[0]:.3f}, {c.ci[1]:.3f}] | {runs} "
        f"| {c.verdict} |"
    )


def normal_table2_check(table: dict[str, dict[str, Cell]], task: str) -> str | None:
    """Claim 3's check line: is SAC-Normal's mean final return inside the paper's cell?"""
    cell = table.get(task, {}).get("normal")
    p = paper.TABLE2.get(task, {}).get("normal")
    if cell is None or p is None:
        return None
    lo, hi = p.mean - p.two_std, p.mean + p.two_std
    inside = lo <= cell.mean <= hi
    return (
        f"{task}: SAC-Normal mean final return {cell.mean:.1f} "
        f"({_runs_note(table, 'normal', [task], cell.n)}) is "
        f"{'inside' if inside else 'outside'} the paper's Table 2 cell "
        f"{p.mean:.0f} ± {p.two_std:.0f} = [{lo:.0f}, {hi:.0f}] "
        f"(± = 2 std over 5 seeds, at {fmt_horizon(paper.TOTAL_STEPS)} steps)"
    )


def claims_markdown(
    results: Sequence[ClaimResult],
    table: dict[str, dict[str, Cell]],
    reps: int,
    seed: int,
    root: str = "",
) -> str:
    """``claims.md``: the rules, then per claim the statistics per task and across tasks."""
    statuses = [s for row in table.values() for c in row.values() for s in c.statuses]
    n_div = statuses.count("diverged")
    n_unf = statuses.count("unfinished")
    lines = [
        "# The paper's claims, checked" + (f" on `{root}`" if root else ""),
        "",
        f"Bootstrap: stratified, percentile, {reps} reps, seed {seed}. Runs in the table: "
        f"{len(statuses)}, of which {n_div} diverged and {n_unf} unfinished (each counted "
        "with its last evaluation). `@` gives the env step of the final returns used; "
        f"the paper's numbers are at {fmt_horizon(paper.TOTAL_STEPS)} steps, and the verdicts "
        "here are on the final returns as recorded, at the horizons given.",
        "",
        "## Rules",
        "",
        "```text",
        CLAIM_RULES.rstrip("\n"),
        "```",
        "",
    ]
    for r in results:
        lines += [f"## Claim {r.number}: {r.title}", "", f"**Verdict: {r.verdict}**", ""]
        if r.per_task or r.across:
            lines += [
                "| Tasks | Statistic | Value [95% CI] | Final returns used | Verdict |",
                "|---|---|:---:|---|:---:|",
            ]
            for t in ordered_tasks(r.per_task):
                for c in r.per_task[t]:
                    lines.append(_comparison_row(t, c, table))
            for c in r.across:
                label = "across " + ", ".join(c.tasks)
                if r.number == 3:
                    label += " (not used)"
                lines.append(_comparison_row(label, c, table))
            lines.append("")
        if len(r.task_verdicts) and r.number != 1:
            lines.append(
                "Per task: " + "; ".join(f"{t} {v}" for t, v in r.task_verdicts.items()) + "."
            )
            lines.append("")
        if r.skipped:
            lines.append("Skipped (missing data): " + "; ".join(r.skipped) + ".")
            lines.append("")
        if r.number == 3:
            checks = [normal_table2_check(table, t) for t in ordered_tasks(table)]
            checks = [c for c in checks if c]
            lines += ["Check against Table 2 (not part of the verdict):", ""]
            lines += [f"- {c}" for c in checks] or ["- no SAC-Normal runs on a paper task"]
            lines.append("")
    return "\n".join(lines)


def claims_json(results: Sequence[ClaimResult]) -> dict[str, Any]:
    """Machine-readable form of the claims' verdicts and statistics."""

    def comp(c: Comparison) -> dict[str, Any]:
        return {
            "statistic": c.key,
            "tasks": list(c.tasks),
            "point": c.point,
            "ci": list(c.ci),
            "verdict": c.verdict,
            "seeds_per_task": [c.n_x, c.n_y],
        }

    return {
        f"claim{r.number}": {
            "title": r.title,
            "verdict": r.verdict,
            "task_verdicts": r.task_verdicts,
            "per_task": {t: [comp(c) for c in cs] for t, cs in r.per_task.items()},
            "across_tasks": [comp(c) for c in r.across],
            "skipped": r.skipped,
        }
        for r in results
    }


def write_claims(
    table: dict[str, dict[str, Cell]], out: Path, args: argparse.Namespace, agg_skipped: bool
) -> list[Path]:
    """Write ``claims.md`` and ``claims.json`` (the paper's three claims, :data:`CLAIM_RULES`).

    With ``--no-aggregate`` (or without rliable) claims.md still gets written, with the
    rules, the Table 2 check of SAC-Normal, and a note that the claims were not checked.
    """
    reps, seed = args.bootstrap_reps, args.bootstrap_seed
    why = "--no-aggregate: the rliable statistics were skipped" if agg_skipped else None
    results: list[ClaimResult] = []
    if why is None:
        try:
            results = check_claims(table, reps, seed)
        except ImportError as exc:
            why = f"the claims need rliable ({exc})"
        except Exception as exc:  # noqa: BLE001 - report, keep the other outputs
            why = f"checking the claims failed ({type(exc).__name__}: {exc})"
    if why is not None:
        warn(f"claims: not checked ({why})")
        results = [
            ClaimResult(n, t, NOT_CHECKED, skipped=[why])
            for n, t in (
                (1, "SAC-Beta-AD and SAC-Beta-OMT perform alike"),
                (2, "The Beta policies are competitive with SAC-TanhNormal"),
                (3, "SAC-Normal fails on every task"),
            )
        ]
    md = claims_markdown(results, table, reps, seed, str(args.root))
    (out / "claims.md").write_text(md, encoding="utf-8")
    (out / "claims.json").write_text(
        json.dumps({"bootstrap": {"reps": reps, "seed": seed}, **claims_json(results)}, indent=2)
        + "\n",
        encoding="utf-8",
    )
    print(md)
    return [out / "claims.md", out / "claims.json"]
