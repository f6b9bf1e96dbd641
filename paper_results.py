"""Reference numbers and experiment grid of the SAC-Beta paper, as plain data.

Source: "Soft Actor-Critic with Beta Policy via Implicit Reparameterization
Gradients" (``shared/paper/sac-beta-paper.tex``):

* Table 2 (``tab:reported_rewards``): final average return +- 2 standard
  deviations over 5 random seeds on Ant-v4, HalfCheetah-v4, Hopper-v4 and
  Walker2d-v4 for SAC-Beta-AD, SAC-Beta-OMT, SAC-Normal and SAC-TanhNormal.
  The second number of every cell is **two** standard deviations, exactly as
  printed in the paper (the paper does not say which estimator, ddof 0 or 1).
* Table 3 (``tab:hyperparameters``): evaluation every 5000 time steps, 10^4
  uniform-random initial steps, 10^6 total steps.
* Section "Results and Discussion" / Fig. 2 (``fig:ablation``): the ablation
  of SAC-Beta-OMT on Ant-v4 (``no_clip``, ``non_concave``, ``softplus``).

This module is imported by ``plot.py`` (paper columns of Table 2, score
normalisation of the aggregate statistics) and ``sweep.py`` (the run grid).
It has no dependencies beyond the standard library.
"""

from __future__ import annotations

from typing import Final, NamedTuple


class PaperCell(NamedTuple):
    """One cell of the paper's Table 2: ``mean +- two_std`` (final return)."""

    mean: float
    two_std: float


#: MuJoCo tasks of the paper, in the order of Fig. 1 and Table 2.
TASKS: Final[tuple[str, ...]] = ("Ant-v4", "HalfCheetah-v4", "Hopper-v4", "Walker2d-v4")

#: Policy distributions (the ``--dist`` of the training CLI), Table 2 column order.
DISTS: Final[tuple[str, ...]] = ("beta_ad", "beta_omt", "normal", "tanh_normal")

#: Ablations of SAC-Beta-OMT (the ``--ablation`` values of the training CLI).
ABLATIONS: Final[tuple[str, ...]] = ("no_clip", "non_concave", "softplus")

#: The ablation study (Fig. 2) is run on this task with this distribution.
ABLATION_TASK: Final[str] = "Ant-v4"
ABLATION_DIST: Final[str] = "beta_omt"

#: Variant directory names of the ablation study, Fig. 2 legend order.
ABLATION_VARIANTS: Final[tuple[str, ...]] = (ABLATION_DIST,) + tuple(
    f"{ABLATION_DIST}-{a}" for a in ABLATIONS
)

#: Seeds of the paper ("5 random seeds", captions of Fig. 1, Fig. 2, Table 2).
SEEDS: Final[tuple[int, ...]] = (0, 1, 2, 3, 4)

#: Table 3 of the paper.
TOTAL_STEPS: Final[int] = 1_000_000
START_STEPS: Final[int] = 10_000
EVAL_EVERY: Final[int] = 5_000
TEST_EPISODES: Final[int] = 10

#: Names used in the paper's figures and tables.
LABELS: Final[dict[str, str]] = {
    "beta_ad": "SAC-Beta-AD",
    "beta_omt": "SAC-Beta-OMT",
    "normal": "SAC-Normal",
    "tanh_normal": "SAC-TanhNormal",
    "beta_omt-no_clip": "SAC-Beta-OMT-no_clip",
    "beta_omt-non_concave": "SAC-Beta-OMT-non_concave",
    "beta_omt-softplus": "SAC-Beta-OMT-softplus",
}

#: Table 2 of the paper: ``TABLE2[task][dist] = PaperCell(mean, two_std)``.
TABLE2: Final[dict[str, dict[str, PaperCell]]] = {
    "Ant-v4": {
        "beta_ad": PaperCell(5068.0, 940.0),
        "beta_omt": PaperCell(5456.0, 260.0),
        "normal": PaperCell(-3000.0, 3.0),
        "tanh_normal": PaperCell(5309.0, 1324.0),
    },
    "HalfCheetah-v4": {
        "beta_ad": PaperCell(8363.0, 2469.0),
        "beta_omt": PaperCell(9378.0, 1342.0),
        "normal": PaperCell(-599.0, 3.0),
        "tanh_normal": PaperCell(12198.0, 1054.0),
    },
    "Hopper-v4": {
        "beta_ad": PaperCell(2946.0, 956.0),
        "beta_omt": PaperCell(2946.0, 806.0),
        "normal": PaperCell(4.0, 2.0),
        "tanh_normal": PaperCell(3316.0, 767.0),
    },
    "Walker2d-v4": {
        "beta_ad": PaperCell(4523.0, 409.0),
        "beta_omt": PaperCell(4420.0, 1230.0),
        "normal": PaperCell(-7.0, 2.0),
        "tanh_normal": PaperCell(4198.0, 882.0),
    },
}

#: The cell the paper prints in bold in each row of Table 2.
TABLE2_BOLD: Final[dict[str, str]] = {
    "Ant-v4": "beta_omt",
    "HalfCheetah-v4": "tanh_normal",
    "Hopper-v4": "tanh_normal",
    "Walker2d-v4": "beta_ad",
}

#: Reference dist whose paper final return normalises the aggregate scores.
NORMALISER_DIST: Final[str] = "tanh_normal"


def label(variant: str) -> str:
    """Return the paper's display name of ``variant`` (e.g. ``SAC-Beta-AD``).

    Unknown variants ``dist-abl`` are rendered as ``SAC-<Dist>-abl``.
    """
    if variant in LABELS:
        return LABELS[variant]
    dist, _, rest = variant.partition("-")
    base = LABELS.get(dist, f"SAC-{dist}")
    return f"{base}-{rest}" if rest else base


def normaliser(task: str) -> float | None:
    """Return the paper's SAC-TanhNormal final return on ``task`` (Table 2).

    Used to normalise scores for the rliable aggregate statistics; ``None``
    for a task that is not in the paper.
    """
    row = TABLE2.get(task)
    return None if row is None else row[NORMALISER_DIST].mean
