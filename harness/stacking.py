"""Tianshou ``SAC`` objects <-> a group's stacked weights.

A group (:class:`harness.update.GroupedSAC`) holds K harness algorithms' ``nn.Linear`` layers
stacked along a leading member axis: a weight ``[K, in, out]`` (the transpose of ``nn.Linear``'s
``[out, in]``) and a bias ``[K, 1, out]``; automatic alpha's ``log_alpha`` as ``[K]``. This
module reads the Tianshou module layout (which layers, in which order, with which ReLUs), checks
that the members are one variant, stacks their weights and Adam states, and maps member k's
slices back to the keys of ``SAC.state_dict()``. Tianshou's private names go through
:mod:`harness.tianshou_compat`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import torch
from tianshou.algorithm import SAC
from tianshou.algorithm.modelfree.sac import AutoAlpha
from tianshou.utils.net.common import MLP, Net
from tianshou.utils.net.continuous import ContinuousCritic
from torch import nn

from harness import tianshou_compat as compat
from harness.policy import DistributionActor, FamilySACPolicy, PolicySpec

Layout = Literal["weight", "bias", "scalar"]
"""How a member's tensor sits in its stacked tensor: an ``nn.Linear`` weight ``[out, in]`` as
``[K, in, out]``, a bias ``[out]`` as ``[K, 1, out]``, a scalar (log alpha) as ``[K]``."""

ADAM_KEYS = ("lr", "betas", "eps", "weight_decay", "amsgrad", "maximize", "foreach")
ADAM_KEYS += ("capturable", "differentiable", "fused", "decoupled_weight_decay")
NETWORKS = ("actor", "critic1", "critic2", "critic1_target", "critic2_target")
"""The group's stacked networks (its ``nn.ParameterList`` attributes), in stacking order."""


@dataclass(frozen=True)
class Layer:
    """One ``nn.Linear`` of a Linear/ReLU sequence and whether a ReLU follows it."""

    linear: nn.Linear
    relu: bool


@dataclass(frozen=True)
class Slot:
    """Where a stacked tensor comes from: the member's state-dict key and its layout."""

    key: str
    layout: Layout


@dataclass(frozen=True, eq=False)
class ParamLink:
    """A group tensor and the member parameter whose slice it holds."""

    stacked: torch.Tensor
    member: torch.Tensor
    layout: Layout


@dataclass(frozen=True, eq=False)
class OptimLink:
    """A group optimiser, one member's optimiser, and the parameters they step."""

    group: torch.optim.Optimizer
    member: torch.optim.Optimizer
    params: list[ParamLink]


@dataclass(eq=False)
class StackedNetworks:
    """The members' networks stacked (:func:`stack_networks`)."""

    params: dict[str, nn.ParameterList]
    """:data:`NETWORKS` -> weights and biases ``[w0, b0, w1, b1, ...]``; the actor's trunk,
    then head1, then head2."""
    trunk_relus: list[bool]
    critic_relus: list[bool]
    slots: dict[str, list[Slot]]
    """:data:`NETWORKS` -> the member state-dict keys of the stacked tensors."""


# ------------------------------------------------------------------------------ structure


def relu_layers(modules: Sequence[nn.Module]) -> list[Layer]:
    """The layers of a Linear/ReLU sequence; ``ValueError`` for anything else."""
    layers: list[Layer] = []
    for module in modules:
        if type(module) is nn.Linear and module.bias is not None:
            layers.append(Layer(module, False))
        elif type(module) is nn.ReLU and layers and not layers[-1].relu:
            layers[-1] = Layer(layers[-1].linear, True)
        else:
            raise ValueError(f"grouped runs support Linear/ReLU MLPs only, not {module}")
    return layers


def actor_layers(actor: nn.Module) -> list[Layer]:
    """The trunk layers, then the two heads, of a :class:`DistributionActor` over a plain ReLU
    ``Net``."""
    net = getattr(actor, "preprocess", None)
    if type(actor) is not DistributionActor or type(net) is not Net:
        raise ValueError("grouped runs need the harness's DistributionActor")
    if net.use_dueling or net.softmax or net.num_atoms != 1 or type(net.model) is not MLP:
        raise ValueError("grouped runs need a plain MLP actor trunk")
    trunk = relu_layers(list(net.model.model))
    return [*trunk, Layer(actor.head1, False), Layer(actor.head2, False)]


