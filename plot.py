#!/usr/bin/env python3
"""Figures, Table 2 and aggregate statistics of the SAC-Beta paper from a run tree.

Reads only ``{root}/{task}/{variant}/seed_{n}/progress.csv`` (and ``result.json``
where present) under ``--root`` (default ``experiments/``), and writes to
``--out`` (default ``{root}/figures/``):

* **Fig. 1** of the paper (``fig1_{task}.{png,pdf}`` per task and the panel
  figure ``fig1_mujoco.{png,pdf}``): test return vs. environment steps of
  SAC-Beta-AD, SAC-Beta-OMT, SAC-Normal and SAC-TanhNormal -- "average return
  +- 2 standard deviations over 5 random seeds, smoothed using a centered
  moving average with radius 1" (caption of Fig. 1).
* **Fig. 2** of the paper (``fig2_ablation_Ant-v4.{png,pdf}``): SAC-Beta-OMT
  and its ``-no_clip``, ``-non_concave``, ``-softplus`` ablations on Ant-v4,
  drawn the same way (caption of Fig. 2).
* **Table 2** of the paper (``table2.{md,tex,json}``): final average return
  +- 2 std over seeds per task x distribution next to the paper's numbers,
  with the number of seeds and the smallest final env step of each cell; plus
  the same for the ablation (``table_ablation.{md,tex}``).
* **Aggregate statistics** (``aggregate.{md,json}``, rliable): IQM and mean of
  normalised final scores with 95% stratified-bootstrap CIs, and the
  probability of improvement of SAC-Beta-AD / SAC-Beta-OMT over SAC-TanhNormal.
  This goes beyond the paper, which reports no aggregate.

Conventions (the paper states none of these, so they are choices made here):

* Seeds are aligned on ``env_step``; at each step the mean and std use the
  seeds that have that step, so a run that ended early (e.g. the diverging
  ``no_clip`` ablation, which the paper says "terminates prematurely after
  ~400k time steps") is drawn up to where it stopped; the legend gives the
  seed counts and the step where fewer seeds remain.
* Smoothing is applied to the aggregated mean and std curves (mean +- 2 *
  smoothed std), as in the Tianshou-derived plotter of the authors' code.
* std is the population standard deviation (``ddof=0``, ``np.std``), the
  convention of the authors' Tianshou-derived plotter, so that our ± 2 std
  bands and Table 2 cells compare with the paper's; ``--ddof 1`` gives the
  sample std, sqrt(n / (n - 1)) times wider (1.118x with 5 seeds). The tables
  and figures say which was used. With a single seed the std is undefined (for
  either choice) and printed as ``-``.
* "Final return" of a seed = ``test_return_mean`` of its last evaluation.
* Aggregate scores are normalised per task by the paper's SAC-TanhNormal
  final return on that task (Table 2: Ant-v4 5309, HalfCheetah-v4 12198,
  Hopper-v4 3316, Walker2d-v4 4198).

Problems with the data (missing, partial, malformed runs) produce a
``PlotWarning`` and the run is left out or drawn as far as it goes; the script
never fails because of the data. Warnings are also written to ``notes.txt``.
Bad input -- bad flags, or a ``--root`` that does not exist or is not a
directory -- is one line ``plot.py: error: ...`` on stderr and exit 2
(``harness.exits.EXIT_USAGE``), before anything is written.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import sys
import warnings
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import paper_results as paper
from harness.cli import OneLineParser
from harness.exits import EXIT_OK, EXIT_USAGE

#: The columns this script needs.
REQUIRED_COLUMNS = ("env_step", "test_return_mean")
#: Top-level directories of the root that are not tasks.
NON_TASK_DIRS = frozenset({"figures", "logs"})
#: std convention (``--ddof``): 0 = population std, ``np.std``, as the authors' plotter.
DEFAULT_DDOF = 0

COLORS = {
    "beta_ad": "#0072B2",
    "beta_omt": "#009E73",
    "normal": "#D55E00",
    "tanh_normal": "#CC79A7",
    "beta_omt-no_clip": "#D62728",
    "beta_omt-non_concave": "#7F3C8D",
    "beta_omt-softplus": "#E6A000",
}
FALLBACK_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#8c564b", "#7f7f7f", "#17becf")


class PlotWarning(UserWarning):
    """A problem with the data under the root: reported, then worked around."""


def warn(message: str) -> None:
    """Emit a :class:`PlotWarning`."""
    warnings.warn(message, PlotWarning, stacklevel=2)


# --------------------------------------------------------------------------- data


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


def _read_result(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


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
    result = _read_result(run_dir / "result.json")
    if result is None:
        status = "unfinished"
        if (run_dir / "result.json").exists():
            warn(f"{name}: unreadable result.json: treated as unfinished")
        warn(f"{name}: unfinished (no result.json): used up to env_step {int(steps[-1])}")
    else:
        status = str(result.get("status", "unknown"))
    return Run(task, variant, seed, run_dir, steps, returns, status, result)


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


def std(values: Sequence[float] | np.ndarray, ddof: int = DEFAULT_DDOF) -> float:
    """Standard deviation with ``ddof``; ``nan`` for fewer than 2 (or ``ddof + 1``) values.

    A single seed has no spread to report: ``nan`` (printed ``-``), not the 0 of ``np.std``.
    """
    x = np.asarray(values, dtype=float)
    if x.size < max(2, ddof + 1):
        return float("nan")
    return float(np.std(x, ddof=ddof))


def smooth(y: Sequence[float] | np.ndarray, radius: int = 1) -> np.ndarray:
    """Centred moving average with the given radius (window ``2 * radius + 1``).

    The window shrinks at the ends (mean over the available neighbours), as
    in the captions of Fig. 1 and Fig. 2 ("centered moving average with
    radius 1"). ``radius=0`` returns a copy.
    """
    y = np.asarray(y, dtype=float)
    if radius <= 0 or y.size == 0:
        return y.copy()
    csum = np.concatenate([[0.0], np.cumsum(y)])
    idx = np.arange(y.size)
    lo = np.maximum(idx - radius, 0)
    hi = np.minimum(idx + radius + 1, y.size)
    return (csum[hi] - csum[lo]) / (hi - lo)


@dataclass
class Curve:
    """Seed-aggregated learning curve of one variant on one task."""

    steps: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    n: np.ndarray
    seeds: list[int]
    seed_ends: dict[int, int] = field(default_factory=dict)

    @property
    def n_seeds(self) -> int:
        """Number of seeds contributing to the curve."""
        return len(self.seeds)

    def drop_step(self) -> int | None:
        """First env_step with fewer seeds than the maximum, if any."""
        below = np.nonzero(self.n < self.n.max())[0]
        after_max = below[below > int(np.argmax(self.n))]
        return int(self.steps[after_max[0]]) if after_max.size else None


def aggregate_curve(runs: Sequence[Run], ddof: int = DEFAULT_DDOF) -> Curve:
    """Mean and std of the test return over seeds at every env_step.

    Seeds are aligned on env_step; at each step only the seeds that have it
    are used (``n`` counts them). The std at a step with a single seed is
    ``nan`` (see :func:`std`). No smoothing here (see :func:`smooth`).
    """
    steps = np.unique(np.concatenate([r.env_step for r in runs]))
    mat = np.full((len(runs), steps.size), np.nan)
    for i, r in enumerate(runs):
        mat[i, np.searchsorted(steps, r.env_step)] = r.test_return
    n = np.sum(~np.isnan(mat), axis=0)
    mean = np.nanmean(mat, axis=0)
    sd = np.array([std(col[~np.isnan(col)], ddof) for col in mat.T])
    last = int(steps[-1])
    ends = {r.seed: r.final_step for r in runs if r.final_step < last}
    return Curve(steps, mean, sd, n, [r.seed for r in runs], ends)


@dataclass
class Cell:
    """Final-return statistics of one task x variant (a Table 2 cell)."""

    n: int
    seeds: list[int]
    finals: list[float]
    final_steps: list[int]
    statuses: list[str]
    mean: float
    std: float

    @property
    def two_std(self) -> float:
        """Two standard deviations, the +- of the paper's Table 2."""
        return 2.0 * self.std

    @property
    def min_step(self) -> int:
        """Smallest final env_step over the seeds of the cell."""
        return min(self.final_steps)

    def to_json(self) -> dict[str, Any]:
        """JSON-serialisable form (``nan`` becomes ``None``)."""

        def f(x: float) -> float | None:
            return None if math.isnan(x) else x

        return {
            "n_seeds": self.n,
            "seeds": self.seeds,
            "mean": self.mean,
            "std": f(self.std),
            "two_std": f(self.two_std),
            "min_final_env_step": self.min_step,
            "max_final_env_step": max(self.final_steps),
            "final_returns": self.finals,
            "final_env_steps": self.final_steps,
            "statuses": self.statuses,
        }


def final_cell(runs: Sequence[Run], ddof: int = DEFAULT_DDOF) -> Cell:
    """Final return (last evaluation of each seed) mean and std over seeds."""
    finals = [r.final_return for r in runs]
    return Cell(
        n=len(runs),
        seeds=[r.seed for r in runs],
        finals=finals,
        final_steps=[r.final_step for r in runs],
        statuses=[r.status for r in runs],
        mean=float(np.mean(finals)),
        std=std(finals, ddof),
    )


def final_table(
    grouped: dict[str, dict[str, list[Run]]], variants: Sequence[str], ddof: int = DEFAULT_DDOF
) -> dict[str, dict[str, Cell]]:
    """``{task: {variant: Cell}}`` for the given variants (cells without runs absent)."""
    table: dict[str, dict[str, Cell]] = {}
    for task in ordered_tasks(grouped):
        row = {v: final_cell(grouped[task][v], ddof) for v in variants if v in grouped[task]}
        if row:
            table[task] = row
    return table


def best_variants(row: dict[str, Cell]) -> set[str]:
    """Variants with the highest mean final return in a row (ties all win)."""
    if not row:
        return set()
    best = max(c.mean for c in row.values())
    return {v for v, c in row.items() if c.mean == best}


# ------------------------------------------------------------------------- tables


def _fmt_num(x: float, decimals: int) -> str:
    if math.isnan(x):
        return "-"
    s = f"{x:.{decimals}f}"
    return "0" if decimals == 0 and s == "-0" else s


def _fmt_steps(step: int) -> str:
    return f"{step / 1000:g}k" if step >= 1000 else str(step)


_SUPERSCRIPT = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")


def fmt_horizon(step: int, latex: bool = False) -> str:
    """An env step in the paper's style: ``15000`` -> ``1.5×10⁴``, ``10**6`` -> ``10⁶``.

    ``latex=True`` gives ``$1.5\\times10^{4}$``. Steps below 10 are printed as they are.
    """
    step = int(step)
    if step < 10:
        return f"${step}$" if latex else str(step)
    e = int(math.floor(math.log10(step)))
    mant = f"{step / 10**e:.6g}"
    if latex:
        return "$" + ("" if mant == "1" else mant + r"\times") + f"10^{{{e}}}$"
    return ("" if mant == "1" else mant + "×") + "10" + str(e).translate(_SUPERSCRIPT)


def column_horizon(table: dict[str, dict[str, Cell]], variant: str) -> int | None:
    """The env step of every final evaluation of ``variant`` in ``table``, if they share one.

    ``None`` when the variant has no cell or its seeds end at different steps.
    """
    steps = {s for row in table.values() if variant in row for s in row[variant].final_steps}
    return steps.pop() if len(steps) == 1 else None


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


def _std_note(ddof: int) -> str:
    """Which std the numbers use, for captions and table notes."""
    if ddof == 0:
        return "population std (ddof=0, np.std: the convention of the paper's plotter)"
    if ddof == 1:
        return (
            "sample std (ddof=1), sqrt(n/(n-1)) times the paper's population std "
            "(1.118x with 5 seeds)"
        )
    return f"std with ddof={ddof}"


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
        f"(std: {_std_note(ddof)}; final = last evaluation of each seed; "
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
                m, s = _fmt_num(c.mean, decimals), _fmt_num(c.two_std, decimals)
                val = f"**{m} ± {s}**" if bold else f"{m} ± {s}"
                cells.append(f"{val} (n={c.n}, {_fmt_steps(c.min_step)})")
            if with_paper:
                if p is None:
                    cells.append("—")
                else:
                    pv = f"{p.mean:.0f} ± {p.two_std:.0f}"
                    cells.append(f"**{pv}**" if p_bold else pv)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _tex_escape(s: str) -> str:
    return s.replace("_", r"\_")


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
        name = _tex_escape(paper.label(v))
        ours_h, paper_h = _column_name(table, v, latex=True)
        if with_paper:
            top.append(rf"\multicolumn{{2}}{{c}}{{\textbf{{{name}}}}}")
            sub += [f"ours ({ours_h})" if ours_h else "ours", f"paper ({paper_h})"]
        else:
            top.append(rf"\textbf{{{name}}} ({ours_h})" if ours_h else rf"\textbf{{{name}}}")
    if caption is None:
        caption = (
            r"Final average return $\pm$ $2$ standard deviations over seeds "
            f"({_std_note(ddof)}); in brackets: number of seeds and smallest final "
            "environment step; in the header: the environment step of the final returns "
            "(ours: when all seeds of the column share it). Paper: Table 2 of the SAC-Beta "
            f"paper, at {fmt_horizon(paper.TOTAL_STEPS, latex=True)} steps."
        )

    def val(m: float, s: float, bold: bool) -> str:
        ms, ss = _fmt_num(m, decimals), _fmt_num(s, decimals)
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
                    + rf" {{\scriptsize ({c.n}, {_fmt_steps(c.min_step)})}}"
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
        "std": _std_note(ddof),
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


# ------------------------------------------------------------ aggregate (rliable)


@contextmanager
def _global_numpy_seed(seed: int) -> Iterator[None]:
    """Seed numpy's global RNG (rliable's bootstrap draws from it) and restore it."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def score_matrix(
    table: dict[str, dict[str, Cell]], variant: str, tasks: Sequence[str]
) -> np.ndarray:
    """Normalised final scores ``(runs, tasks)`` of ``variant``.

    Each task's scores are divided by the paper's SAC-TanhNormal final return
    (Table 2). When tasks have different numbers of seeds, every task keeps
    its lowest-numbered ``k`` seeds, ``k`` = the smallest count.
    """
    cells = [table[t][variant] for t in tasks]
    k = min(c.n for c in cells)
    cols = []
    for t, c in zip(tasks, cells):
        order = np.argsort(c.seeds)[:k]
        norm = paper.normaliser(t)
        assert norm is not None
        cols.append(np.asarray(c.finals, dtype=float)[order] / norm)
    return np.stack(cols, axis=1)


def aggregate_statistics(
    table: dict[str, dict[str, Cell]],
    reps: int = 2000,
    seed: int = 0,
    variants: Sequence[str] = paper.DISTS,
    baseline: str = paper.NORMALISER_DIST,
    improvers: Sequence[str] = ("beta_ad", "beta_omt"),
    min_seeds: int = 2,
) -> dict[str, Any]:
    """IQM, mean (95% stratified bootstrap CIs) and probability of improvement.

    Uses rliable on final scores normalised by the paper's SAC-TanhNormal
    final return per task (see :func:`score_matrix`). Only the paper's tasks
    with >= ``min_seeds`` seeds of a variant enter that variant's aggregate;
    the tasks used are listed per entry. The bootstrap is reproducible: numpy's
    global RNG is seeded with ``seed`` before each estimate (and restored).
    What cannot be computed (fewer than ``min_seeds`` seeds, no task) is
    skipped with a warning.
    """
    from rliable import library as rly
    from rliable import metrics

    out: dict[str, Any] = {
        "normalisation": "final return / paper's SAC-TanhNormal final return (Table 2) "
        "on the same task: " + ", ".join(f"{t} {paper.normaliser(t):.0f}" for t in paper.TASKS),
        "bootstrap": {"method": "stratified, percentile", "reps": reps, "seed": seed},
        "confidence": 0.95,
        "variants": {},
        "probability_of_improvement": {},
    }

    def usable(v: str) -> list[str]:
        return [t for t in paper.TASKS if v in table.get(t, {}) and table[t][v].n >= min_seeds]

    def ci(point: Any, interval: Any) -> dict[str, Any]:
        return {
            "point": float(np.ravel(point)[0]),
            "ci": [float(np.ravel(interval)[0]), float(np.ravel(interval)[1])],
        }

    for v in variants:
        tasks = usable(v)
        if not tasks:
            if any(v in row for row in table.values()):
                warn(f"aggregate: {v} has no paper task with >= {min_seeds} seeds: skipped")
            continue
        if len(tasks) < 2:
            warn(f"aggregate: {v} has only {len(tasks)} task ({tasks[0]}): a per-task estimate")
        scores = score_matrix(table, v, tasks)
        if len({table[t][v].n for t in tasks}) > 1:
            warn(
                f"aggregate: {v} has different seed counts per task; "
                f"{scores.shape[0]} seeds per task used"
            )
        entry: dict[str, Any] = {"tasks": tasks, "runs_per_task": int(scores.shape[0])}
        for name, fn in (
            ("iqm", metrics.aggregate_iqm),
            ("mean", metrics.aggregate_mean),
        ):
            with _global_numpy_seed(seed):
                pt, iv = rly.get_interval_estimates(
                    {v: scores}, lambda s, fn=fn: np.array([fn(s)]), reps=reps
                )
            entry[name] = ci(pt[v], iv[v])
        out["variants"][v] = entry

    for x in improvers:
        key = f"P({x} > {baseline})"
        tasks = [t for t in usable(x) if t in usable(baseline)]
        if not tasks:
            if any(x in row for row in table.values()) or any(
                baseline in row for row in table.values()
            ):
                warn(f"aggregate: {key}: no common task with >= {min_seeds} seeds each: skipped")
            continue
        sx, sy = score_matrix(table, x, tasks), score_matrix(table, baseline, tasks)
        with _global_numpy_seed(seed):
            pt, iv = rly.get_interval_estimates(
                {key: [sx, sy]},
                lambda a, b: np.array([metrics.probability_of_improvement(a, b)]),
                reps=reps,
            )
        out["probability_of_improvement"][key] = {
            "tasks": tasks,
            "runs_per_task": [int(sx.shape[0]), int(sy.shape[0])],
            **ci(pt[key], iv[key]),
        }
    return out


def aggregate_markdown(agg: dict[str, Any]) -> str:
    """Markdown rendering of :func:`aggregate_statistics`."""
    b = agg["bootstrap"]
    lines = [
        (
            "**Aggregate statistics** (rliable; not in the paper). Scores: "
            f"{agg['normalisation']}. 95% CIs: {b['method']} bootstrap, "
            f"{b['reps']} reps, seed {b['seed']}."
        ),
        "",
    ]
    if agg["variants"]:
        lines += [
            "| Variant | IQM [95% CI] | Mean [95% CI] | Tasks | Seeds/task |",
            "|---|:---:|:---:|---|:---:|",
        ]
        for v, e in agg["variants"].items():
            iqm, mean = e["iqm"], e["mean"]
            lines.append(
                f"| {paper.label(v)} | {iqm['point']:.3f} [{iqm['ci'][0]:.3f}, "
                f"{iqm['ci'][1]:.3f}] | {mean['point']:.3f} [{mean['ci'][0]:.3f}, "
                f"{mean['ci'][1]:.3f}] | {', '.join(e['tasks'])} | {e['runs_per_task']} |"
            )
    else:
        lines.append("No variant has enough seeds for aggregate statistics.")
    lines.append("")
    if agg["probability_of_improvement"]:
        lines += ["| Comparison | P(improvement) [95% CI] | Tasks |", "|---|:---:|---|"]
        for k, e in agg["probability_of_improvement"].items():
            lines.append(
                f"| {k} | {e['point']:.3f} [{e['ci'][0]:.3f}, {e['ci'][1]:.3f}] "
                f"| {', '.join(e['tasks'])} |"
            )
    else:
        lines.append("Probability of improvement: not enough seeds.")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------- the paper's claims

#: The three claims of the paper (Results and Discussion, Conclusion) and the rules by which
#: ``claims.md`` gives each a verdict. ``docs/claims.md`` quotes this text verbatim (a test
#: checks it), so this constant is the one source of truth.
CLAIM_RULES = """\
Statistic: the probability of improvement P(X > Y) of rliable
(`metrics.probability_of_improvement`: the Mann-Whitney U statistic of X's
final returns against Y's, i.e. the share of seed pairs in which X's final
return is higher, ties counting 1/2, averaged over tasks), with its 95%
stratified percentile bootstrap CI [lo, hi] (seeds resampled within each
task and variant; `--bootstrap-reps` and `--bootstrap-seed`, the settings
of aggregate.md). The final return of a seed is the test_return_mean of
its last recorded evaluation, at whatever env step that is: horizons may
differ across variants, and every number names the env step of the final
returns of each variant it uses. Diverged and unfinished runs count with
their last evaluation (their numbers are given). A task enters a
comparison when both variants have >= 2 seeds there; across tasks, each
task keeps each variant's k lowest-numbered seeds, k being that variant's
smallest seed count over those tasks. "The CI contains 0.5" means
lo <= 0.5 <= hi. A comparison that cannot be made is listed as skipped and
left out of the combinations below; a claim none of whose comparisons can
be made is "not checked".

Claim 1. SAC-Beta-AD and SAC-Beta-OMT perform alike: P(beta_ad > beta_omt).
  supported    when the CI contains 0.5 and lies within [0.25, 0.75]
               (lo >= 0.25 and hi <= 0.75);
  contradicted when the CI excludes 0.5 (hi < 0.5 or lo > 0.5);
  undecided    otherwise (the CI contains 0.5 but reaches beyond
               [0.25, 0.75]: too few seeds to say).
  The claim's verdict is this rule applied to the across-task CI; the
  per-task verdicts are shown beside it.

Claim 2. The Beta policies are competitive with SAC-TanhNormal:
  P(beta_ad > tanh_normal) and P(beta_omt > tanh_normal), each:
  supported    when hi >= 0.5 and lo >= 0.25 (not clearly worse and not
               far worse; clearly better counts as competitive);
  contradicted when hi < 0.5 (SAC-TanhNormal clearly better);
  undecided    otherwise (hi >= 0.5 but lo < 0.25).
  Each comparison's verdict is the rule applied to its across-task CI; the
  claim's verdict combines the two: contradicted if either is
  contradicted, supported if both are supported, else undecided.

Claim 3. SAC-Normal fails on every task: on each task, P(X > normal) for
  every bounded variant X present (beta_ad, beta_omt, tanh_normal):
  supported on a task    when every CI has lo > 0.5;
  contradicted on a task when some CI has hi < 0.5;
  undecided on a task    otherwise.
  The claim's verdict: supported if supported on every task present,
  contradicted if contradicted on any, else undecided. The across-task
  P(X > normal) is shown but not used. A separate check line per task, not
  part of the verdict: whether SAC-Normal's mean final return lies inside
  the paper's Table 2 cell for SAC-Normal, [mean - 2 std, mean + 2 std] as
  printed (the paper's "+-" is two standard deviations over 5 seeds, at
  10^6 steps; paper_results.TABLE2).
"""

SUPPORTED, CONTRADICTED, UNDECIDED, NOT_CHECKED = (
    "supported",
    "contradicted",
    "undecided",
    "not checked",
)
#: The bounded variants of claim 3 (actions inside [-1, 1] by construction).
BOUNDED_DISTS = ("beta_ad", "beta_omt", "tanh_normal")
#: Fewest seeds per variant and task for a comparison (as the aggregate statistics).
CLAIM_MIN_SEEDS = 2


def verdict_alike(ci: Sequence[float]) -> str:
    """Claim 1's rule on the CI of P(X > Y): "alike" when it holds 0.5 inside [0.25, 0.75]."""
    lo, hi = float(ci[0]), float(ci[1])
    if hi < 0.5 or lo > 0.5:
        return CONTRADICTED
    return SUPPORTED if lo >= 0.25 and hi <= 0.75 else UNDECIDED


def verdict_competitive(ci: Sequence[float]) -> str:
    """Claim 2's rule on the CI of P(Beta > TanhNormal): not clearly worse, not far worse."""
    lo, hi = float(ci[0]), float(ci[1])
    if hi < 0.5:
        return CONTRADICTED
    return SUPPORTED if lo >= 0.25 else UNDECIDED


def verdict_better(ci: Sequence[float]) -> str:
    """Claim 3's rule on the CI of P(X > Normal): X clearly better, or Normal clearly better."""
    lo, hi = float(ci[0]), float(ci[1])
    if lo > 0.5:
        return SUPPORTED
    return CONTRADICTED if hi < 0.5 else UNDECIDED


def combine_verdicts(verdicts: Iterable[str]) -> str:
    """contradicted if any is, supported if all are (and there is one), else undecided.

    ``not checked`` entries are left out; with none left the result is ``not checked``.
    """
    vs = [v for v in verdicts if v != NOT_CHECKED]
    if not vs:
        return NOT_CHECKED
    if CONTRADICTED in vs:
        return CONTRADICTED
    return SUPPORTED if all(v == SUPPORTED for v in vs) else UNDECIDED


ScoresByTask = Mapping[str, Sequence[float] | np.ndarray]


@dataclass(frozen=True)
class Comparison:
    """P(x > y) on ``tasks`` with its bootstrap CI and the verdict of a claim's rule."""

    x: str
    y: str
    tasks: tuple[str, ...]
    point: float
    ci: tuple[float, float]
    verdict: str
    n_x: int
    n_y: int

    @property
    def key(self) -> str:
        """``P(x > y)``."""
        return f"P({self.x} > {self.y})"


def probability_of_improvement(
    x: ScoresByTask, y: ScoresByTask, reps: int = 2000, seed: int = 0
) -> tuple[float, tuple[float, float], tuple[str, ...], int, int]:
    """rliable's P(X > Y) over the tasks of both ``x`` and ``y``, with a 95% stratified CI.

    ``x`` and ``y`` map a task to the final returns of its seeds (in seed order). Tasks
    where either has fewer than :data:`CLAIM_MIN_SEEDS` are left out; each remaining task
    keeps each side's first ``k`` scores, ``k`` = that side's smallest count. The
    bootstrap seeds numpy's global RNG with ``seed`` (restored afterwards), as
    :func:`aggregate_statistics` does, so a P over the same tasks equals aggregate.md's.
    Returns ``(point, (lo, hi), tasks, k_x, k_y)``; raises ``ValueError`` with no task.
    """
    from rliable import library as rly
    from rliable import metrics

    tasks = [t for t in x if t in y and min(len(x[t]), len(y[t])) >= CLAIM_MIN_SEEDS]
    if not tasks:
        raise ValueError(f"no task with >= {CLAIM_MIN_SEEDS} seeds of both")
    kx, ky = min(len(x[t]) for t in tasks), min(len(y[t]) for t in tasks)
    sx = np.stack([np.asarray(x[t], dtype=float)[:kx] for t in tasks], axis=1)
    sy = np.stack([np.asarray(y[t], dtype=float)[:ky] for t in tasks], axis=1)
    with _global_numpy_seed(seed):
        pt, iv = rly.get_interval_estimates(
            {"p": [sx, sy]},
            lambda a, b: np.array([metrics.probability_of_improvement(a, b)]),
            reps=reps,
        )
    lo, hi = float(np.ravel(iv["p"])[0]), float(np.ravel(iv["p"])[1])
    return float(np.ravel(pt["p"])[0]), (lo, hi), tuple(tasks), kx, ky


def compare(
    x_name: str,
    y_name: str,
    x: ScoresByTask,
    y: ScoresByTask,
    rule: Any,
    reps: int = 2000,
    seed: int = 0,
) -> Comparison | None:
    """P(x > y) with CI and ``rule(ci)``; ``None`` when no task has enough seeds of both."""
    try:
        point, ci, tasks, kx, ky = probability_of_improvement(x, y, reps, seed)
    except ValueError:
        return None
    return Comparison(x_name, y_name, tasks, point, ci, rule(ci), kx, ky)


@dataclass
class ClaimResult:
    """A claim checked: comparisons per task and across tasks, and the verdicts."""

    number: int
    title: str
    verdict: str
    per_task: dict[str, list[Comparison]] = field(default_factory=dict)
    task_verdicts: dict[str, str] = field(default_factory=dict)
    across: list[Comparison] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)


