"""Tianshou ``SAC`` objects <-> a group's stacked weights.

A group (:class:`harness.update.GroupedSAC`) holds K harness algorithms' ``nn.Linear`` layers
stacked along a leading member axis: a weight ``[K, in, out]`` (the transpose of ``nn.Linear``'s
``[out, in]``) and a bias ``[K, 1, out]``; automatic alpha's ``log_alpha`` as ``[K]``. The
stacked tensors of one optimiser (the actor's; both critics'; both targets') lie end to end in
one 1-D storage (:class:`FlatStack`), their gradients in another, so that Adam, the Polyak
update, zeroing and the gradient check are one tensor each rather than one per layer. This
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
FLATS = {
    "actor": ("actor",),
    "critics": ("critic1", "critic2"),
    "targets": ("critic1_target", "critic2_target"),
}
"""Each :class:`FlatStack` of a group and the networks it holds, in order (the targets in the
critics' order, so that the Polyak update is element-wise on two storages)."""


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
    """A group optimiser, one member's optimiser, the parameters they step, and the storage
    the group's tensors lie in (``None``: log alpha, stepped as it is)."""

    group: torch.optim.Optimizer
    member: torch.optim.Optimizer
    params: list[ParamLink]
    flat: FlatStack | None


@dataclass(eq=False)
class FlatStack:
    """Stacked tensors laid end to end in one 1-D ``data`` storage.

    ``params`` are the per-layer tensors (``nn.Parameter`` views of ``data``, the autograd
    leaves the forward passes use); for trained tensors each ``.grad`` is a view of ``grad``,
    which autograd accumulates into in place (zero it with :meth:`zero_grad`, never set a
    gradient to ``None``). An optimiser steps ``data`` itself (its ``.grad`` is ``grad``);
    every op on ``data`` or ``grad`` is element-wise or per layer view, so it computes what the
    same op per layer computes.
    """

    data: torch.Tensor
    grad: torch.Tensor | None
    params: list[nn.Parameter]

    @classmethod
    def of(cls, tensors: Sequence[torch.Tensor], requires_grad: bool) -> FlatStack:
        """Copy ``tensors`` into one storage (and, with ``requires_grad``, zero gradients)."""
        total = sum(t.numel() for t in tensors)
        data = torch.empty(total, dtype=tensors[0].dtype, device=tensors[0].device)
        grad = torch.zeros_like(data) if requires_grad else None
        stack = cls(data, grad, [])
        for view, t in zip(stack.views(data, tensors), tensors):
            view.copy_(t)
            stack.params.append(nn.Parameter(view, requires_grad=requires_grad))
        if grad is not None:
            data.grad = grad
            for p, g in zip(stack.params, stack.views(grad)):
                p.grad = g
        return stack

    def views(
        self, flat: torch.Tensor, like: Sequence[torch.Tensor] | None = None
    ) -> list[torch.Tensor]:
        """``flat`` (``data``, ``grad`` or an optimiser state of ``data``) as per-layer views."""
        like = self.params if like is None else like
        chunks = flat.split([t.numel() for t in like])
        return [c.view(t.shape) for c, t in zip(chunks, like)]

    def zero_grad(self) -> None:
        """Zero the gradients in place (one op)."""
        assert self.grad is not None
        self.grad.zero_()


@dataclass(eq=False)
class StackedNetworks:
    """The members' networks stacked (:func:`stack_networks`)."""

    params: dict[str, nn.ParameterList]
    """:data:`NETWORKS` -> weights and biases ``[w0, b0, w1, b1, ...]``; the actor's trunk,
    then head1, then head2."""
    flats: dict[str, FlatStack]
    """:data:`FLATS` -> the storage of those networks (critic1's tensors, then critic2's)."""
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


def _stack(layers_per_member: Sequence[list[Layer]]) -> list[torch.Tensor]:
    """Weights ``[K, in, out]`` (transposed) and biases ``[K, 1, out]`` of the members' layers."""
    tensors = []
    for i in range(len(layers_per_member[0])):
        lins = [layers[i].linear for layers in layers_per_member]
        weight = torch.stack([lin.weight.detach().t() for lin in lins])
        bias = torch.stack([lin.bias.detach() for lin in lins]).unsqueeze(1)
        tensors += [weight, bias]
    return tensors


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
    tensors, slots = {}, {}
    for name in NETWORKS:
        layers = [member[name] for member in per_member]
        what = "the actor architecture" if name == "actor" else name
        same([[tuple(x.linear.weight.shape) for x in ls] for ls in layers], what)
        tensors[name] = _stack(layers)
        slots[name] = _slots(algos[0], layers[0])
    params, flats = {}, {}
    for flat, names in FLATS.items():
        stacked = [t for name in names for t in tensors[name]]
        flats[flat] = FlatStack.of(stacked, requires_grad=flat != "targets")
        views = iter(flats[flat].params)
        for name in names:
            params[name] = nn.ParameterList([next(views) for _ in tensors[name]])
    return StackedNetworks(
        params=params,
        flats=flats,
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
    """The Adams of ``group`` (a :class:`harness.update.GroupedSAC`) over the storage of its
    actor and of its critics (:class:`FlatStack`) and over ``log_alpha`` (automatic alpha),
    with the members' hyperparameters.

    Adam is element-wise, so one Adam over a storage computes what one per layer computes.
    ``fused`` (the default, ``--fused-adam``): the actor's and critics' Adam in torch's fused
    kernel (one pass over each storage; its last-bit rounding differs from the loop's).
    Otherwise (``--no-fused-adam``) torch's default on the CPU, the per-tensor loop, becomes
    its foreach form, which calls the same kernels (bitwise equal, ``tests/test_update.py``).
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
    actor_optim = torch.optim.Adam([group.flats["actor"].data], **actor_kw)
    critic_optim = torch.optim.Adam([group.flats["critics"].data], **critic_kw)
    alpha_optim = None
    if group.auto_alpha:
        alpha_kw = _adam_kwargs([compat.torch_optimizer(a.alpha) for a in algos], "alpha")
        alpha_optim = torch.optim.Adam([group.log_alpha], **alpha_kw)
    return actor_optim, critic_optim, alpha_optim


def optim_links(group: Any, algo: SAC) -> list[OptimLink]:
    """Each optimiser of ``group`` (a :class:`harness.update.GroupedSAC`) with ``algo``'s
    optimiser and the parameters they step (critic1's and critic2's links share the group's
    critic optimiser)."""
    layers = network_layers(algo)
    flats = group.flats
    sources = [
        (group.actor_optim, flats["actor"], group.actor, layers["actor"], algo.policy_optim),
        (group.critic_optim, flats["critics"], group.critic1, layers["critic1"], algo.critic_optim),
        (
            group.critic_optim,
            flats["critics"],
            group.critic2,
            layers["critic2"],
            algo.critic2_optim,
        ),
    ]
    links = []
    for group_optim, flat, stacked, member_layers, wrapper in sources:
        pairs = zip(stacked, _linear_params(member_layers))
        params = [ParamLink(s, p, layout) for s, (p, layout) in pairs]
        links.append(OptimLink(group_optim, compat.torch_optimizer(wrapper), params, flat))
    if group.alpha_optim is not None:
        params = [ParamLink(group.log_alpha, compat.log_alpha(algo.alpha), "scalar")]
        optim = compat.torch_optimizer(algo.alpha)
        links.append(OptimLink(group.alpha_optim, optim, params, None))
    return links


def stepped(link: OptimLink) -> torch.Tensor:
    """The tensor ``link.group`` steps: the storage of ``link.flat``, or log alpha itself."""
    return link.flat.data if link.flat is not None else link.params[0].stacked


def layer_views(link: OptimLink, tensor: torch.Tensor) -> list[torch.Tensor]:
    """``tensor`` (:func:`stepped`'s shape: the storage, its gradient or an Adam moment) as
    views, one per tensor of ``link.params``."""
    if link.flat is None:
        return [tensor]
    views = {id(p): v for p, v in zip(link.flat.params, link.flat.views(tensor))}
    return [views[id(p.stacked)] for p in link.params]


def stacked_states(link: OptimLink) -> list[dict[str, torch.Tensor]]:
    """The group optimiser's state of each of ``link.params``: views of its moments and the
    shared step count (``{}`` each while fresh)."""
    state = link.group.state.get(stepped(link), {})
    out: list[dict[str, torch.Tensor]] = [{} for _ in link.params]
    for key, value in state.items():
        views = [value] * len(out) if key == "step" else layer_views(link, value)
        for entry, view in zip(out, views):
            entry[key] = view
    return out


def load_optimizer_states(group: Any, algos: Sequence[SAC]) -> None:
    """Stack the members' Adam moments into ``group``'s optimisers (trained members must
    share the step count; fresh ones leave the group's optimisers fresh): member tensors into
    stacked ones (:func:`stacked_layout`), these end to end into the stepped tensor."""
    per_member = [optim_links(group, a) for a in algos]
    parts: dict[int, tuple[torch.optim.Optimizer, torch.Tensor, list[dict[str, Any]]]] = {}
    for links in zip(*per_member):  # one group optimiser and network, every member's
        target = stepped(links[0])
        _, _, stacked = parts.setdefault(id(target), (links[0].group, target, []))
        for params in zip(*(link.params for link in links)):  # one tensor, every member's
            states = [link.member.state.get(p.member, {}) for link, p in zip(links, params)]
            stacked.append({} if not any(states) else _stacked_state(states, params[0].layout))
    for optim, target, stacked in parts.values():
        if not any(stacked):
            continue
        if not all(stacked):
            raise ValueError("members of a group must all be fresh or all trained")
        same([float(p["step"]) for p in stacked], "the Adam step count")
        state = {"step": stacked[0]["step"]}
        for key in stacked[0]:
            if key != "step":
                state[key] = torch.cat([p[key].reshape(-1) for p in stacked]).view_as(target)
        optim.state[target] = state


def _stacked_state(states: list[dict[str, Any]], layout: Layout) -> dict[str, Any]:
    """The members' Adam states of one tensor as one state of its stacked tensor."""
    if not all(states):
        raise ValueError("members of a group must all be fresh or all trained")
    same([float(s["step"]) for s in states], "the Adam step count")
    return {
        key: states[0][key].clone()
        if key == "step"
        else stacked_layout([s[key] for s in states], layout)
        for key in states[0]
    }


def one_tensor_state(state: dict[str, Any]) -> dict[str, Any]:
    """An Adam ``state_dict`` over a group's per-layer tensors (what checkpoints of the
    per-layer layout hold) as one over their storage (:class:`FlatStack`): the moments end to
    end in parameter order; an Adam over one tensor is returned as it is."""
    groups = state["param_groups"]
    if len(groups) != 1 or len(groups[0]["params"]) == 1:
        return state
    ids, per = groups[0]["params"], state["state"]
    new_state: dict[int, dict[str, Any]] = {}
    if any(i in per for i in ids):
        first = per[ids[0]]
        new_state[0] = {"step": first["step"]}
        for key in first:
            if key != "step":
                new_state[0][key] = torch.cat([per[i][key].reshape(-1) for i in ids])
    return {"state": new_state, "param_groups": [{**groups[0], "params": [0]}]}