def critic_layers(critic: nn.Module) -> list[Layer]:
    """The layers of a Tianshou ``ContinuousCritic(Net(..., concat=True))`` with ReLUs, such
    that applying them to ``cat([obs, act])`` is ``critic(obs, act)``; ``ValueError`` else."""
    net = getattr(critic, "preprocess", None)
    plain = (
        type(critic) is ContinuousCritic
        and not critic.apply_preprocess_net_to_obs_only
        and type(net) is Net
        and not (net.use_dueling or net.softmax or net.num_atoms != 1)
        and type(net.model) is MLP
        and type(critic.last) is MLP
    )
    if not plain:
        raise ValueError("grouped runs need Tianshou ContinuousCritic(Net(concat=True)) critics")
    layers = relu_layers([*net.model.model, *critic.last.model])
    if layers[-1].relu or layers[-1].linear.out_features != 1:
        raise ValueError("a critic must end in one linear output")
    return layers


def network_layers(algo: SAC) -> dict[str, list[Layer]]:
    """:data:`NETWORKS` -> ``algo``'s layers (the targets: the Polyak copies' modules)."""
    return {
        "actor": actor_layers(algo.policy.actor),
        "critic1": critic_layers(algo.critic),
        "critic2": critic_layers(algo.critic2),
        "critic1_target": critic_layers(algo.critic_old.module),
        "critic2_target": critic_layers(algo.critic2_old.module),
    }


def same(values: Sequence[Any], what: str) -> Any:
    """The common value of ``values``; ``ValueError`` naming ``what`` if they differ."""
    if any(v != values[0] for v in values[1:]):
        raise ValueError(f"members of a group must share {what}: {values}")
    return values[0]


def _check_wrappers(algo: SAC) -> None:
    """No gradient clipping or lr schedulers (per-member clipping is not implemented)."""
    for wrapper in (algo.policy_optim, algo.critic_optim, algo.critic2_optim):
        if compat.clips_gradients(wrapper):
            raise ValueError("grouped runs do not support gradient clipping")
    if algo.lr_schedulers:
        raise ValueError("grouped runs do not support learning-rate schedulers")
    if algo.n_step_return_horizon != 1:
        raise ValueError("grouped runs compute 1-step returns only")


def check_members(algos: Sequence[SAC]) -> PolicySpec:
    """Same variant everywhere; returns the members' :class:`PolicySpec`."""
    policies = [a.policy for a in algos]
    if not all(isinstance(p, FamilySACPolicy) for p in policies):
        raise ValueError("grouped runs need the harness's FamilySACPolicy")
    same([p.family.name for p in policies], "the distribution family")
    same([p.options for p in policies], "the distribution options")
    same([p.log_prob_jacobian for p in policies], "log_prob_jacobian")
    same([a.tau for a in algos], "tau")
    same([a.gamma for a in algos], "gamma")
    same([isinstance(a.alpha, AutoAlpha) for a in algos], "the alpha kind")
    for algo in algos:
        _check_wrappers(algo)
    same([p.check_finite for p in policies], "check_finite")
    return PolicySpec.of(policies[0])


# ------------------------------------------------------------------------------ stacking


def _stack(layers_per_member: Sequence[list[Layer]], requires_grad: bool) -> nn.ParameterList:
    """Weights ``[K, in, out]`` (transposed) and biases ``[K, 1, out]`` of the members' layers."""
    tensors = []
    for i in range(len(layers_per_member[0])):
        lins = [layers[i].linear for layers in layers_per_member]
        weight = torch.stack([lin.weight.detach().t() for lin in lins]).contiguous()
        bias = torch.stack([lin.bias.detach() for lin in lins]).unsqueeze(1).contiguous()
        tensors += [weight, bias]
    return nn.ParameterList([nn.Parameter(t, requires_grad=requires_grad) for t in tensors])