def _per_task_and_across(
    pairs: Sequence[tuple[str, str]],
    scores: Mapping[str, ScoresByTask],
    rule: Any,
    reps: int,
    seed: int,
) -> tuple[dict[str, list[Comparison]], list[Comparison], list[str]]:
    per_task: dict[str, list[Comparison]] = {}
    across: list[Comparison] = []
    skipped: list[str] = []
    for xn, yn in pairs:
        x, y = scores.get(xn, {}), scores.get(yn, {})
        tasks = [t for t in ordered_tasks(set(x) | set(y))]
        for t in tasks:
            c = compare(
                xn, yn, {t: x[t]} if t in x else {}, {t: y[t]} if t in y else {}, rule, reps, seed
            )
            if c is None:
                nx, ny = len(x.get(t, ())), len(y.get(t, ()))
                skipped.append(f"P({xn} > {yn}) on {t}: seeds {xn} {nx}, {yn} {ny}")
            else:
                per_task.setdefault(t, []).append(c)
        c = compare(xn, yn, x, y, rule, reps, seed)
        if c is None:
            if not tasks or not x or not y:
                absent = " and ".join(n for n, d in ((xn, x), (yn, y)) if not d)
                skipped.append(f"P({xn} > {yn}): no runs of {absent}")
        else:
            across.append(c)
    return per_task, across, skipped


