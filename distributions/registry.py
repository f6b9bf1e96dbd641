"""Registry of policy distribution families: one entry per ``--dist`` name (paper, Sec. 3).

A :class:`Family` says how to turn the actor's two raw outputs into an element-wise
``torch.distributions.Distribution``, how a sample becomes the policy's action, which point is
the deterministic evaluation action ("the distribution mean", paper Sec. 4.2: the mean of the
Beta and Normal families; for TanhNormal, as in Tianshou's SAC, tanh of the Gaussian mean,
which is the *median* of the squashed distribution, neither its mean nor its mode), and how
the Tianshou policy bounds the action before it reaches the environment. Adding a family is
one :func:`register` call.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import torch
from torch.distributions import Distribution

from distributions.beta import BetaAD, BetaOMT
from distributions.heads import BETA_ABLATIONS, beta_concentration, gaussian_scale
from distributions.normal import Normal, TanhNormal


@dataclass(frozen=True)
class DistOptions:
    """Per-run options of a family: ablations (Sec. 4.4) and the Beta-AD backend."""

    ablation: tuple[str, ...] = ()
    ad_backend: str = "tfp"


@dataclass(frozen=True)
class Family:
    """A policy distribution family.

    :param make: (raw1, raw2, options) -> element-wise distribution over the sample space.
    :param to_action: sample -> policy action (before Tianshou's bounding and scaling).
    :param eval_action: distribution -> deterministic evaluation action in sample space
        (``d.mean``; ``d.median`` = tanh(loc) for TanhNormal).
    :param action_bound_method: Tianshou's bounding of the action sent to the environment.
    :param log_abs_det: per-dimension log |d action / d sample| of an affine ``to_action``;
        added (negated) to log pi only with ``--log-prob-jacobian``.
    :param ablations: ablation option names valid for this family.
    """

    name: str
    make: Callable[[torch.Tensor, torch.Tensor, DistOptions], Distribution]
    to_action: Callable[[torch.Tensor], torch.Tensor]
    eval_action: Callable[[Distribution], torch.Tensor]
    action_bound_method: Literal["clip"] | None
    log_abs_det: float = 0.0
    ablations: tuple[str, ...] = field(default_factory=tuple)
    description: str = ""


FAMILIES: dict[str, Family] = {}


def register(family: Family) -> Family:
    """Add a family to the registry under ``family.name``."""
    if family.name in FAMILIES:
        raise ValueError(f"distribution family {family.name!r} is already registered")
    FAMILIES[family.name] = family
    return family


def get_family(name: str) -> Family:
    """Look up a family; unknown names raise ``KeyError`` listing the known ones."""
    try:
        return FAMILIES[name]
    except KeyError:
        raise KeyError(f"unknown dist {name!r}; choose from {sorted(FAMILIES)}") from None


def _beta_action(z: torch.Tensor) -> torch.Tensor:
    """Linear map of a Beta sample from [0, 1] to the action interval [-1, 1]: a = 2z - 1."""
    return 2.0 * z - 1.0


def _identity(x: torch.Tensor) -> torch.Tensor:
    return x


def _mean(d: Distribution) -> torch.Tensor:
    return d.mean


def _median(d: Distribution) -> torch.Tensor:
    """TanhNormal's tanh(loc): Tianshou's SAC evaluation action (the median, not the mode)."""
    return d.median  # type: ignore[attr-defined]


def _make_beta_omt(r1: torch.Tensor, r2: torch.Tensor, o: DistOptions) -> Distribution:
    return BetaOMT(beta_concentration(r1, o.ablation), beta_concentration(r2, o.ablation))


def _make_beta_ad(r1: torch.Tensor, r2: torch.Tensor, o: DistOptions) -> Distribution:
    c1, c0 = beta_concentration(r1, o.ablation), beta_concentration(r2, o.ablation)
    return BetaAD(c1, c0, backend=o.ad_backend)


def _make_normal(r1: torch.Tensor, r2: torch.Tensor, o: DistOptions) -> Distribution:
    return Normal(r1, gaussian_scale(r2))


def _make_tanh_normal(r1: torch.Tensor, r2: torch.Tensor, o: DistOptions) -> Distribution:
    return TanhNormal(r1, gaussian_scale(r2))


_BETA = dict(
    to_action=_beta_action,
    eval_action=_mean,
    action_bound_method=None,
    log_abs_det=math.log(2.0),
    ablations=BETA_ABLATIONS,
)
register(Family("beta_ad", _make_beta_ad, **_BETA, description="Beta, AD implicit gradient"))
register(Family("beta_omt", _make_beta_omt, **_BETA, description="Beta, OMT implicit gradient"))
register(
    Family(
        "normal",
        _make_normal,
        _identity,
        _mean,
        "clip",
        description="unbounded Normal, env action clipped",
    )
)
register(
    Family(
        "tanh_normal",
        _make_tanh_normal,
        _identity,
        _median,
        None,
        description="tanh-squashed Normal (Tianshou's SAC)",
    )
)