def _linear_params(layers: list[Layer]) -> list[tuple[torch.Tensor, Layout]]:
    """Each layer's weight, then its bias (the stacking order), with their layouts."""
    return [
        (t, lay)
        for x in layers
        for t, lay in ((x.linear.weight, "weight"), (x.linear.bias, "bias"))
    ]


def _slots(algo: SAC, layers: list[Layer]) -> list[Slot]:
    """State-dict keys of ``layers``' weights and biases, in stacking order."""
    names = {id(m): name for name, m in algo.named_modules()}
    return [Slot(names[id(x.linear)] + "." + p, p) for x in layers for p in ("weight", "bias")]


def stack_networks(algos: Sequence[SAC]) -> StackedNetworks:
    """The members' actors, critics and targets stacked (one architecture, else
    ``ValueError``)."""
    per_member = [network_layers(a) for a in algos]
    params, slots = {}, {}
    for name in NETWORKS:
        layers = [member[name] for member in per_member]
        what = "the actor architecture" if name == "actor" else name
        same([[tuple(x.linear.weight.shape) for x in ls] for ls in layers], what)
        params[name] = _stack(layers, requires_grad=not name.endswith("_target"))
        slots[name] = _slots(algos[0], layers[0])
    return StackedNetworks(
        params=params,
        trunk_relus=[x.relu for x in per_member[0]["actor"][:-2]],
        critic_relus=[x.relu for x in per_member[0]["critic1"]],
        slots=slots,
    )


def log_alphas(algos: Sequence[SAC]) -> tuple[torch.Tensor, torch.Tensor]:
    """Automatic alpha: the members' ``log_alpha`` ``[K]`` and target entropies ``[K, 1, 1]``."""
    log_alpha = torch.stack([compat.log_alpha(a.alpha).detach() for a in algos]).contiguous()
    targets = [compat.target_entropy(a.alpha) for a in algos]
    return log_alpha, torch.tensor(targets, device=log_alpha.device).view(-1, 1, 1)


def member_view(stacked: torch.Tensor, k: int, layout: Layout) -> torch.Tensor:
    """Member ``k``'s slice in the member's layout: ``[out, in]`` for a weight, ``[out]`` for a
    bias, the value itself for a scalar."""
    if layout == "scalar":
        return stacked[k].clone()
    return stacked[k].t().contiguous() if layout == "weight" else stacked[k, 0].contiguous()


def stacked_layout(tensors: Sequence[torch.Tensor], layout: Layout) -> torch.Tensor:
    """Inverse of :func:`member_view` for K member tensors."""
    if layout == "weight":
        return torch.stack([t.t() for t in tensors]).contiguous()
    stacked = torch.stack(list(tensors))
    return (stacked if layout == "scalar" else stacked.unsqueeze(1)).contiguous()


def member_state_dict(group: Any, k: int) -> dict[str, torch.Tensor]:
    """Member ``k`` of ``group`` (a :class:`harness.update.GroupedSAC`) under the keys of
    ``SAC.state_dict()``: its networks (:attr:`StackedNetworks.slots`) and log alpha."""
    state: dict[str, torch.Tensor] = {}
    for name, slots in group.slots.items():
        for tensor, slot in zip(getattr(group, name), slots):
            state[slot.key] = member_view(tensor.detach(), k, slot.layout)
    if group.auto_alpha:
        state[group.alpha_key] = member_view(group.log_alpha.detach(), k, "scalar")
    return state


def member_policy_state_dict(group: Any, k: int) -> dict[str, torch.Tensor]:
    """Member ``k``'s ``policy.state_dict()`` (what ``policy_*.pt`` stores under ``"policy"``)."""
    prefix = "policy."
    state = member_state_dict(group, k)
    return {key[len(prefix) :]: v for key, v in state.items() if key.startswith(prefix)}


# ------------------------------------------------------------------------------ optimisers