def claim_alike(
    beta_ad: ScoresByTask, beta_omt: ScoresByTask, reps: int = 2000, seed: int = 0
) -> ClaimResult:
    """Claim 1 (Beta-AD and Beta-OMT perform alike), by :data:`CLAIM_RULES`.

    Inputs: per task, the final returns of the seeds of each variant.
    """
    scores = {"beta_ad": beta_ad, "beta_omt": beta_omt}
    per_task, across, skipped = _per_task_and_across(
        [("beta_ad", "beta_omt")], scores, verdict_alike, reps, seed
    )
    verdict = across[0].verdict if across else NOT_CHECKED
    tv = {t: cs[0].verdict for t, cs in per_task.items()}
    title = "SAC-Beta-AD and SAC-Beta-OMT perform alike"
    return ClaimResult(1, title, verdict, per_task, tv, across, skipped)


def claim_competitive(
    beta_ad: ScoresByTask,
    beta_omt: ScoresByTask,
    tanh_normal: ScoresByTask,
    reps: int = 2000,
    seed: int = 0,
) -> ClaimResult:
    """Claim 2 (the Beta policies are competitive with TanhNormal), by :data:`CLAIM_RULES`."""
    scores = {"beta_ad": beta_ad, "beta_omt": beta_omt, "tanh_normal": tanh_normal}
    pairs = [("beta_ad", "tanh_normal"), ("beta_omt", "tanh_normal")]
    per_task, across, skipped = _per_task_and_across(pairs, scores, verdict_competitive, reps, seed)
    tv = {t: combine_verdicts(c.verdict for c in cs) for t, cs in per_task.items()}
    verdict = combine_verdicts(c.verdict for c in across)
    title = "The Beta policies are competitive with SAC-TanhNormal"
    return ClaimResult(2, title, verdict, per_task, tv, across, skipped)


