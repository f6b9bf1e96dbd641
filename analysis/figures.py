"""Fig. 1 and Fig. 2 of the paper: test return against environment steps, the "average
return +- 2 standard deviations over 5 random seeds, smoothed using a centered moving average
with radius 1" (captions of Fig. 1 and Fig. 2).

Fig. 1 is one panel per task (``fig1_{task}``) and all tasks in one figure
(``fig1_mujoco``); Fig. 2 one figure per ablation group (``fig2_ablation_{task}``). A run
that was resumed from a committed snapshot (``result.json``'s ``snapshot_resumes``) is marked
on its variant's curve at the env step of each resume.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

import paper_results as paper
from analysis.ablation import ablation_groups, ablation_runs, cut_note, group_title
from analysis.curves import DEFAULT_DDOF, Curve, aggregate_curve, smooth
from analysis.fmt import fmt_horizon, fmt_steps, std_note
from analysis.runs import Run, ordered_tasks, warn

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
        f"{paper.label(variant)} (n={curve.n_seeds}; fewer from {fmt_steps(drop)}, "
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
    with an ``x`` at their last step) and about resumes from a snapshot (a ``^`` on the
    curve at each such env step).
    """
    notes: list[str] = []
    curves = {v: aggregate_curve(by_variant[v], ddof) for v in variants if by_variant.get(v)}
    panel_end = max((int(c.steps[-1]) for c in curves.values()), default=None)
    for i, v in enumerate(variants):
        if v in curves:
            m = _draw_curve(ax, f"{task}/{v}", v, curves[v], _color(v, i), panel_end, radius, notes)
            notes += _mark_resumes(ax, f"{task}/{v}", by_variant[v], curves[v].steps, m, i)
    ax.set_title(task)
    ax.set_xlabel("Environment steps")
    ax.set_ylabel("Average test return")
    ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=6, loc="best")
    return notes


def _draw_curve(
    ax: Any,
    name: str,
    variant: str,
    c: Curve,
    color: str,
    panel_end: int | None,
    radius: int,
    notes: list[str],
) -> np.ndarray:
    """One variant's smoothed mean and ± 2 std band; returns the smoothed mean."""
    # a curve shorter than the window is drawn as measured: smoothing it would only
    # average its few points together (SAC-Normal's 1.5e4 curve has two)
    r = radius if c.steps.size >= 2 * radius + 1 else 0
    m = smooth(c.mean, r)
    s = smooth(np.nan_to_num(c.std, nan=0.0), r)
    ax.plot(c.steps, m, color=color, lw=1.3, label=curve_label(variant, c, panel_end))
    ax.fill_between(c.steps, m - 2 * s, m + 2 * s, color=color, alpha=0.2, lw=0)
    if c.steps.size == 1:  # one evaluation: no line to draw
        ax.errorbar(c.steps, m, yerr=2 * s, fmt="o", color=color, ms=4, capsize=2)
    if panel_end is not None and int(c.steps[-1]) < panel_end:
        # a shorter horizon: a dot at the unsmoothed final mean (the Table 2 value)
        ax.plot([c.steps[-1]], [c.mean[-1]], "o", color=color, ms=4)
        notes.append(
            f"{name}: runs to env_step {int(c.steps[-1])} "
            f"(the panel to {panel_end}): a shorter curve"
        )
    if c.seed_ends:
        ends = np.array(sorted(set(c.seed_ends.values())))
        ax.plot(ends, np.interp(ends, c.steps, m), "x", color=color, ms=5)
        for sd, end in sorted(c.seed_ends.items()):
            notes.append(
                f"{name}: seed {sd} ends at env_step {end} "
                f"(curve continues with the remaining seeds)"
            )
    return m


def _mark_resumes(
    ax: Any, name: str, runs: Sequence[Run], steps: np.ndarray, mean: np.ndarray, index: int
) -> list[str]:
    """A ``^`` on the curve at each env step where one of ``runs`` resumed from a snapshot
    (its replay buffer refilled by its restored policy, so not the uninterrupted run's bits);
    one note per resume. Nothing where no run records one."""
    resumes = sorted(
        (e["env_step"], r.seed, e.get("buffer_size"), e.get("precision"))
        for r in runs
        for e in r.snapshot_resumes
        if e["env_step"] <= int(steps[-1])
    )
    if not resumes:
        return []
    at = np.array(sorted({step for step, *_ in resumes}))
    color = _color(runs[0].variant, index)
    ax.plot(
        at,
        np.interp(at, steps, mean),
        "^",
        color=color,
        ms=5,
        mfc="none",
        label=f"{paper.label(runs[0].variant)}: resumed from a snapshot",
    )
    return [
        f"{name}: seed {seed} resumed from a snapshot at env_step {step} "
        f"(buffer refilled to {size}, snapshot in {precision})"
        for step, seed, size, precision in resumes
    ]


def figure_note(ddof: int, radius: int) -> str:
    """Footnote of Fig. 1/2: what the curves and the bands are."""
    return (
        f"Mean ± 2 std over seeds; std: {std_note(ddof)}; "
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
            runs, cut = ablation_runs(grouped[task], base, vs)
            notes.extend(draw_panel(ax, task, runs, vs, ddof, radius))
            note = cut_note(base, cut, grouped[task]).replace("; ", "\n", 1)
            ax.set_title(group_title(task, base, vs, figure_ref=False) + note)

        stem = f"fig2_ablation_{task}" + ("" if base == paper.ABLATION_DIST else f"_{base}")
        figure(stem, (5.0, 3.6), ablation)
    return written, notes
