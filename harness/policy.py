"""Actor network, the Tianshou ``SACPolicy`` subclass that builds any registered family, and
the Tianshou ``SAC`` of a config (:func:`build_algorithm`).

Architecture (paper, Sec. 4.2 and Table 3): a 2x256 ReLU MLP trunk followed by two linear
heads that output the family's raw parameters (log shifted concentrations for Beta; mean and
log std for the Gaussians); twin ReLU MLP critics of the same widths on (s, a).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, cast

import gymnasium as gym
import torch
from tianshou.algorithm import SAC
from tianshou.algorithm.modelfree.sac import AutoAlpha, SACPolicy
from tianshou.algorithm.optim import AdamOptimizerFactory
from tianshou.data import Batch, Collector
from tianshou.data.types import DistLogProbBatchProtocol, ObsBatchProtocol
from tianshou.utils.net.common import Net
from tianshou.utils.net.continuous import ContinuousCritic
from torch import nn
from torch.distributions import Distribution, Independent

from distributions.normal import TanhNormal
from distributions.registry import DistOptions, Family, get_family
from harness import tianshou_compat as compat
from harness.config import Config
from harness.envs import EnvBundle


class NonFiniteParameterError(FloatingPointError):
    """The actor produced NaN or infinite distribution parameters."""


class DistributionActor(nn.Module):
    """obs -> (raw1, raw2): MLP trunk and two linear heads, one value per action dimension."""

    def __init__(self, obs_dim: int, action_dim: int, hidden_sizes: Sequence[int]) -> None:
        super().__init__()
        self.preprocess = Net(state_shape=obs_dim, hidden_sizes=list(hidden_sizes))
        width = self.preprocess.get_output_dim()
        self.head1 = nn.Linear(width, action_dim)
        self.head2 = nn.Linear(width, action_dim)

    def forward(
        self, obs: Any, state: Any = None, info: Any = None
    ) -> tuple[tuple[torch.Tensor, torch.Tensor], Any]:
        features, hidden = self.preprocess(obs, state)
        return (self.head1(features), self.head2(features)), hidden


class FamilySACPolicy(compat.LazyCompile, SACPolicy):
    """SAC policy whose action distribution is a registered :class:`Family`.

    log pi(a|s) is the family's log-density of the sample summed over action dimensions. For
    the Beta families this is the density of z in (0, 1), as in the paper's code; with
    ``log_prob_jacobian`` the affine map a = 2z - 1 contributes -A log 2 (a constant that
    changes the entropy bonus, and so the return, in episodic tasks). Deterministic evaluation
    uses the family's ``eval_action`` (paper Sec. 4.2: the distribution mean; for TanhNormal
    tanh of the Gaussian mean, the squashed distribution's median, as Tianshou's SAC).
    """

    def __init__(
        self,
        *,
        actor: DistributionActor,
        family: Family,
        options: DistOptions,
        action_space: gym.Space,
        observation_space: gym.Space | None = None,
        log_prob_jacobian: bool = False,
        check_finite: bool = True,
    ) -> None:
        super().__init__(
            actor=actor,
            deterministic_eval=True,
            action_space=action_space,
            observation_space=observation_space,
            action_scaling=True,
        )
        self.action_bound_method = family.action_bound_method
        self.family = family
        self.options = options
        self.log_prob_jacobian = log_prob_jacobian
        self.check_finite = check_finite

    def distribution(self, raw1: torch.Tensor, raw2: torch.Tensor) -> Distribution:
        """Element-wise distribution of the family for raw head outputs (batch x action)."""
        return self.family.make(raw1, raw2, self.options)

    def forward(  # type: ignore[override]
        self, batch: ObsBatchProtocol, state: Any = None, **kwargs: Any
    ) -> DistLogProbBatchProtocol:
        (raw1, raw2), hidden = self.actor(batch.obs, state=state, info=batch.info)
        base = self.distribution(raw1, raw2)
        if self.check_finite:
            check_parameters(base, self.family.name)
        deterministic = self.deterministic_eval and not self.is_within_training_step
        act, log_prob = sample_actions(PolicySpec.of(self), base, deterministic)
        # Tianshou's collector logs dist.stddev; like Tianshou's SACPolicy, TanhNormal reports
        # its pre-tanh Gaussian (the squashed one has no closed-form moments).
        shown = Independent(base.base if isinstance(base, TanhNormal) else base, 1)
        result = Batch(logits=(raw1, raw2), act=act, state=hidden, dist=shown, log_prob=log_prob)
        return cast(DistLogProbBatchProtocol, result)


@dataclass(frozen=True)
class PolicySpec:
    """What :class:`FamilySACPolicy` needs besides its weights: family, options, Jacobian."""

    family: Family
    options: DistOptions
    log_prob_jacobian: bool
    check_finite: bool

    @classmethod
    def of(cls, policy: FamilySACPolicy) -> PolicySpec:
        return cls(policy.family, policy.options, policy.log_prob_jacobian, policy.check_finite)

    def distribution(self, raw1: torch.Tensor, raw2: torch.Tensor) -> Distribution:
        """:meth:`FamilySACPolicy.distribution`, for any batch shape."""
        return self.family.make(raw1, raw2, self.options)


def sample_actions(
    spec: PolicySpec,
    base: Distribution,
    deterministic: bool = False,
    sample: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The actions of :meth:`FamilySACPolicy.forward` and of a group
    (:class:`harness.update.GroupedSAC`), for any batch shape.

    :return: the action ``to_action(z)`` of z ~ ``base`` (``deterministic``: the family's
        ``eval_action``; ``sample``: that z, drawn by the caller) and log pi(z) summed over the
        last axis with a trailing axis of 1 (minus A log|da/dz| with ``log_prob_jacobian``).
    """
    dist = Independent(base, 1)
    if sample is None:
        sample = spec.family.eval_action(base) if deterministic else dist.rsample()
    log_prob = dist.log_prob(sample).unsqueeze(-1)
    if spec.log_prob_jacobian and spec.family.log_abs_det:
        log_prob = log_prob - spec.family.log_abs_det * sample.shape[-1]
    return spec.family.to_action(sample), log_prob


