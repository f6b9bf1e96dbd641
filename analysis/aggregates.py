"""Aggregate statistics with rliable (Agarwal et al., 2021): beyond the paper, which reports
no aggregate. IQM and mean of final scores normalised per task by the paper's SAC-TanhNormal
final return (Table 2), with 95% stratified-bootstrap CIs, and the probability of improvement
of SAC-Beta-AD and SAC-Beta-OMT over SAC-TanhNormal."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np

import paper_results as paper
from analysis.curves import Cell
from analysis.runs import warn


@contextmanager
def global_numpy_seed(seed: int) -> Iterator[None]:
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
            with global_numpy_seed(seed):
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
        with global_numpy_seed(seed):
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