def claim_normal_fails(
    bounded: Mapping[str, ScoresByTask],
    normal: ScoresByTask,
    reps: int = 2000,
    seed: int = 0,
) -> ClaimResult:
    """Claim 3 (SAC-Normal fails on every task), by :data:`CLAIM_RULES`.

    ``bounded`` maps each bounded variant (``beta_ad``, ``beta_omt``, ``tanh_normal``)
    to its per-task final returns.
    """
    scores = {**bounded, "normal": normal}
    pairs = [(v, "normal") for v in BOUNDED_DISTS if v in bounded]
    per_task, across, skipped = _per_task_and_across(pairs, scores, verdict_better, reps, seed)
    tv = {t: combine_verdicts(c.verdict for c in cs) for t, cs in per_task.items()}
    verdict = combine_verdicts(tv.values())
    if not pairs:
        skipped.append("no runs of a bounded variant (beta_ad, beta_omt, tanh_normal)")
    elif not normal:
        skipped = [f"no runs of normal (of {', '.join(v for v, _ in pairs)}: yes)"]
    title = "SAC-Normal fails on every task"
    return ClaimResult(3, title, verdict, per_task, tv, across, skipped)


def seed_scores(table: dict[str, dict[str, Cell]], variant: str) -> dict[str, np.ndarray]:
    """``{task: final returns of variant's seeds, in seed order}`` from a Table 2 table."""
    out = {}
    for task, row in table.items():
        if variant in row:
            c = row[variant]
            out[task] = np.asarray(c.finals, dtype=float)[np.argsort(c.seeds)]
    return out