def finite_parameters(dist: Distribution) -> torch.Tensor:
    """Per index of the leading axis (a group's member, a policy's batch row): whether every
    distribution parameter is finite there."""
    ok = None
    for name in dist.arg_constraints:
        flags = torch.atleast_2d(torch.isfinite(getattr(dist, name))).flatten(1).all(1)
        ok = flags if ok is None else ok & flags
    assert ok is not None
    return ok


def check_parameters(dist: Distribution, family: str) -> None:
    """:class:`NonFiniteParameterError` unless :func:`finite_parameters` holds everywhere."""
    if bool(finite_parameters(dist).all()):
        return
    for name in dist.arg_constraints:
        p = getattr(dist, name)
        if not bool(torch.isfinite(p).all()):
            raise NonFiniteParameterError(
                f"non-finite {family} {name} (min {p.min().item():.4g}, max {p.max().item():.4g})"
            )


class NoGradCollector(Collector):
    """Tianshou's ``Collector`` whose ``collect`` runs under ``torch.no_grad()``.

    Tianshou collects with autograd on, so every environment step would build an actor graph
    nobody differentiates (and Beta-AD would compute dz/dalpha, dz/dbeta for nothing). The
    actions go to NumPy; samples and results are unchanged.
    """

    def collect(self, *args: Any, **kwargs: Any) -> Any:
        with torch.no_grad():
            return super().collect(*args, **kwargs)


def evaluation_collector(policy: Any, envs: Any) -> NoGradCollector:
    """The collector of an evaluation over the vector env ``envs``: Tianshou's default (a
    vector buffer of one slot per env, ``DEFAULT_BUFFER_MAXSIZE`` each) without autograd."""
    from tianshou.data.collector import DEFAULT_BUFFER_MAXSIZE

    n = len(envs)
    return NoGradCollector(policy, envs, compat.LazyVectorBuffer(DEFAULT_BUFFER_MAXSIZE * n, n))


def _critic(obs_dim: int, act_dim: int, hidden: list[int], device: torch.device) -> Any:
    net = Net(state_shape=obs_dim, action_shape=act_dim, hidden_sizes=hidden, concat=True)
    return ContinuousCritic(preprocess_net=net).to(device)


def build_algorithm(cfg: Config, envs: EnvBundle, device: torch.device) -> SAC:
    """Tianshou's ``SAC`` with the config's family and Table 3's values: twin critics, Adam
    (``--actor-lr``, ``--critic-lr``), tau, gamma, 1-step TD, fixed or automatic alpha.

    The engine (:mod:`harness.engine`) stacks the weights of such objects and trains them with
    :class:`harness.update.GroupedSAC`; ``--reference-update`` (:mod:`harness.reference`)
    trains one with Tianshou's own ``update``; ``evaluate.py`` loads weights into one.
    """
    family = get_family(cfg.dist)
    obs_dim = int(math.prod(envs.observation_space.shape))
    act_dim = int(math.prod(envs.action_space.shape))
    actor = DistributionActor(obs_dim, act_dim, cfg.hidden_sizes).to(device)
    policy = FamilySACPolicy(
        actor=actor,
        family=family,
        options=DistOptions(tuple(sorted(cfg.ablation)), cfg.ad_backend),
        action_space=envs.action_space,
        observation_space=envs.observation_space,
        log_prob_jacobian=cfg.log_prob_jacobian,
        check_finite=cfg.check_finite,
    )
    alpha: float | AutoAlpha = cfg.alpha
    if cfg.auto_alpha:
        target = -float(act_dim) if cfg.target_entropy is None else cfg.target_entropy
        alpha = AutoAlpha(target, math.log(cfg.alpha), AdamOptimizerFactory(lr=cfg.alpha_lr))
        alpha.to(device)
    return SAC(
        policy=policy,
        policy_optim=AdamOptimizerFactory(lr=cfg.actor_lr),
        critic=_critic(obs_dim, act_dim, cfg.hidden_sizes, device),
        critic_optim=AdamOptimizerFactory(lr=cfg.critic_lr),
        critic2=_critic(obs_dim, act_dim, cfg.hidden_sizes, device),
        critic2_optim=AdamOptimizerFactory(lr=cfg.critic_lr),
        tau=cfg.tau,
        gamma=cfg.gamma,
        alpha=alpha,
        n_step_return_horizon=1,
    )
