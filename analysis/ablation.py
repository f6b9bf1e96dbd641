"""Fig. 2's groups: a base distribution and its ``dist-<ablation>`` variants on a task.

The paper's ablation (Sec. 4.3, Fig. 2) runs SAC-Beta-OMT on Ant-v4 without the clip of the
concentrations, without the +1 that keeps them concave, and with softplus in place of exp, to
10⁶ steps. When the ablations run to a shorter horizon than their base (here: 10⁵ beside a 10⁶
Beta-OMT group in the same root), the base enters the group with its first env steps only, up
to the ablations' horizon, so that the curves and the final returns compare at one env step.
"""

from __future__ import annotations

from collections.abc import Sequence

import paper_results as paper
from analysis.fmt import fmt_horizon
from analysis.runs import Run, ordered_tasks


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


def ablation_horizon(by_variant: dict[str, list[Run]], base: str, variants: Sequence[str]) -> int:
    """The longest horizon (``total_steps``) of the runs of ``variants`` other than ``base``."""
    runs = [r for v in variants if v != base for r in by_variant.get(v, ())]
    return max((r.horizon for r in runs), default=0)


def ablation_runs(
    by_variant: dict[str, list[Run]], base: str, variants: Sequence[str]
) -> tuple[dict[str, list[Run]], int | None]:
    """The runs of a group, the base's cut to the ablations' horizon where they go further.

    Returns ``(runs by variant, the horizon the base was cut to or None)``. A cut run's status
    reads ``first 10⁵`` (of a longer run), as the tables' run status shows it.
    """
    horizon = ablation_horizon(by_variant, base, variants)
    runs = {v: list(by_variant.get(v, ())) for v in variants}
    base_runs = runs.get(base, [])
    if not horizon or not any(r.final_step > horizon for r in base_runs):
        return runs, None
    status = f"first {fmt_horizon(horizon)}"
    runs[base] = [r.cut(horizon, status) for r in base_runs]
    return runs, horizon


def cut_note(base: str, horizon: int | None, by_variant: dict[str, list[Run]]) -> str:
    """``; SAC-Beta-OMT: the first 10⁵ steps of its 10⁶ runs`` where the base was cut."""
    if horizon is None:
        return ""
    longest = max(r.horizon for r in by_variant.get(base, ()))
    return (
        f"; {paper.label(base)}: the first {fmt_horizon(horizon)} steps of its "
        f"{fmt_horizon(longest)} runs"
    )