def check_claims(
    table: dict[str, dict[str, Cell]], reps: int = 2000, seed: int = 0
) -> list[ClaimResult]:
    """The three claims on the final returns of ``table`` (see :data:`CLAIM_RULES`)."""
    s = {v: seed_scores(table, v) for v in paper.DISTS}
    return [
        claim_alike(s["beta_ad"], s["beta_omt"], reps, seed),
        claim_competitive(s["beta_ad"], s["beta_omt"], s["tanh_normal"], reps, seed),
        claim_normal_fails({v: s[v] for v in BOUNDED_DISTS if s[v]}, s["normal"], reps, seed),
    ]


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


# ------------------------------------------------------------------------ figures


def _color(variant: str, index: int) -> str:
    return COLORS.get(variant, FALLBACK_COLORS[index % len(FALLBACK_COLORS)])


def curve_label(variant: str, curve: Curve, panel_end: int | None = None) -> str:
    """Legend text: paper name, seed count, where fewer seeds remain, and the horizon.

    The horizon (last env step of the curve, e.g. ``to 1.5×10⁴``) is given when the
    curve ends before ``panel_end`` (the last env step of the longest curve of its
    panel), so a variant run for fewer steps reads as such.
    """
    end = int(curve.steps[-1])
    horizon = f"; to {fmt_horizon(end)}" if panel_end is not None and end < panel_end else ""
    drop = curve.drop_step()
    if drop is None:
        return f"{paper.label(variant)} (n={curve.n_seeds}{horizon})"
    low = int(curve.n[curve.steps >= drop].min())
    return (
        f"{paper.label(variant)} (n={curve.n_seeds}; fewer from {_fmt_steps(drop)}, "
        f"min {low}{horizon})"
    )


