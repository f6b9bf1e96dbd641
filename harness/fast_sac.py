"""The harness's SAC update: what Tianshou's ``SAC`` computes, bit for bit, with less around it.

:class:`FastSAC` is a drop-in subclass of ``tianshou.algorithm.SAC``: same constructor, same
networks, same optimiser objects (``policy_optim``, ``critic_optim``, ``critic2_optim``), same
``state_dict`` layout (a checkpoint of either class loads into the other), and it runs under
Tianshou's collector, buffer and ``OffPolicyTrainer``. Per gradient step it does the same
arithmetic in the same order, drawing the same random numbers, but with less around it:

* the mini-batch is gathered from the buffer's arrays directly (no ``Batch`` built twice, no
  copy of the whole ``done`` array per update) and converted to a tensor once;
* the 1-step TD target is computed on tensors with Tianshou's float64 arithmetic
  (``r + gamma * (1 - terminated) * (min Q' - alpha log pi')``, rounded to float32);
* the Tianshou critics (``ContinuousCritic`` over a ReLU ``Net``) are evaluated functionally
  (``F.linear``/``F.relu`` on their own parameters), skipping module dispatch and the
  per-call ``as_tensor``/``cat``; both critic losses are summed and back-propagated once
  (each critic's gradient depends only on its own loss, so this equals two backward passes);
* the actor loss sees *detached* critic weights, so its backward pass skips the critics'
  weight gradients, which Tianshou computes and then discards (about 11 % of the update FLOPs);
* Adam is Tianshou's (single-tensor, bitwise equal) unless ``fused_adam=True``
  (``--fused-adam``: one fused kernel per tensor, equal to ~1e-7 relative per step); the
  Polyak update is three ``torch._foreach_*`` calls with Tianshou's rounding
  (``tau * src + (1 - tau) * tgt``), the train-mode switch sets flags instead of
  recursing through ``Module.train`` and the three loss statistics leave the device in one
  transfer.

Batched critics (both critics as one module with stacked weights and ``torch.baddbmm``) were
measured as well: on one CPU thread they were no faster than two ``F.linear`` chains (2 %
faster to 6 % slower; MKL's sgemm on 256x256 blocks gains nothing from batching), and
``torch.compile`` of the critic math compiled for 25 s to run at the same speed, so neither is
used; see ``docs/throughput.md``.

Outside these cases (n-step returns, prioritised replay, frame stacking, non-array
observations, critics of another shape) :class:`FastSAC` falls back to Tianshou's own code
paths, so it is never wrong, only less fast.

:class:`IncrementalNullCheckMixin` is the trainer-side fix: Tianshou's ``OffPolicyTrainer``
calls ``buffer.hasnull()`` after every environment step, which copies and scans the *whole*
replay buffer (about 11 ms at 5e4 transitions, 175-245 ms at 1e6 on this machine). The mixin
checks every transition exactly once (the whole buffer at the first step, then only what the
step added), which raises the same error at the same step.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pandas as pd
import torch
import torch.nn.functional as F
from tianshou.algorithm import SAC
from tianshou.algorithm.modelfree.sac import Alpha, SACPolicy, SACTrainingStats
from tianshou.algorithm.optim import OptimizerFactory
from tianshou.data import Batch, ReplayBuffer
from tianshou.data.buffer.buffer_base import MalformedBufferError
from tianshou.data.buffer.prio import PrioritizedReplayBuffer
from tianshou.data.collector import CollectStats
from tianshou.utils.conversion import to_optional_float
from tianshou.utils.lagged_network import EvalModeModuleWrapper
from tianshou.utils.net.common import MLP, Net
from tianshou.utils.net.continuous import ContinuousCritic
from tianshou.utils.torch_utils import torch_train_mode
from torch import nn

Layers = list[tuple[nn.Linear, bool]]
"""A ReLU MLP as ``(linear layer, ReLU after it?)`` pairs, read live from the modules."""


class _ObsBatch:
    """The two fields a policy's ``forward`` reads (``obs``, ``info``), without a ``Batch``."""

    __slots__ = ("obs", "info")

    def __init__(self, obs: torch.Tensor) -> None:
        self.obs = obs
        self.info = None


