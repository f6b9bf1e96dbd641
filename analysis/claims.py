"""The paper's three claims (Sec. 4.3 and the conclusion), the rules that give each a verdict,
and the statistics behind them: rliable's probability of improvement with a stratified
bootstrap CI. The rules are :data:`CLAIM_RULES`, quoted verbatim by ``docs/claims.md`` and by
every ``claims.md``; :mod:`analysis.claims_report` writes them out."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import paper_results as paper
from analysis.aggregates import global_numpy_seed
from analysis.curves import Cell
from analysis.runs import ordered_tasks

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
    with global_numpy_seed(seed):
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
