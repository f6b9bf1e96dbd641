"""Learning curves and final cells: the numbers behind Fig. 1, Fig. 2 and Table 2.

The paper's figures show the "average return +- 2 standard deviations over 5 random seeds,
smoothed using a centered moving average with radius 1" (captions of Fig. 1 and Fig. 2), and
its Table 2 the final average return +- 2 std. Seeds are aligned on ``env_step``; the std is
the population std by default (``ddof=0``, ``np.std``), the convention of the authors'
Tianshou-derived plotter.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from analysis.runs import Run, ordered_tasks

#: std convention (``--ddof``): 0 = population std, ``np.std``, as the authors' plotter.
DEFAULT_DDOF = 0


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


def column_horizon(table: dict[str, dict[str, Cell]], variant: str) -> int | None:
    """The env step of every final evaluation of ``variant`` in ``table``, if they share one.

    ``None`` when the variant has no cell or its seeds end at different steps.
    """
    steps = {s for row in table.values() if variant in row for s in row[variant].final_steps}
    return steps.pop() if len(steps) == 1 else None