def critic_layers(critic: nn.Module) -> Layers | None:
    """The layers of a Tianshou ``ContinuousCritic(Net(..., concat=True))`` with ReLUs.

    :return: ``[(linear, relu_after), ...]`` such that applying them to ``cat([obs, act], 1)``
        is exactly ``critic(obs, act)``; ``None`` for any other critic (then the module is
        called as it is).
    """
    if type(critic) is not ContinuousCritic or critic.apply_preprocess_net_to_obs_only:
        return None
    net, last = critic.preprocess, critic.last
    if type(net) is not Net or net.use_dueling or net.softmax or net.num_atoms != 1:
        return None
    if type(net.model) is not MLP or type(last) is not MLP:
        return None
    modules = [*net.model.model, *last.model]
    layers: Layers = []
    for module in modules:
        if type(module) is nn.Linear:
            layers.append((module, False))
        elif type(module) is nn.ReLU and layers and not layers[-1][1]:
            layers[-1] = (layers[-1][0], True)
        else:
            return None
    if not layers or layers[-1][1] or layers[-1][0].out_features != 1:
        return None
    return layers


def mlp_forward(x: torch.Tensor, layers: Layers, detach: bool = False) -> torch.Tensor:
    """Apply ``layers`` to ``x`` with ``F.linear``/``F.relu`` (the ops ``nn.Linear``/``nn.ReLU``
    run); ``detach`` uses the weights as constants (no weight gradients)."""
    for linear, relu in layers:
        weight, bias = linear.weight, linear.bias
        if detach:
            weight = weight.detach()
            bias = bias.detach() if bias is not None else None
        x = F.linear(x, weight, bias)
        if relu:  # in place on the fresh linear output: same values, one tensor fewer
            x = F.relu(x, inplace=True)
    return x


def _device_of(module: nn.Module) -> torch.device:
    try:
        return next(module.parameters()).device
    except StopIteration:
        return torch.device("cpu")


