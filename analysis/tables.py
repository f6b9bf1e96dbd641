"""Table 2 of the paper (final average return ± 2 std over seeds, Sec. 4.3) beside ours, in
Markdown, LaTeX and JSON, and the ablation tables (Fig. 2's variants) in the same form."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import paper_results as paper
from analysis.ablation import ablation_groups, ablation_runs, cut_note, group_title
from analysis.curves import DEFAULT_DDOF, Cell, best_variants, column_horizon, final_table
from analysis.fmt import fmt_horizon, fmt_num, fmt_steps, status_counts, std_note, tex_escape
from analysis.runs import Run, ordered_tasks


def _column_name(
    table: dict[str, dict[str, Cell]], variant: str, latex: bool = False
) -> tuple[str, str]:
    """(our column's header, the paper's column's header) with their horizons."""
    steps = sorted(
        {s for row in table.values() if variant in row for s in row[variant].final_steps}
    )
    if not steps:
        ours = ""
    elif len(steps) == 1:
        ours = fmt_horizon(steps[0], latex)
    else:  # seeds end at different steps: the range (each cell gives its smallest)
        ours = f"{fmt_horizon(steps[0], latex)}–{fmt_horizon(steps[-1], latex)}"
    return ours, fmt_horizon(paper.TOTAL_STEPS, latex)


def _table_rows(
    table: dict[str, dict[str, Cell]], variants: Sequence[str], with_paper: bool
) -> list[tuple[str, list[tuple[Cell | None, bool, Any, bool]]]]:
    """Rows of Table 2: per task, per variant (our cell, ours best?, paper cell, paper best?)."""
    rows = []
    for task in ordered_tasks(set(table) | (set(paper.TABLE2) if with_paper else set())):
        row = table.get(task, {})
        best = best_variants(row)
        entries = []
        for v in variants:
            p = paper.TABLE2.get(task, {}).get(v) if with_paper else None
            entries.append((row.get(v), v in best, p, paper.TABLE2_BOLD.get(task) == v))
        rows.append((task, entries))
    return rows


def table2_markdown(
    table: dict[str, dict[str, Cell]],
    variants: Sequence[str] = paper.DISTS,
    ddof: int = DEFAULT_DDOF,
    decimals: int = 0,
    with_paper: bool = True,
    title: str = "Table 2",
) -> str:
    """Markdown version of Table 2 (ours next to the paper's numbers).

    Each cell: ``mean ± 2·std`` over seeds of the final return, then
    ``(n=<seeds>, <min final env step>)``; the best mean per row is bold (for
    this reproduction and, separately, for the paper's columns).
    """
    head = ["Environment"]
    for v in variants:
        ours_h, paper_h = _column_name(table, v)
        head.append(f"{paper.label(v)} ({ours_h})" if ours_h else paper.label(v))
        if with_paper:
            head.append(f"{paper.label(v)} (paper, {paper_h})")
    lines = [
        f"**{title}** — final average return ± 2 std over seeds "
        f"(std: {std_note(ddof)}; final = last evaluation of each seed; "
        "n = number of seeds, then the smallest final env step among them; "
        "a column header gives the env step of the final returns of its seeds "
        "(a range when they differ)"
        + (
            f"; the paper's columns are at {fmt_horizon(paper.TOTAL_STEPS)} steps"
            if with_paper
            else ""
        )
        + "; bold = best mean of the row"
        + (", separately for this run and for the paper's Table 2" if with_paper else "")
        + ").",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "|".join(["---"] + [":---:"] * (len(head) - 1)) + "|",
    ]
    for task, entries in _table_rows(table, variants, with_paper):
        cells = [task]
        for c, bold, p, p_bold in entries:
            if c is None:
                cells.append("—")
            else:
                m, s = fmt_num(c.mean, decimals), fmt_num(c.two_std, decimals)
                val = f"**{m} ± {s}**" if bold else f"{m} ± {s}"
                cells.append(f"{val} (n={c.n}, {fmt_steps(c.min_step)})")
            if with_paper:
                if p is None:
                    cells.append("—")
                else:
                    pv = f"{p.mean:.0f} ± {p.two_std:.0f}"
                    cells.append(f"**{pv}**" if p_bold else pv)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def table2_latex(
    table: dict[str, dict[str, Cell]],
    variants: Sequence[str] = paper.DISTS,
    ddof: int = DEFAULT_DDOF,
    decimals: int = 0,
    with_paper: bool = True,
    caption: str | None = None,
    label: str = "tab:reproduced_rewards",
) -> str:
    """LaTeX version of Table 2 in the paper's style (``$m \\pm s$``, bold best)."""
    spec = "c|" + "|".join(["cc" if with_paper else "c"] * len(variants))
    top = [r"\textbf{Environment}"]
    sub = [""]
    for v in variants:
        name = tex_escape(paper.label(v))
        ours_h, paper_h = _column_name(table, v, latex=True)
        if with_paper:
            top.append(rf"\multicolumn{{2}}{{c}}{{\textbf{{{name}}}}}")
            sub += [f"ours ({ours_h})" if ours_h else "ours", f"paper ({paper_h})"]
        else:
            top.append(rf"\textbf{{{name}}} ({ours_h})" if ours_h else rf"\textbf{{{name}}}")
    if caption is None:
        caption = (
            r"Final average return $\pm$ $2$ standard deviations over seeds "
            f"({std_note(ddof)}); in brackets: number of seeds and smallest final "
            "environment step; in the header: the environment step of the final returns "
            "(ours: when all seeds of the column share it). Paper: Table 2 of the SAC-Beta "
            f"paper, at {fmt_horizon(paper.TOTAL_STEPS, latex=True)} steps."
        )

    def val(m: float, s: float, bold: bool) -> str:
        ms, ss = fmt_num(m, decimals), fmt_num(s, decimals)
        if bold:
            return rf"$\mathbf{{{ms}}} \pm \mathbf{{{ss}}}$"
        return rf"${ms} \pm {ss}$"

    lines = [
        r"\begin{table}[t]",
        r"    \centering",
        rf"    {{\begin{{tabular}}{{{spec}}}",
        "    " + " & ".join(top) + r" \\",
    ]
    if with_paper:
        lines.append("    " + " & ".join(sub) + r" \\")
    lines.append(r"    \hline \hline")
    for task, entries in _table_rows(table, variants, with_paper):
        cells = [task]
        for c, bold, p, p_bold in entries:
            if c is None:
                cells.append("--")
            else:
                cells.append(
                    val(c.mean, c.two_std, bold)
                    + rf" {{\scriptsize ({c.n}, {fmt_steps(c.min_step)})}}"
                )
            if with_paper:
                cells.append("--" if p is None else val(p.mean, p.two_std, p_bold))
        lines.append("    " + " & ".join(cells) + r" \\")
    lines += [
        r"    \hline",
        r"    \end{tabular}}",
        r"    \vspace{.5em}",
        rf"    \caption{{{caption}}}",
        rf"    \label{{{label}}}",
        r"\end{table}",
    ]
    return "\n".join(lines) + "\n"


def table2_json(table: dict[str, dict[str, Cell]], ddof: int) -> dict[str, Any]:
    """Machine-readable Table 2: our cells and the paper's, per task and variant."""
    out: dict[str, Any] = {
        "std": std_note(ddof),
        "ddof": ddof,
        "final": "test_return_mean of the last evaluation of each seed",
        "paper_env_step": paper.TOTAL_STEPS,
        "horizons": {
            v: column_horizon(table, v) for v in sorted({v for row in table.values() for v in row})
        },
        "tasks": {},
    }
    for task in ordered_tasks(set(table) | set(paper.TABLE2)):
        row: dict[str, Any] = {}
        for v in sorted(set(table.get(task, {})) | set(paper.TABLE2.get(task, {}))):
            c = table.get(task, {}).get(v)
            p = paper.TABLE2.get(task, {}).get(v)
            row[v] = {
                "ours": None if c is None else c.to_json(),
                "paper": None if p is None else {"mean": p.mean, "two_std": p.two_std},
                "bold": v in best_variants(table.get(task, {})),
            }
        out["tasks"][task] = row
    return out


def ablation_tables(
    grouped: dict[str, dict[str, list[Run]]], ddof: int = DEFAULT_DDOF, decimals: int = 0
) -> tuple[list[str], list[str]]:
    """Markdown and LaTeX tables of every ablation group (Fig. 2's final returns), each with
    its run status; a base run longer than its ablations enters with its first env steps."""
    md, tex = [], []
    for task, base, variants in ablation_groups(grouped):
        runs, cut = ablation_runs(grouped[task], base, variants)
        t = final_table({task: runs}, variants, ddof)
        title = group_title(task, base, variants) + cut_note(base, cut, grouped[task])
        md.append(table2_markdown(t, variants, ddof, decimals, False, title))
        status = {v: status_counts(c.statuses) for v, c in t.get(task, {}).items()}
        md.append("Run status: " + "; ".join(f"{paper.label(v)}: {s}" for v, s in status.items()))
        caption = (
            tex_escape(title)
            + r": final average return $\pm$ $2$ standard deviations over seeds "
            + f"({std_note(ddof)})."
        )
        label = f"tab:ablation_{task}_{base}".lower()
        tex.append(table2_latex(t, variants, ddof, decimals, False, caption, label))
    return md, tex