def draw_panel(
    ax: Any,
    task: str,
    by_variant: dict[str, list[Run]],
    variants: Sequence[str],
    ddof: int = DEFAULT_DDOF,
    radius: int = 1,
) -> list[str]:
    """Draw smoothed mean ± 2 std curves of ``variants`` on ``ax`` (Fig. 1/2 style).

    Returns notes about seeds that ended early (also shown in the legend and
    with an ``x`` at their last step).
    """
    notes = []
    curves = {v: aggregate_curve(by_variant[v], ddof) for v in variants if by_variant.get(v)}
    panel_end = max((int(c.steps[-1]) for c in curves.values()), default=None)
    for i, v in enumerate(variants):
        if v not in curves:
            continue
        c = curves[v]
        # a curve shorter than the window is drawn as measured: smoothing it would only
        # average its few points together (SAC-Normal's 1.5e4 curve has two)
        r = radius if c.steps.size >= 2 * radius + 1 else 0
        m = smooth(c.mean, r)
        s = smooth(np.nan_to_num(c.std, nan=0.0), r)
        color = _color(v, i)
        ax.plot(c.steps, m, color=color, lw=1.3, label=curve_label(v, c, panel_end))
        ax.fill_between(c.steps, m - 2 * s, m + 2 * s, color=color, alpha=0.2, lw=0)
        if c.steps.size == 1:  # one evaluation: no line to draw
            ax.errorbar(c.steps, m, yerr=2 * s, fmt="o", color=color, ms=4, capsize=2)
        if panel_end is not None and int(c.steps[-1]) < panel_end:
            # a shorter horizon: a dot at the unsmoothed final mean (the Table 2 value)
            ax.plot([c.steps[-1]], [c.mean[-1]], "o", color=color, ms=4)
            notes.append(
                f"{task}/{v}: runs to env_step {int(c.steps[-1])} "
                f"(the panel to {panel_end}): a shorter curve"
            )
        if c.seed_ends:
            ends = np.array(sorted(set(c.seed_ends.values())))
            ax.plot(ends, np.interp(ends, c.steps, m), "x", color=color, ms=5)
            for sd, end in sorted(c.seed_ends.items()):
                notes.append(
                    f"{task}/{v}: seed {sd} ends at env_step {end} "
                    f"(curve continues with the remaining seeds)"
                )
    ax.set_title(task)
    ax.set_xlabel("Environment steps")
    ax.set_ylabel("Average test return")
    ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=6, loc="best")
    return notes