class FastSAC(SAC):
    """Tianshou's SAC with a leaner update (same results; see the module docstring).

    :param fused_adam: switch Adam/AdamW optimisers of the actor and critics to the fused
        kernel (one pass per tensor; last-bit rounding differs from the default kernel, so
        results agree to ~1e-7 relative per step instead of bitwise).
    Every other argument is ``tianshou.algorithm.SAC``'s.
    """

    def __init__(
        self,
        *,
        policy: SACPolicy,
        policy_optim: OptimizerFactory,
        critic: nn.Module,
        critic_optim: OptimizerFactory,
        critic2: nn.Module | None = None,
        critic2_optim: OptimizerFactory | None = None,
        tau: float = 0.005,
        gamma: float = 0.99,
        alpha: float | Alpha = 0.2,
        n_step_return_horizon: int = 1,
        deterministic_eval: bool = True,
        fused_adam: bool = False,
    ) -> None:
        super().__init__(
            policy=policy,
            policy_optim=policy_optim,
            critic=critic,
            critic_optim=critic_optim,
            critic2=critic2,
            critic2_optim=critic2_optim,
            tau=tau,
            gamma=gamma,
            alpha=alpha,
            n_step_return_horizon=n_step_return_horizon,
            deterministic_eval=deterministic_eval,
        )
        self.fused_adam = fused_adam
        self._apply_fused()
        self._layers = critic_layers(self.critic)
        self._layers2 = critic_layers(self.critic2)
        targets = {id(p.source): p.target for p in self._lagged_networks._lagged_network_pairs}
        self._old_layers = critic_layers(targets[id(self.critic)])
        self._old_layers2 = critic_layers(targets[id(self.critic2)])
        self._polyak_lists: tuple[list[torch.Tensor], list[torch.Tensor]] | None = None
        self._mode_modules: list[nn.Module] | None = None

    # -- optimisers and state ---------------------------------------------------------------
    def set_fused_adam(self, enabled: bool) -> None:
        """Switch the fused Adam kernel of the actor's and critics' optimisers on or off."""
        self.fused_adam = enabled
        self._apply_fused()

    def _apply_fused(self) -> None:
        for wrapper in self._optimizers:
            optim = wrapper._optim
            if type(optim) not in (torch.optim.Adam, torch.optim.AdamW):
                continue
            params = [p for g in optim.param_groups for p in g["params"]]
            if not all(p.is_floating_point() and p.device.type in ("cpu", "cuda") for p in params):
                continue
            if any(g.get("differentiable") for g in optim.param_groups):
                continue
            fused = True if self.fused_adam else None
            optim.defaults.update(fused=fused, foreach=None)
            for group in optim.param_groups:
                group.update(fused=fused, foreach=None)
            optim._step_supports_amp_scaling = self.fused_adam

    def load_state_dict(self, state_dict: Any, strict: bool = True, assign: bool = False) -> Any:
        """Tianshou's ``load_state_dict``, then re-apply ``fused_adam`` (saved param groups of
        a checkpoint written without it would switch it off)."""
        result = super().load_state_dict(state_dict, strict=strict, assign=assign)
        self._apply_fused()
        self._polyak_lists = None  # ``assign=True`` replaces parameter tensors
        return result

    # -- building blocks --------------------------------------------------------------------
    def _q_pair(
        self,
        obs: torch.Tensor,
        act: torch.Tensor,
        layers: tuple[Layers | None, Layers | None],
        modules: tuple[nn.Module, nn.Module],
        detach: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Q1(obs, act), Q2(obs, act), each (B, 1)."""
        if layers[0] is None or layers[1] is None:
            if detach:
                raise AssertionError("detached evaluation needs functional critics")
            return modules[0](obs, act), modules[1](obs, act)
        x = torch.cat([obs.flatten(1), act.flatten(1)], dim=1)
        return mlp_forward(x, layers[0], detach), mlp_forward(x, layers[1], detach)

    def _target_from_next_obs(self, obs_next: torch.Tensor) -> torch.Tensor:
        """min_i Q'_i(s', a') - alpha log pi(a'|s') with a' ~ pi(.|s'), shape (B, 1)."""
        next_result = self.policy(_ObsBatch(obs_next))
        q1, q2 = self._q_pair(
            obs_next,
            next_result.act,
            (self._old_layers, self._old_layers2),
            (self.critic_old, self.critic2_old),
        )
        return torch.min(q1, q2) - self.alpha.value * next_result.log_prob

    def _target_q(self, buffer: ReplayBuffer, indices: np.ndarray) -> torch.Tensor:
        """Tianshou's target hook (used by its n-step return path), computed functionally."""
        obs_next = self._gather_obs_next(buffer, indices)
        if not isinstance(obs_next, np.ndarray | torch.Tensor):
            return super()._target_q(buffer, indices)
        return self._target_from_next_obs(self._as_tensor(obs_next))

    def _as_tensor(self, array: Any) -> torch.Tensor:
        return torch.as_tensor(array, device=_device_of(self.critic), dtype=torch.float32)

    @staticmethod
    def _gather_obs_next(buffer: ReplayBuffer, indices: np.ndarray) -> Any:
        if buffer._save_obs_next:
            return buffer.get(indices, "obs_next", Batch())
        return buffer.get(buffer.next(indices), "obs", Batch())

    @contextmanager
    def _train_mode(self) -> Iterator[None]:
        """``torch_train_mode(self)`` with flag assignments instead of recursive ``train()``.

        The lagged networks stay in eval mode (as ``EvalModeModuleWrapper`` forces); when a
        module overrides ``train`` the recursive call is kept.
        """
        if self._mode_modules is None:
            frozen = {
                id(sub)
                for m in self.modules()
                if isinstance(m, EvalModeModuleWrapper)
                for sub in m.module.modules()
            }
            mods = [m for m in self.modules() if id(m) not in frozen]
            plain = all(
                type(m).train is nn.Module.train or isinstance(m, EvalModeModuleWrapper)
                for m in mods
            )
            self._mode_modules = mods if plain else []
        if not self._mode_modules:
            with torch_train_mode(self):
                yield
            return
        original = self.training
        for module in self._mode_modules:  # what Module.train sets, minus __setattr__
            module.__dict__["training"] = True
        try:
            yield
        finally:
            for module in self._mode_modules:
                module.__dict__["training"] = original

    def _update_lagged_network_weights(self) -> None:
        """Polyak update ``tgt <- tau * src + (1 - tau) * tgt`` with Tianshou's rounding."""
        if self._polyak_lists is None:
            targets: list[torch.Tensor] = []
            sources: list[torch.Tensor] = []
            for pair in self._lagged_networks._lagged_network_pairs:
                tgt, src = list(pair.target.parameters()), list(pair.source.parameters())
                if len(tgt) != len(src):
                    raise ValueError("lagged network and source differ in parameters")
                targets += tgt
                sources += src
            self._polyak_lists = (targets, sources)
        targets, sources = self._polyak_lists
        with torch.no_grad():
            scaled = torch._foreach_mul(sources, self.tau)
            torch._foreach_mul_(targets, 1 - self.tau)
            torch._foreach_add_(targets, scaled)

    @staticmethod
    def _opt_step(optim: Any) -> None:
        """The tail of ``Algorithm.Optimizer.step`` (clip, step) after a shared backward."""
        if optim._max_grad_norm is not None:
            nn.utils.clip_grad_norm_(optim._module.parameters(), max_norm=optim._max_grad_norm)
        optim._optim.step()

    # -- the update -------------------------------------------------------------------------
    def _sac_step(
        self,
        obs: torch.Tensor,
        act: torch.Tensor,
        returns: torch.Tensor,
        weight: torch.Tensor | float | None,
    ) -> tuple[SACTrainingStats, torch.Tensor]:
        """Critic, actor, alpha and target updates of ``SAC._update_with_batch``.

        :return: the statistics and the TD errors' mean (Tianshou's ``batch.weight``).
        """
        target_q = returns.flatten()
        q1, q2 = self._q_pair(obs, act, (self._layers, self._layers2), (self.critic, self.critic2))
        td1, td2 = q1.flatten() - target_q, q2.flatten() - target_q
        sq1, sq2 = td1.pow(2), td2.pow(2)
        if weight is not None:
            sq1, sq2 = sq1 * weight, sq2 * weight
        critic1_loss, critic2_loss = sq1.mean(), sq2.mean()
        self.critic_optim._optim.zero_grad()
        self.critic2_optim._optim.zero_grad()
        (critic1_loss + critic2_loss).backward()
        self._opt_step(self.critic_optim)
        self._opt_step(self.critic2_optim)

        obs_result = self.policy(_ObsBatch(obs))
        functional = self._layers is not None and self._layers2 is not None
        if functional:
            q1a, q2a = self._q_pair(
                obs,
                obs_result.act,
                (self._layers, self._layers2),
                (self.critic, self.critic2),
                detach=True,
            )
        else:
            q1a, q2a = self.critic(obs, obs_result.act), self.critic2(obs, obs_result.act)
        actor_loss = (
            self.alpha.value * obs_result.log_prob.flatten()
            - torch.min(q1a.flatten(), q2a.flatten())
        ).mean()
        self.policy_optim._optim.zero_grad()
        actor_loss.backward()
        self._opt_step(self.policy_optim)

        entropy = -obs_result.log_prob.detach()
        alpha_loss = self.alpha.update(entropy)
        self._update_lagged_network_weights()

        losses = torch.stack([actor_loss.detach(), critic1_loss.detach(), critic2_loss.detach()])
        a, c1, c2 = losses.tolist()
        stats = SACTrainingStats(
            actor_loss=a,
            critic1_loss=c1,
            critic2_loss=c2,
            alpha=to_optional_float(self.alpha.value),
            alpha_loss=to_optional_float(alpha_loss),
        )
        return stats, (td1 + td2) / 2.0

    def _update_with_batch(self, batch: Any) -> SACTrainingStats:  # type: ignore[override]
        """Tianshou's entry point (fallback path): a ``Batch`` with ``returns`` (and weight)."""
        if not isinstance(batch.obs, np.ndarray | torch.Tensor):
            return super()._update_with_batch(batch)
        weight = getattr(batch, "weight", None)
        stats, td_mean = self._sac_step(
            self._as_tensor(batch.obs), self._as_tensor(batch.act), batch.returns, weight
        )
        batch.weight = td_mean  # prio-buffer
        return stats

    def fast_path_applies(self, buffer: ReplayBuffer) -> bool:
        """Whether :meth:`update` can bypass Tianshou's batch pre-processing for ``buffer``."""
        return (
            self.n_step_return_horizon == 1
            and not hasattr(buffer, "update_weight")
            and buffer.stack_num == 1
            and isinstance(getattr(buffer, "obs", None), np.ndarray)
        )

    def update(self, buffer: ReplayBuffer, sample_size: int | None) -> Any:  # type: ignore[override]
        """One gradient step from a sampled mini-batch (``Algorithm._update`` semantics)."""
        if buffer is None or not self.fast_path_applies(buffer):
            return super().update(buffer, sample_size)
        if not self.policy.is_within_training_step:
            return super().update(buffer, sample_size)  # raises Tianshou's error
        start_time = time.time()
        indices = buffer.sample_indices(sample_size)
        obs = self._as_tensor(buffer.get(indices, "obs"))
        act = self._as_tensor(buffer.get(indices, "act"))
        obs_next = self._as_tensor(self._gather_obs_next(buffer, indices))
        with torch.no_grad():
            target = self._target_from_next_obs(obs_next)
            returns = self._one_step_returns(target, buffer, indices)
        with self._train_mode():
            stats, _ = self._sac_step(obs, act, returns, None)
        for lr_scheduler in self.lr_schedulers:
            lr_scheduler.step()
        stats.train_time = time.time() - start_time
        return stats

    def _one_step_returns(
        self, target: torch.Tensor, buffer: ReplayBuffer, indices: np.ndarray
    ) -> torch.Tensor:
        """``compute_nstep_return`` for n = 1, with its float64 arithmetic, as float32 (B, 1).

        Tianshou: q = target * ~terminated (float32), G = float64(q) * gamma + float64(r).
        """
        n = len(indices)
        q = target.reshape(n, -1)
        alive = torch.as_tensor(~buffer.terminated[indices], device=q.device).reshape(-1, 1)
        rew = torch.as_tensor(buffer.rew[indices], device=q.device, dtype=torch.float64)
        returns = (q * alive).double() * self.gamma + rew.reshape(n, 1)
        return returns.to(torch.float32)


# ------------------------------------------------------------------------------- trainer side


def _any_null(value: Any, idx: np.ndarray | slice) -> bool:
    """``Batch.hasnull`` (``pandas.isnull``) of the stored arrays at the positions ``idx``."""
    if isinstance(value, Batch):
        return any(_any_null(v, idx) for v in value.values())
    if isinstance(value, np.ndarray):
        if value.size == 0:
            return False
        part = value[idx]
        if part.dtype.kind in "biu":
            return False
        return bool(np.any(pd.isnull(part)))
    return bool(np.any(pd.isnull(value)))


INCREMENTAL_BUFFERS = (ReplayBuffer, PrioritizedReplayBuffer)
"""Buffers that store each added transition at ``_insertion_idx`` and never rewrite data."""


class IncrementalNullCheckMixin:
    """``OnlineTrainer._collect_training_data`` checking each transition for NaN once.

    Tianshou checks ``buffer.hasnull()`` (a copy and scan of the whole buffer) after every
    collection; this mixin checks the whole buffer at its first collection and afterwards only
    the transitions that collection added, so it raises the same ``MalformedBufferError`` at
    the same step at a cost independent of the buffer size. Buffers other than a plain
    ``ReplayBuffer`` or ``PrioritizedReplayBuffer`` (vector, cached, HER buffers) keep
    Tianshou's full check. Put it before the trainer class:
    ``class T(IncrementalNullCheckMixin, OffPolicyTrainer)``.
    """

    params: Any
    _epoch: int
    _env_step: int
    _env_episode: int
    _null_checked: bool = False

    def _collect_training_data(self) -> CollectStats:
        assert self.params.test_step_num_episodes is not None
        assert self.params.training_collector is not None
        if self.params.training_fn:
            self.params.training_fn(self._epoch, self._env_step)
        collector = self.params.training_collector
        buffer = collector.buffer
        start = buffer._insertion_idx
        collect_stats = collector.collect(
            n_step=self.params.collection_step_num_env_steps,
            n_episode=self.params.collection_step_num_episodes,
        )
        if self._new_data_has_null(buffer, start, collect_stats.n_collected_steps):
            raise MalformedBufferError(
                f"Encountered NaNs in buffer after {self._env_step} steps. Such errors are "
                "usually caused by either a bug in the environment or by problematic "
                "implementations of EpisodeRolloutHook."
            )
        if collect_stats.n_collected_episodes > 0 and self.params.multi_agent_return_reduction:
            from tianshou.data.stats import SequenceSummaryStats

            rew = self.params.multi_agent_return_reduction(collect_stats.returns)
            collect_stats.returns = rew
            collect_stats.returns_stat = SequenceSummaryStats.from_sequence(rew)
        self._env_episode += collect_stats.n_collected_episodes
        return collect_stats

    def _new_data_has_null(self, buffer: ReplayBuffer, start: int, n_added: int) -> bool:
        """Whether the transitions added since ``start`` (or, the first time, any) are null."""
        if type(buffer) not in INCREMENTAL_BUFFERS:
            return buffer.hasnull()
        if not self._null_checked or n_added >= buffer.maxsize:
            self._null_checked = True
            return len(buffer) > 0 and _any_null(buffer._meta, slice(0, len(buffer)))
        if n_added == 0:
            return False
        if (start + n_added) % buffer.maxsize != buffer._insertion_idx:
            return buffer.hasnull()  # the buffer did not append as expected: check it all
        idx = (start + np.arange(n_added)) % buffer.maxsize
        return _any_null(buffer._meta, idx)
