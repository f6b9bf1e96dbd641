"""The runs of the paper's grids: task x dist (+ ablations) x seed (``paper_results.py``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import paper_results as paper


@dataclass(frozen=True)
class RunSpec:
    """One training run of the grid: task x dist (+ ablations) x seed."""

    task: str
    dist: str
    seed: int
    ablation: tuple[str, ...] = ()
    precision: str = "fp32"

    @property
    def variant(self) -> str:
        """Directory name of the variant: dist and sorted ablations joined by ``-``, then
        ``-bf16`` for ``--precision bf16`` (the naming of ``mujoco_sac.py``)."""
        suffix = () if self.precision == "fp32" else (self.precision,)
        return "-".join((self.dist, *sorted(self.ablation), *suffix))

    @property
    def name(self) -> str:
        """Short human-readable name, e.g. ``Hopper-v4/beta_ad/seed_0``."""
        return f"{self.task}/{self.variant}/seed_{self.seed}"

    def run_dir(self, root: Path) -> Path:
        """Output directory of the run under ``root`` (the ``--logdir``)."""
        return root / self.task / self.variant / f"seed_{self.seed}"

    def log_path(self, root: Path) -> Path:
        """Console log file of the run under ``root``."""
        return root / "logs" / f"{self.task}_{self.variant}_seed{self.seed}.log"

    def train_args(self) -> list[str]:
        """The run-identifying arguments of the training CLI."""
        args = ["--task", self.task, "--dist", self.dist, "--seed", str(self.seed)]
        if self.ablation:
            args += ["--ablation", *self.ablation]
        return args


def _variants(
    dists: Sequence[str], ablations: Sequence[str], baseline: bool
) -> list[tuple[str, tuple[str, ...]]]:
    """The (dist, ablations) pairs of the ablation grid: each dist's run without ablation
    (unless not ``baseline``), then one per ablation."""
    variants: list[tuple[str, tuple[str, ...]]] = []
    for d in dists:
        variants += [(d, ())] if baseline else []
        variants += [(d, (a,)) for a in ablations]
    return variants


def expand_grid(
    tasks: Sequence[str] | None = None,
    dists: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    ablation: bool = False,
    ablations: Sequence[str] | None = None,
    baseline: bool = True,
) -> list[RunSpec]:
    """Expand the paper's run grid (Fig. 1 / Table 2, or Fig. 2 with ``ablation``).

    Without ``ablation``: ``tasks`` x ``dists`` x ``seeds`` (defaults: the 4
    tasks, 4 distributions and 5 seeds of the paper, 80 runs). With
    ``ablation``: for each task (default Ant-v4) and dist (default beta_omt)
    the run without ablation plus one run per ablation in ``ablations``
    (default no_clip, non_concave, softplus), x ``seeds`` (20 runs); without ``baseline``,
    the ablated runs only (where a longer run of the baseline serves, as in ``results/ant1m``).

    Runs are ordered seed-major so that an interrupted sweep has complete
    seeds of every cell first.
    """
    seeds = list(paper.SEEDS if seeds is None else seeds)
    if ablation:
        tasks = list((paper.ABLATION_TASK,) if tasks is None else tasks)
        dists = list((paper.ABLATION_DIST,) if dists is None else dists)
        abls = list(paper.ABLATIONS if ablations is None else ablations)
        variants = _variants(dists, abls, baseline)
    else:
        tasks = list(paper.TASKS if tasks is None else tasks)
        dists = list(paper.DISTS if dists is None else dists)
        variants = [(d, ()) for d in dists]
    return [
        RunSpec(task=t, dist=d, seed=s, ablation=a)
        for s in seeds
        for t in tasks
        for d, a in variants
    ]