def figure_note(ddof: int, radius: int) -> str:
    """Footnote of Fig. 1/2: what the curves and the bands are."""
    return (
        f"Mean ± 2 std over seeds; std: {_std_note(ddof)}; "
        f"curves smoothed by a centred moving average of radius {radius} "
        "(a curve shorter than the window as measured)."
    )


def _save(fig: Any, out: Path, stem: str, formats: Sequence[str]) -> list[Path]:
    paths = []
    for fmt in formats:
        path = out / f"{stem}.{fmt}"
        fig.savefig(path, dpi=200 if fmt == "png" else None, bbox_inches="tight")
        paths.append(path)
    return paths


def make_figures(
    grouped: dict[str, dict[str, list[Run]]],
    out: Path,
    ddof: int = DEFAULT_DDOF,
    radius: int = 1,
    formats: Sequence[str] = ("png", "pdf"),
) -> tuple[list[Path], list[str]]:
    """Write Fig. 1 (per task and all tasks) and Fig. 2 (ablations); return paths, notes.

    Every figure carries a footnote with the band's definition (:func:`figure_note`).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written: list[Path] = []
    notes: list[str] = []

    def figure(
        stem: str, size: tuple[float, float], draw: Any, grid: tuple[int, int] = (1, 1)
    ) -> None:
        nrow, ncol = grid
        fig, axes = plt.subplots(
            nrow, ncol, figsize=(size[0] * ncol, size[1] * nrow), squeeze=False
        )
        try:
            draw(axes)
            fig.tight_layout()
            fig.text(
                0.5, 0.0, figure_note(ddof, radius), ha="center", va="top", fontsize=6, wrap=True
            )
            written.extend(_save(fig, out, stem, formats))
        except Exception as exc:  # noqa: BLE001 - a figure must not stop the rest
            warn(f"{stem}: could not be drawn ({type(exc).__name__}: {exc}): skipped")
        finally:
            plt.close(fig)

    fig1_tasks = [t for t in ordered_tasks(grouped) if any(v in grouped[t] for v in paper.DISTS)]
    if not fig1_tasks:
        warn("Fig. 1: no runs of beta_ad/beta_omt/normal/tanh_normal: skipped")
    for task in fig1_tasks:

        def one(axes: Any, task: str = task) -> None:
            notes.extend(draw_panel(axes[0, 0], task, grouped[task], paper.DISTS, ddof, radius))

        figure(f"fig1_{task}", (4.2, 3.2), one)
    if fig1_tasks:
        ncol = min(4, len(fig1_tasks))
        nrow = math.ceil(len(fig1_tasks) / ncol)

        def panels(axes: Any) -> None:
            for ax, task in zip(axes.flat, fig1_tasks):
                draw_panel(ax, task, grouped[task], paper.DISTS, ddof, radius)
            for ax in list(axes.flat)[len(fig1_tasks) :]:
                ax.set_visible(False)

        figure("fig1_mujoco", (4.2, 3.2), panels, (nrow, ncol))
        missing = [t for t in paper.TASKS if t not in fig1_tasks]
        if missing:
            warn(f"Fig. 1: no runs for {', '.join(missing)}: panels left out")

    groups = ablation_groups(grouped)
    if grouped and not groups:
        warn(
            f"Fig. 2: no ablation runs ({paper.ABLATION_DIST}-<ablation>) "
            f"on {paper.ABLATION_TASK}: skipped"
        )
    for task, base, variants in groups:

        def ablation(axes: Any, task: str = task, base: str = base, vs: Any = variants) -> None:
            ax = axes[0, 0]
            notes.extend(draw_panel(ax, task, grouped[task], vs, ddof, radius))
            ax.set_title(group_title(task, base, vs, figure_ref=False))

        stem = f"fig2_ablation_{task}" + ("" if base == paper.ABLATION_DIST else f"_{base}")
        figure(stem, (5.0, 3.6), ablation)
    return written, notes


def group_title(task: str, base: str, variants: Sequence[str], figure_ref: bool = True) -> str:
    """ "Ablation of X on T (Fig. 2)" when every variant is the paper's ablation of ``base``,
    else "Variants of X on T" (e.g. ``beta_omt-bf16``, ``--precision bf16``)."""
    known = {base, *(f"{base}-{a}" for a in paper.ABLATIONS)}
    if set(variants) <= known:
        return f"Ablation of {paper.label(base)} on {task}" + (" (Fig. 2)" if figure_ref else "")
    return f"Variants of {paper.label(base)} on {task}"


def ablation_groups(
    grouped: dict[str, dict[str, list[Run]]],
) -> list[tuple[str, str, list[str]]]:
    """``(task, base dist, variants)`` of each task x dist that has ablation runs.

    Variants are the base dist then its ``dist-<ablation>`` variants (the
    paper's order first). Only tasks/dists with at least one ablation variant.
    """
    groups = []
    for task in ordered_tasks(grouped):
        names = set(grouped[task])
        bases = sorted({n.split("-", 1)[0] for n in names if "-" in n})
        bases.sort(key=lambda b: b != paper.ABLATION_DIST)
        for base in bases:
            abl = sorted(n for n in names if n.startswith(base + "-"))
            known = [f"{base}-{a}" for a in paper.ABLATIONS]
            abl = [n for n in known if n in abl] + [n for n in abl if n not in known]
            groups.append((task, base, ([base] if base in names else []) + abl))
    return groups


# --------------------------------------------------------------------------- main


def build_parser() -> argparse.ArgumentParser:
    """Command-line interface of ``plot.py``."""
    p = OneLineParser(description="Fig. 1, Fig. 2, Table 2 and rliable aggregates from a run tree.")
    p.add_argument("--root", default="experiments", help="run tree (default: experiments)")
    p.add_argument("--out", default=None, help="output dir (default: {root}/figures)")
    p.add_argument("--bootstrap-reps", type=int, default=2000, help="bootstrap reps (2000)")
    p.add_argument("--bootstrap-seed", type=int, default=0, help="bootstrap RNG seed (0)")
    p.add_argument(
        "--ddof",
        type=int,
        default=DEFAULT_DDOF,
        choices=(0, 1),
        help="std estimator: 0 = population std, np.std, as the paper's plotter (default); "
        "1 = sample std",
    )
    p.add_argument("--smooth-radius", type=int, default=1, help="moving-average radius (1)")
    p.add_argument("--decimals", type=int, default=0, help="decimals in the tables (0)")
    p.add_argument("--formats", nargs="+", default=["png", "pdf"], help="figure formats")
    p.add_argument("--no-aggregate", action="store_true", help="skip the rliable statistics")
    return p


def run(args: argparse.Namespace) -> list[Path]:
    """Do everything ``main`` does (warnings are emitted, not caught); return written paths."""
    root = Path(args.root)
    out = Path(args.out) if args.out else root / "figures"
    out.mkdir(parents=True, exist_ok=True)
    grouped = group_runs(discover_runs(root))
    written: list[Path] = []

    table = final_table(grouped, paper.DISTS, args.ddof)
    md = table2_markdown(table, paper.DISTS, args.ddof, args.decimals)
    (out / "table2.md").write_text(md, encoding="utf-8")
    (out / "table2.tex").write_text(
        table2_latex(table, paper.DISTS, args.ddof, args.decimals), encoding="utf-8"
    )
    (out / "table2.json").write_text(
        json.dumps(table2_json(table, args.ddof), indent=2) + "\n", encoding="utf-8"
    )
    written += [out / "table2.md", out / "table2.tex", out / "table2.json"]
    print(md)

    abl_md, abl_tex = [], []
    for task, base, variants in ablation_groups(grouped):
        t = final_table({task: grouped[task]}, variants, args.ddof)
        title = group_title(task, base, variants)
        abl_md.append(table2_markdown(t, variants, args.ddof, args.decimals, False, title))
        status = {v: _status_counts(c.statuses) for v, c in t.get(task, {}).items()}
        abl_md.append(
            "Run status: " + "; ".join(f"{paper.label(v)}: {s}" for v, s in status.items())
        )
        abl_tex.append(
            table2_latex(
                t,
                variants,
                args.ddof,
                args.decimals,
                with_paper=False,
                caption=_tex_escape(title)
                + r": final average return $\pm$ $2$ standard deviations over seeds "
                + f"({_std_note(args.ddof)}).",
                label=f"tab:ablation_{task}_{base}".lower(),
            )
        )
    if abl_md:
        (out / "table_ablation.md").write_text("\n\n".join(abl_md) + "\n", encoding="utf-8")
        (out / "table_ablation.tex").write_text("\n".join(abl_tex), encoding="utf-8")
        written += [out / "table_ablation.md", out / "table_ablation.tex"]
        print("\n\n".join(abl_md) + "\n")

    figs, notes = make_figures(grouped, out, args.ddof, args.smooth_radius, args.formats)
    written += figs
    for note in notes:
        print(f"note: {note}")

    agg = None
    if not args.no_aggregate:
        try:
            agg = aggregate_statistics(table, args.bootstrap_reps, args.bootstrap_seed)
        except ImportError as exc:
            warn(f"aggregate statistics need rliable ({exc}): skipped")
        except Exception as exc:  # noqa: BLE001 - report, keep the other outputs
            warn(f"aggregate statistics failed ({type(exc).__name__}: {exc}): skipped")
    if agg is not None:
        (out / "aggregate.json").write_text(json.dumps(agg, indent=2) + "\n", encoding="utf-8")
        agg_md = aggregate_markdown(agg)
        (out / "aggregate.md").write_text(agg_md, encoding="utf-8")
        written += [out / "aggregate.json", out / "aggregate.md"]
        print(agg_md)
    written += write_claims(table, out, args, agg_skipped=args.no_aggregate)
    (out / "notes.txt").write_text("".join(f"{n}\n" for n in notes), encoding="utf-8")
    return written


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


def _status_counts(statuses: Sequence[str]) -> str:
    counts: dict[str, int] = {}
    for s in statuses:
        counts[s] = counts.get(s, 0) + 1
    return ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point: returns 0 (data problems are warnings, not errors), or 2 with one line
    on stderr for bad input (bad flags, a ``--root`` that is not a directory)."""
    args = build_parser().parse_args(argv)
    root = Path(args.root)
    if not root.is_dir():
        why = "not a directory" if root.exists() else "no such directory"
        print(f"plot.py: error: --root {root}: {why}", file=sys.stderr)
        return EXIT_USAGE
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", PlotWarning)
        written = run(args)
    out = Path(args.out) if args.out else Path(args.root) / "figures"
    messages = [str(w.message) for w in caught if issubclass(w.category, PlotWarning)]
    for w in caught:
        if not issubclass(w.category, PlotWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    for msg in messages:
        print(f"plot.py: warning: {msg}", file=sys.stderr)
    notes_path = out / "notes.txt"
    previous = notes_path.read_text(encoding="utf-8") if notes_path.exists() else ""
    notes_path.write_text("".join(f"warning: {m}\n" for m in messages) + previous, encoding="utf-8")
    print(f"wrote {len(written)} files to {out} ({len(messages)} warning(s))")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