def _adam_kwargs(optims: Sequence[torch.optim.Optimizer], what: str) -> dict[str, Any]:
    """The members' common Adam hyperparameters (one param group each, same kernel)."""
    for optim in optims:
        if type(optim) is not torch.optim.Adam or len(optim.param_groups) != 1:
            raise ValueError(f"grouped runs need one plain Adam param group ({what})")
    groups = [optim.param_groups[0] for optim in optims]
    return {key: same([g[key] for g in groups], f"{what} Adam {key}") for key in ADAM_KEYS}


def adams(
    group: Any, algos: Sequence[SAC], fused: bool
) -> tuple[torch.optim.Adam, torch.optim.Adam, torch.optim.Adam | None]:
    """The Adams of ``group`` (a :class:`harness.update.GroupedSAC`) over its stacked ``actor``,
    ``critic_params`` and ``log_alpha`` (automatic alpha) with the members' hyperparameters.

    ``fused`` (``--fused-adam``): the actor's and critics' Adam in torch's fused kernel (one
    kernel per tensor; last-bit rounding differs). Otherwise torch's default on the CPU, the
    per-tensor loop, becomes its foreach form, which calls the same per-tensor kernels in one
    call (bitwise equal, ``tests/test_update.py``).
    """
    actor_kw = _adam_kwargs([compat.torch_optimizer(a.policy_optim) for a in algos], "actor")
    critic_optims = [compat.torch_optimizer(a.critic_optim) for a in algos]
    critic_optims += [compat.torch_optimizer(a.critic2_optim) for a in algos]
    critic_kw = _adam_kwargs(critic_optims, "critic")
    for kw in (actor_kw, critic_kw):
        if fused:
            kw.update(fused=True, foreach=None)
        elif kw["foreach"] is None and group.actor[0].device.type == "cpu":
            kw["foreach"] = True
    actor_optim = torch.optim.Adam(list(group.actor), **actor_kw)
    critic_optim = torch.optim.Adam(group.critic_params, **critic_kw)
    alpha_optim = None
    if group.auto_alpha:
        alpha_kw = _adam_kwargs([compat.torch_optimizer(a.alpha) for a in algos], "alpha")
        alpha_optim = torch.optim.Adam([group.log_alpha], **alpha_kw)
    return actor_optim, critic_optim, alpha_optim


def optim_links(group: Any, algo: SAC) -> list[OptimLink]:
    """Each optimiser of ``group`` (a :class:`harness.update.GroupedSAC`) with ``algo``'s
    optimiser and the parameters they step."""
    layers = network_layers(algo)
    sources = [
        (group.actor_optim, group.actor, layers["actor"], algo.policy_optim),
        (group.critic_optim, group.critic1, layers["critic1"], algo.critic_optim),
        (group.critic_optim, group.critic2, layers["critic2"], algo.critic2_optim),
    ]
    links = []
    for group_optim, stacked, member_layers, wrapper in sources:
        pairs = zip(stacked, _linear_params(member_layers))
        params = [ParamLink(s, p, layout) for s, (p, layout) in pairs]
        links.append(OptimLink(group_optim, compat.torch_optimizer(wrapper), params))
    if group.alpha_optim is not None:
        params = [ParamLink(group.log_alpha, compat.log_alpha(algo.alpha), "scalar")]
        links.append(OptimLink(group.alpha_optim, compat.torch_optimizer(algo.alpha), params))
    return links


def load_optimizer_states(group: Any, algos: Sequence[SAC]) -> None:
    """Stack the members' Adam moments into ``group``'s optimisers (trained members must
    share the step count; fresh ones leave the group's optimisers fresh)."""
    per_member = [optim_links(group, a) for a in algos]
    for links in zip(*per_member):  # one group optimiser, every member's
        for params in zip(*(link.params for link in links)):  # one tensor, every member's
            states = [link.member.state.get(p.member, {}) for link, p in zip(links, params)]
            if not any(states):
                continue
            if not all(states):
                raise ValueError("members of a group must all be fresh or all trained")
            same([float(s["step"]) for s in states], "the Adam step count")
            new = {"step": states[0]["step"].clone()}
            for key in states[0]:
                if key != "step":
                    new[key] = stacked_layout([s[key] for s in states], params[0].layout)
            links[0].group.state[params[0].stacked] = new
