"""The SAC update: K independent SAC runs of one (task, variant) as one computation.

:class:`GroupedSAC` holds the weights of K harness algorithms (Tianshou ``SAC`` objects built by
:func:`harness.policy.build_algorithm`) stacked along a leading member axis -- every
``nn.Linear`` of the actor (trunk and both heads), of the twin critics and of their Polyak
targets as a weight ``[K, in, out]`` (the transpose of ``nn.Linear``'s ``[out, in]``) and a bias
``[K, 1, out]`` -- and applies them with ``torch.baddbmm`` to inputs ``[K, B, in]``. One
:meth:`GroupedSAC.update` is one gradient step of every member, computing per member what
Tianshou's ``SAC.update`` computes (paper, Sec. 2, Eqs. 1-3; Table 3):

* target: a' ~ pi(.|s') from the family's distribution on ``[K, B, A]`` (the lines of
  :meth:`harness.policy.FamilySACPolicy.forward`, through the same family functions),
  ``min_i Q'_i(s', a') - alpha log pi(a'|s')``, and the 1-step return
  ``r + gamma (1 - terminated) target`` with Tianshou's float64 arithmetic;
* critic losses: mean squared TD error over the mini-batch per member; the sum over members
  and critics is back-propagated once. Member k's loss depends only on member k's slices, so
  d(sum)/d(slice k) is member k's own gradient (no 1/K);
* actor loss ``alpha log pi - min_i Q_i`` with detached critic weights (Tianshou computes the
  critics' weight gradients there and discards them), fixed or per-member automatic alpha
  (``log_alpha`` of shape ``[K]``, its own Adam: Tianshou's ``AutoAlpha``);
* Adam: one ``torch.optim.Adam`` per optimiser over the storage its stacked tensors lie in
  (:class:`harness.stacking.FlatStack`), with the members' hyperparameters, in torch's fused
  kernel (one pass; ``--no-fused-adam``: the foreach form, which runs the kernels of torch's
  default loop, Tianshou's bits). Adam is element-wise, so it is K independent Adams over
  every layer; the step counter is shared (all members step together);
* Polyak: ``tgt <- tau * src + (1 - tau) * tgt`` with Tianshou's rounding, on the critics'
  and the targets' storages (three ops).

Layout. :mod:`harness.stacking` reads the Tianshou objects' layers, stacks their weights and
Adam states and maps member k back to ``SAC.state_dict()``'s keys; :mod:`harness.stacked_ops`
holds the batched products. This module holds the forward passes, the losses and the steps.

Exactness. The arithmetic is Tianshou's, op for op, but a batched product
(:class:`harness.stacked_ops.StackedLinear`, whose layout depends on the layer's shape) is not
the kernel ``F.linear`` calls, and which kernels run depends on the CPU (MKL/oneDNN dispatch on
AVX2, AVX-512, AMX). Results therefore equal Tianshou's ``SAC.update`` (``--reference-update``) to
float32 rounding, not bit for bit, and a member of a K-group equals its group of one to
rounding. Two runs of one command on one machine are bitwise equal (``tests/test_engine.py``).

Randomness (:mod:`harness.streams`). ``noise="per_member"`` (the default,
:data:`harness.streams.DEFAULT_NOISE`): member k samples with its own ``torch.Generator`` (the
global generator's state is swapped in for its draws, so every sampler, TFP's seeds included,
uses it); the distribution calls run once per member (a
loop over K), so member k's draws do not depend on the other members. ``noise="shared"``: one
draw from torch's global generator for all members (one ``rsample`` on ``[K, B, A]``).
Gaussian noise is a fixed number of normals per element, so the other members' noise does
not depend on member k's values; torch's Beta sampler is a rejection sampler whose use of the
stream depends on the concentrations, so a change of one member shifts the draws of the
others (each draw is still an exact sample of its own distribution).

Divergence. Every update checks each member (distribution parameters at s' and s, critic and
actor losses, per-member gradient sums -- one sum over all members' gradients, per member only
when that one is not finite -- the alpha loss, and Beta-AD's derivative check inside the
sampler). A member that fails a check is *frozen*: from that point of the update on,
each optimiser step and the Polyak update restore its slices (parameters and Adam moments)
afterwards, so its state is the one a single run would stop in; it stays frozen for all later
updates (``active`` mask) and its values cannot reach the other members (every op is per
member). Non-finite distribution parameters of a failing member are replaced by those of raw
outputs 0 before sampling (torch's and Beta-AD's samplers must not see NaN). The sampler's
error text of a failing member comes back in :attr:`Sample.failures` and
:attr:`GroupedStats.failures`; the group keeps no failure state.

Precision. ``precision="bf16"`` (``--precision bf16``) runs the hidden layers of the update's
passes in bfloat16 (:func:`harness.stacked_ops.stacked_mlp`); everything the losses are made of
stays float32.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

import torch
from tianshou.algorithm import SAC
from tianshou.algorithm.modelfree.sac import AutoAlpha
from torch import nn

from distributions import NonFiniteGradientError
from distributions.streams import rsample_streams, supports_streams
from harness import stacking
from harness import tianshou_compat as compat
from harness.batches import GroupBatch
from harness.policy import PolicySpec, finite_parameters, sample_actions
from harness.stacked_ops import per_member_sum, stacked_linear, stacked_mlp
from harness.streams import DEFAULT_NOISE, Noise, check_noise, drawing_from

#: The dtype of the update's hidden layers per ``--precision`` (``None``: float32 throughout).
PRECISION_DTYPES: dict[str, torch.dtype | None] = {"fp32": None, "bf16": torch.bfloat16}


# ------------------------------------------------------------------------------ data types


@dataclass
class Sample:
    """Actions ``[K, B, A]`` and log pi ``[K, B, 1]`` of :meth:`GroupedSAC.sample`.

    ``ok`` ``[K]``: the member's distribution parameters were finite and its sampler raised no
    :class:`NonFiniteGradientError` (Beta-AD's derivative check); ``failures``: per member,
    that error's text ``"NonFiniteGradientError: ..."`` or ``None``.
    """

    act: torch.Tensor
    log_prob: torch.Tensor
    ok: torch.Tensor
    failures: list[str | None]


@dataclass
class GroupedStats:
    """One update's per-member statistics, ``[K]`` CPU tensors.

    ``finite``: every check of this update passed for the member (its step was applied);
    ``active``: the member is still trained after this update (``active`` of before and
    ``finite``). ``alpha`` is the value after the update, ``alpha_loss`` ``None`` for a fixed
    alpha (Tianshou's ``SACTrainingStats``). ``failures``: per member, the first sampler error
    of this update (:attr:`Sample.failures`) or ``None``.
    """

    actor_loss: torch.Tensor
    critic1_loss: torch.Tensor
    critic2_loss: torch.Tensor
    alpha: torch.Tensor
    alpha_loss: torch.Tensor | None
    finite: torch.Tensor
    active: torch.Tensor
    failures: list[str | None]


# ------------------------------------------------------------------------------ per member


def sample_member(
    spec: PolicySpec, raw1: torch.Tensor, raw2: torch.Tensor, generator: torch.Generator | None
) -> tuple[torch.Tensor, torch.Tensor, str | None]:
    """One member's :func:`sample_actions` (from ``generator``'s stream when given) and its
    sampler's error text; after an error it samples from raw outputs 0 instead."""
    with drawing_from(generator, raw1.device):
        try:
            return (*sample_actions(spec, spec.distribution(raw1, raw2)), None)
        except NonFiniteGradientError as exc:
            zero1, zero2 = torch.zeros_like(raw1), torch.zeros_like(raw2)
            failure = f"{type(exc).__name__}: {exc}"
            return (*sample_actions(spec, spec.distribution(zero1, zero2)), failure)


def sample_group(
    spec: PolicySpec,
    raw1: torch.Tensor,
    raw2: torch.Tensor,
    check: bool,
    generators: Sequence[torch.Generator] | None,
) -> Sample:
    """a ~ pi and log pi(a) of raw outputs ``[K, B, A]``: member k from ``generators[k]``, or
    (``None``, shared noise) one draw from the global stream for all members. ``check``: also
    the members' distribution parameters. A failing member samples from raw outputs 0 instead
    (its values are discarded: such a member is frozen).

    Per-member noise draws only the random numbers per member and the rest once for the
    group (:func:`distributions.streams.rsample_streams`, bitwise the loop over members),
    except where :func:`~distributions.streams.supports_streams` says it is not, and after a
    sampler error (the generators restored, then the loop finds the failing members)."""
    k = raw1.shape[0]
    ok = torch.ones(k, dtype=torch.bool, device=raw1.device)
    failures: list[str | None] = [None] * k
    base = spec.distribution(raw1, raw2)
    if check:
        ok = finite_parameters(base)
        if not bool(ok.all()):
            raw1, raw2 = _neutral(raw1, ok), _neutral(raw2, ok)
            base = spec.distribution(raw1, raw2)
    if generators is None or supports_streams(base, spec.options.ablation):
        saved = [g.get_state() for g in generators or []]
        try:
            sample = None if generators is None else rsample_streams(base, generators)
            return Sample(*sample_actions(spec, base, sample=sample), ok, failures)
        except NonFiniteGradientError:  # find the failing members one by one
            for generator, state in zip(generators or [], saved):
                generator.set_state(state)
    acts, log_probs = [], []
    for i, (r1, r2) in enumerate(zip(raw1.unbind(0), raw2.unbind(0))):
        generator = None if generators is None else generators[i]
        act, log_prob, failures[i] = sample_member(spec, r1, r2, generator)
        acts.append(act)
        log_probs.append(log_prob)
        if failures[i] is not None:
            ok = ok.clone()
            ok[i] = False
    return Sample(torch.stack(acts), torch.stack(log_probs), ok, failures)


def one_step_returns(
    target: torch.Tensor, rew: torch.Tensor, terminated: torch.Tensor, gamma: float
) -> torch.Tensor:
    """Tianshou's 1-step return per member: float64 ``q * gamma + r`` of the targets
    ``[K, B, 1]``, as float32 ``[K, B]``."""
    alive = ~terminated.to(device=target.device, dtype=torch.bool)
    q = target.reshape(target.shape[0], -1)
    rew64 = rew.to(device=target.device, dtype=torch.float64)
    return ((q * alive).double() * gamma + rew64).to(torch.float32)


@torch.no_grad()
def polyak(sources: list[torch.Tensor], targets: list[torch.Tensor], tau: float) -> None:
    """tgt <- tau * src + (1 - tau) * tgt, Tianshou's rounding (three foreach calls)."""
    scaled = torch._foreach_mul(sources, tau)
    torch._foreach_mul_(targets, 1 - tau)
    torch._foreach_add_(targets, scaled)


def _neutral(raw: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
    """``raw`` with the rows of members not ``ok`` replaced by zeros."""
    return torch.where(ok.view(-1, 1, 1), raw, torch.zeros_like(raw))


def flag_nonfinite(
    bad: torch.Tensor,
    losses: Sequence[torch.Tensor],
    grad: torch.Tensor | None = None,
    views: Callable[[torch.Tensor], list[torch.Tensor]] | None = None,
) -> torch.Tensor:
    """``bad`` or'ed with the members whose losses ``[K]`` are not finite or (``grad``: the
    stepped tensor's gradient, ``views`` its per-layer views ``[K, ...]``) whose gradient sum
    is not finite. One sum over every member's gradients and one transfer; only when that sum
    is not finite, the sum per member."""
    flags = [torch.isfinite(loss) for loss in losses]
    if grad is not None:
        flags.append(torch.isfinite(grad.sum()).expand_as(flags[0]))
    ok = torch.stack(flags).all(0).cpu()
    if grad is not None and views is not None and not bool(ok.all()):
        flags[-1] = torch.isfinite(per_member_sum(views(grad)))
        ok = torch.stack(flags).all(0).cpu()
    return bad | ~ok


@torch.no_grad()
def guarded_step(
    step: Any,
    stepped: torch.Tensor,
    views: Callable[[torch.Tensor], list[torch.Tensor]],
    optim: torch.optim.Optimizer | None,
    bad: torch.Tensor,
) -> None:
    """Run ``step`` (of ``stepped``, whose per-layer views ``[K, ...]`` ``views`` gives);
    then put the slices of the ``bad`` members back as they were: parameters and, for an
    optimiser, its per-element state (new state zero)."""
    idx = torch.nonzero(bad).flatten().tolist()
    if not idx:
        step()
        return
    saved = [v[idx].clone() for v in views(stepped)]
    states = {k: [v[idx].clone() for v in views(t)] for k, t in _moments(optim, stepped).items()}
    step()
    for view, old in zip(views(stepped), saved):
        view[idx] = old
    for key, tensor in _moments(optim, stepped).items():
        for i, view in enumerate(views(tensor)):
            view[idx] = states[key][i] if key in states else 0.0


def _moments(optim: torch.optim.Optimizer | None, p: torch.Tensor) -> dict[str, torch.Tensor]:
    """The per-element state tensors of ``p`` in ``optim`` (Adam's moments)."""
    if optim is None:
        return {}
    state = optim.state.get(p, {})
    return {k: v for k, v in state.items() if k != "step" and v.dim() > 0}


# ------------------------------------------------------------------------------ the group


def check_precision(precision: str) -> None:
    """``ValueError`` unless ``precision`` is one of :data:`PRECISION_DTYPES`."""
    if precision not in PRECISION_DTYPES:
        raise ValueError(f"unknown precision {precision!r}; choose from {list(PRECISION_DTYPES)}")


class GroupedSAC(nn.Module):
    """K SAC runs of one variant with stacked weights (see the module docstring).

    Member k starts from ``algos[k]``'s weights and Adam state. Tensors, leading axis K:
    ``actor`` (trunk ``[w, b]`` pairs, head1, head2), ``critic1``, ``critic2``,
    ``critic1_target``, ``critic2_target``, ``log_alpha`` or the ``fixed_alpha`` buffer.

    :param noise: ``"per_member"`` (each member samples from ``generators[k]``) or
        ``"shared"`` (one draw for all members); see :mod:`harness.streams`.
    :param precision: ``"fp32"``, or ``"bf16"``: the hidden layers of :meth:`update`'s passes
        in bfloat16 (:func:`stacked_mlp`); parameters, Adam, heads, critic outputs, losses,
        alpha and the distributions stay float32, and :meth:`act` runs in float32.
    :param fused_adam: the actor's and critics' Adam in torch's fused kernel (the default);
        ``False``: its foreach form, torch's per-tensor loop's arithmetic.
    """

    def __init__(
        self,
        algos: Sequence[SAC],
        noise: Noise = DEFAULT_NOISE,
        generators: Sequence[torch.Generator] | None = None,
        precision: str = "fp32",
        fused_adam: bool = True,
    ) -> None:
        super().__init__()
        check_precision(precision)
        if not algos:
            raise ValueError("a group needs at least one member")
        self.k = len(algos)
        self.spec = stacking.check_members(algos)
        self.precision = precision
        self.tau, self.gamma = algos[0].tau, algos[0].gamma
        self.check_finite = self.spec.check_finite
        nets = stacking.stack_networks(algos)
        for name in stacking.NETWORKS:  # actor, critic1, critic2, critic1_target, ...
            setattr(self, name, nets.params[name])
        self.flats = nets.flats  # their storages: "actor", "critics", "targets"
        self.trunk_relus, self.critic_relus = nets.trunk_relus, nets.critic_relus
        self.slots = nets.slots
        device = self.actor[0].device
        self.auto_alpha = isinstance(algos[0].alpha, AutoAlpha)
        if self.auto_alpha:
            log_alpha, target_entropy = stacking.log_alphas(algos)
            self.log_alpha = nn.Parameter(log_alpha)
            self.register_buffer("target_entropy", target_entropy)
            self.alpha_key = compat.log_alpha_key(algos[0])
        else:
            values = [float(a.alpha.value) for a in algos]
            self.register_buffer("fixed_alpha", torch.tensor(values, device=device))
            self.fixed_alpha64 = torch.tensor(values, dtype=torch.float64)  # stats, as Tianshou
        self.actor_optim, self.critic_optim, self.alpha_optim = stacking.adams(
            self, algos, fused_adam
        )
        stacking.load_optimizer_states(self, algos)
        check_noise(noise, generators, self.k)
        self.noise, self.generators = noise, None if generators is None else list(generators)
        self.register_buffer("active", torch.ones(self.k, dtype=torch.bool, device=device))

    def member_state_dict(self, k: int) -> dict[str, torch.Tensor]:
        """Member ``k``'s parameters under ``SAC.state_dict()``'s keys (no optimisers)."""
        return stacking.member_state_dict(self, k)

    def member_policy_state_dict(self, k: int) -> dict[str, torch.Tensor]:
        """Member ``k``'s ``policy.state_dict()`` (``policy_*.pt``'s ``"policy"``)."""
        return stacking.member_policy_state_dict(self, k)

    # -- forward passes -----------------------------------------------------------------
    @property
    def alpha(self) -> torch.Tensor:
        """alpha per member, ``[K]`` (float32, as Tianshou's ``alpha.value`` enters the loss)."""
        return self.log_alpha.detach().exp() if self.auto_alpha else self.fixed_alpha

    def actor_raw(
        self, obs: torch.Tensor, hidden_dtype: torch.dtype | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw head outputs ``[K, B, A]`` each for observations ``[K, B, *obs_shape]``
        (``hidden_dtype``: the trunk's dtype, :func:`stacked_mlp`)."""
        params, n = list(self.actor), len(self.trunk_relus)
        features = stacked_mlp(
            obs.flatten(2), params[: 2 * n], self.trunk_relus, hidden_dtype, True
        )
        raw1 = stacked_linear(features, params[2 * n], params[2 * n + 1])
        raw2 = stacked_linear(features, params[2 * n + 2], params[2 * n + 3])
        return raw1, raw2

    def q_values(
        self,
        obs: torch.Tensor,
        act: torch.Tensor,
        target: bool = False,
        detach: bool = False,
        hidden_dtype: torch.dtype | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Q1, Q2 ``[K, B, 1]`` of the critics (``target``: their Polyak targets)."""
        x = torch.cat([obs.flatten(2), act.flatten(2)], dim=2)
        names = ("critic1_target", "critic2_target") if target else ("critic1", "critic2")
        out = []
        for net in (getattr(self, name) for name in names):
            params = [p.detach() for p in net] if detach else list(net)
            out.append(stacked_mlp(x, params, self.critic_relus, hidden_dtype))
        return out[0], out[1]

    def sample(self, raw1: torch.Tensor, raw2: torch.Tensor, check: bool) -> Sample:
        """a ~ pi and log pi(a) per member (:func:`sample_group`; ``check``: the members'
        distribution parameters too)."""
        generators = None if self.noise == "shared" else self.generators
        return sample_group(self.spec, raw1, raw2, check, generators)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        """Actions ``[K, N, A]`` in the policy's output space (before Tianshou's bounding and
        scaling): the family's evaluation action, or a sample as in training."""
        raw1, raw2 = self.actor_raw(obs)
        if not deterministic:
            return self.sample(raw1, raw2, self.check_finite).act
        base = self.spec.distribution(raw1, raw2)
        return self.spec.family.to_action(self.spec.family.eval_action(base))

    # -- the update ---------------------------------------------------------------------
    def update(self, batch: GroupBatch) -> GroupedStats:
        """One SAC gradient step of every active member (Tianshou's ``SAC.update`` per member;
        with ``precision="bf16"`` its hidden layers in bfloat16)."""
        dtype = PRECISION_DTYPES[self.precision]
        bad = ~self.active.cpu()
        with torch.no_grad():  # the target: min_i Q'_i(s', a') - alpha log pi(a'|s')
            raw1, raw2 = self.actor_raw(batch.obs_next, dtype)
            nxt = self.sample(raw1, raw2, self.check_finite)
            q1, q2 = self.q_values(batch.obs_next, nxt.act, target=True, hidden_dtype=dtype)
            target = torch.min(q1, q2) - self.alpha.view(-1, 1, 1) * nxt.log_prob
            returns = one_step_returns(target, batch.rew, batch.terminated, self.gamma)
        bad |= ~nxt.ok.cpu()
        c1, c2, bad = self._critic_step(batch, returns, bad, dtype)
        actor_loss, now, bad = self._actor_step(batch.obs, bad, dtype)
        alpha_loss, bad = self._alpha_step(now.log_prob, bad)
        src, tgt = self.flats["critics"].data, self.flats["targets"].data
        step = partial(polyak, [src], [tgt], self.tau)
        guarded_step(step, tgt, self.flats["targets"].views, None, bad)
        finite = ~bad
        self.active &= finite.to(self.active.device)
        values = [actor_loss, c1, c2, self.alpha]
        values += [alpha_loss] if alpha_loss is not None else []
        cpu = torch.stack([v.detach() for v in values]).cpu().double()  # one transfer
        return GroupedStats(
            actor_loss=cpu[0],
            critic1_loss=cpu[1],
            critic2_loss=cpu[2],
            alpha=cpu[3] if self.auto_alpha else self.fixed_alpha64.clone(),
            alpha_loss=cpu[4] if alpha_loss is not None else None,
            finite=finite,
            active=self.active.cpu().clone(),
            failures=[a if a is not None else b for a, b in zip(nxt.failures, now.failures)],
        )

    def _critic_step(
        self, batch: GroupBatch, returns: torch.Tensor, bad: torch.Tensor, dtype: torch.dtype | None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        q1, q2 = self.q_values(batch.obs, batch.act, hidden_dtype=dtype)
        td1, td2 = q1.reshape(self.k, -1) - returns, q2.reshape(self.k, -1) - returns
        c1, c2 = td1.pow(2).mean(1), td2.pow(2).mean(1)
        flat = self.flats["critics"]
        flat.zero_grad()
        (c1.sum() + c2.sum()).backward()
        bad = self._flag(bad, [c1, c2], flat.grad, flat.views)
        guarded_step(self.critic_optim.step, flat.data, flat.views, self.critic_optim, bad)
        return c1, c2, bad

    def _actor_step(
        self, obs: torch.Tensor, bad: torch.Tensor, dtype: torch.dtype | None
    ) -> tuple[torch.Tensor, Sample, torch.Tensor]:
        raw1, raw2 = self.actor_raw(obs, dtype)
        now = self.sample(raw1, raw2, self.check_finite)
        bad = bad | ~now.ok.cpu()
        q1a, q2a = self.q_values(obs, now.act, detach=True, hidden_dtype=dtype)
        alpha = self.alpha.view(-1, 1)
        q_min = torch.min(q1a.reshape(self.k, -1), q2a.reshape(self.k, -1))
        actor_loss = (alpha * now.log_prob.reshape(self.k, -1) - q_min).mean(1)
        flat = self.flats["actor"]
        flat.zero_grad()
        actor_loss.sum().backward()
        bad = self._flag(bad, [actor_loss], flat.grad, flat.views)
        guarded_step(self.actor_optim.step, flat.data, flat.views, self.actor_optim, bad)
        return actor_loss, now, bad

    def _alpha_step(
        self, log_prob: torch.Tensor, bad: torch.Tensor
    ) -> tuple[torch.Tensor | None, torch.Tensor]:
        """Tianshou's ``AutoAlpha.update`` per member: -(log_alpha (H_target - H)).mean()."""
        if self.alpha_optim is None:
            return None, bad
        entropy = -log_prob.detach()
        deficit = self.target_entropy - entropy
        alpha_loss = -(self.log_alpha.view(-1, 1, 1) * deficit).mean((1, 2))
        self.alpha_optim.zero_grad()
        alpha_loss.sum().backward()
        bad = self._flag(bad, [alpha_loss], self.log_alpha.grad, lambda g: [g])
        guarded_step(self.alpha_optim.step, self.log_alpha, lambda t: [t], self.alpha_optim, bad)
        return alpha_loss, bad

    def _flag(
        self,
        bad: torch.Tensor,
        losses: list[torch.Tensor],
        grad: torch.Tensor | None,
        views: Callable[[torch.Tensor], list[torch.Tensor]],
    ) -> torch.Tensor:
        """:func:`flag_nonfinite` of the losses, and of the gradients with ``check_finite``."""
        if not self.check_finite:
            return flag_nonfinite(bad, losses)
        return flag_nonfinite(bad, losses, grad, views)

    def freeze(self, members: Sequence[int]) -> None:
        """Stop training ``members`` (their state stays as it is)."""
        self.active[list(members)] = False
