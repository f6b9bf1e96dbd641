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
* Adam: one ``torch.optim.Adam`` over the stacked tensors with the members' hyperparameters
  (on the CPU in torch's foreach form, which runs the per-tensor kernels of torch's default
  loop: the same bits). Adam is element-wise, so it is K independent Adams; the step counter
  is shared (all members step together);
* Polyak: ``tgt <- tau * src + (1 - tau) * tgt`` with Tianshou's rounding (three
  ``_foreach`` calls).

Exactness. The arithmetic is Tianshou's, op for op, but a batched product
(:class:`StackedLinear`, whose layout depends on the layer's shape) is not the kernel
``F.linear`` calls, and which kernels run depends on the CPU (MKL/oneDNN dispatch on AVX2,
AVX-512, AMX). Results therefore equal Tianshou's ``SAC.update`` (``--reference-update``) to
float32 rounding, not bit for bit, and a member of a K-group equals its group of one to
rounding. Two runs of one command on one machine are bitwise equal (``tests/test_engine.py``).

Randomness. ``noise="per_member"`` (the default of :mod:`harness.engine`): member k samples
with its own ``torch.Generator`` (the global generator's state is swapped in for its draws, so
every sampler, TFP's seeds included, uses it); the distribution calls run once per member (a
loop over K), so member k's draws do not depend on the other members. ``noise="shared"``: one
draw from torch's global generator for all members (one ``rsample`` on ``[K, B, A]``).
Gaussian noise is a fixed number of normals per element, so the other members' noise does
not depend on member k's values; torch's Beta sampler is a rejection sampler whose use of the
stream depends on the concentrations, so a change of one member shifts the draws of the
others (each draw is still an exact sample of its own distribution).

Divergence. Every update checks each member (distribution parameters at s' and s, critic and
actor losses, per-member gradient sums, the alpha loss, and Beta-AD's derivative check inside
the sampler). A member that fails a check is *frozen*: from that point of the update on,
each optimiser step and the Polyak update restore its slices (parameters and Adam moments)
afterwards, so its state is the one a single run would stop in; it stays frozen for all later
updates (``active`` mask) and its values cannot reach the other members (every op is per
member). Non-finite distribution parameters of a failing member are replaced by those of raw
outputs 0 before sampling (torch's and Beta-AD's samplers must not see NaN).

Precision. ``precision="bf16"`` (``--precision bf16``) runs the hidden layers of the update's
passes in bfloat16 (:func:`stacked_mlp`); everything the losses are made of stays float32.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from tianshou.algorithm import SAC
from tianshou.algorithm.modelfree.sac import AutoAlpha
from tianshou.data import Batch, ReplayBuffer
from tianshou.utils.net.common import MLP, Net
from tianshou.utils.net.continuous import ContinuousCritic
from torch import nn
from torch.distributions import Distribution, Independent

from distributions import NonFiniteGradientError
from distributions.registry import DistOptions, Family
from harness.policy import DistributionActor, FamilySACPolicy

Noise = Literal["shared", "per_member"]
#: The dtype of the update's hidden layers per ``--precision`` (``None``: float32 throughout).
PRECISION_DTYPES: dict[str, torch.dtype | None] = {"fp32": None, "bf16": torch.bfloat16}
ADAM_KEYS = ("lr", "betas", "eps", "weight_decay", "amsgrad", "maximize", "foreach")
ADAM_KEYS += ("capturable", "differentiable", "fused", "decoupled_weight_decay")


# ------------------------------------------------------------------------------ data types


@dataclass
class GroupBatch:
    """Per-member mini-batches: obs ``[K, B, obs]``, act ``[K, B, A]``, rew ``[K, B]`` (float64,
    as the buffer stores it), terminated ``[K, B]`` (bool), obs_next ``[K, B, obs]``."""

    obs: torch.Tensor
    act: torch.Tensor
    rew: torch.Tensor
    terminated: torch.Tensor
    obs_next: torch.Tensor


@dataclass
class GroupedStats:
    """One update's per-member statistics, ``[K]`` CPU tensors.

    ``finite``: every check of this update passed for the member (its step was applied);
    ``active``: the member is still trained after this update (``active`` of before and
    ``finite``). ``alpha`` is the value after the update, ``alpha_loss`` ``None`` for a fixed
    alpha (Tianshou's ``SACTrainingStats``).
    """

    actor_loss: torch.Tensor
    critic1_loss: torch.Tensor
    critic2_loss: torch.Tensor
    alpha: torch.Tensor
    alpha_loss: torch.Tensor | None
    finite: torch.Tensor
    active: torch.Tensor


@dataclass(frozen=True)
class _Slot:
    """Where a stacked tensor comes from: the member's state-dict key, weight or bias."""

    key: str
    weight: bool


Layers = list[tuple[nn.Linear, bool]]
OptimLink = tuple[torch.optim.Optimizer, list[tuple[torch.Tensor, torch.Tensor, bool | None]], Any]
"""(group optimiser, [(stacked tensor, member parameter, weight?)], member optimiser)."""


# ------------------------------------------------------------------------------ structure


def _relu_layers(modules: Sequence[nn.Module]) -> Layers:
    """``[(linear, relu_after), ...]`` of a Linear/ReLU sequence; ``ValueError`` otherwise."""
    layers: Layers = []
    for module in modules:
        if type(module) is nn.Linear and module.bias is not None:
            layers.append((module, False))
        elif type(module) is nn.ReLU and layers and not layers[-1][1]:
            layers[-1] = (layers[-1][0], True)
        else:
            raise ValueError(f"grouped runs support Linear/ReLU MLPs only, not {module}")
    return layers


def actor_layers(actor: nn.Module) -> tuple[Layers, nn.Linear, nn.Linear]:
    """Trunk layers and the two heads of a :class:`DistributionActor` over a plain ReLU Net."""
    net = getattr(actor, "preprocess", None)
    if type(actor) is not DistributionActor or type(net) is not Net:
        raise ValueError("grouped runs need the harness's DistributionActor")
    if net.use_dueling or net.softmax or net.num_atoms != 1 or type(net.model) is not MLP:
        raise ValueError("grouped runs need a plain MLP actor trunk")
    return _relu_layers(list(net.model.model)), actor.head1, actor.head2


def critic_layers(critic: nn.Module) -> Layers:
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
    layers = _relu_layers([*net.model.model, *critic.last.model])
    if layers[-1][1] or layers[-1][0].out_features != 1:
        raise ValueError("a critic must end in one linear output")
    return layers


def _targets(algo: SAC) -> tuple[nn.Module, nn.Module]:
    """The Polyak targets of ``critic`` and ``critic2`` (the modules, not their wrappers)."""
    pairs = {id(p.source): p.target for p in algo._lagged_networks._lagged_network_pairs}
    return pairs[id(algo.critic)], pairs[id(algo.critic2)]


def _module_names(algo: SAC) -> dict[int, str]:
    return {id(m): name for name, m in algo.named_modules()}


def _slots(layers: Layers, names: dict[int, str]) -> list[_Slot]:
    """State-dict keys of ``layers``' weights and biases, in stacking order."""
    slots = []
    for linear, _ in layers:
        slots += [
            _Slot(names[id(linear)] + ".weight", True),
            _Slot(names[id(linear)] + ".bias", False),
        ]
    return slots


def _stack(layers_per_member: Sequence[Layers], requires_grad: bool) -> nn.ParameterList:
    """Weights ``[K, in, out]`` (transposed) and biases ``[K, 1, out]`` of the members' layers."""
    tensors = []
    for i in range(len(layers_per_member[0])):
        lins = [layers[i][0] for layers in layers_per_member]
        weight = torch.stack([lin.weight.detach().t() for lin in lins]).contiguous()
        bias = torch.stack([lin.bias.detach() for lin in lins]).unsqueeze(1).contiguous()
        tensors += [weight, bias]
    return nn.ParameterList([nn.Parameter(t, requires_grad=requires_grad) for t in tensors])


def _linear_params(layers: Layers) -> list[tuple[torch.Tensor, bool]]:
    """``[(weight, True), (bias, False), ...]`` of ``layers`` (the stacking order)."""
    return [(t, w) for lin, _ in layers for t, w in ((lin.weight, True), (lin.bias, False))]


def _member_view(stacked: torch.Tensor, k: int, weight: bool | None) -> torch.Tensor:
    """Member ``k``'s slice in ``nn.Linear`` layout: ``[out, in]`` for a weight, ``[out]`` for
    a bias (``weight=None``: a per-member scalar such as log alpha)."""
    if weight is None:
        return stacked[k].clone()
    return stacked[k].t().contiguous() if weight else stacked[k, 0].contiguous()


def _stacked_layout(tensors: Sequence[torch.Tensor], weight: bool | None) -> torch.Tensor:
    """Inverse of :func:`_member_view` for K member tensors."""
    if weight:
        return torch.stack([t.t() for t in tensors]).contiguous()
    stacked = torch.stack(list(tensors))
    return (stacked if weight is None else stacked.unsqueeze(1)).contiguous()


def _same(values: Sequence[Any], what: str) -> Any:
    if any(v != values[0] for v in values[1:]):
        raise ValueError(f"members of a group must share {what}: {values}")
    return values[0]


def _adam_kwargs(optims: Sequence[torch.optim.Optimizer], what: str) -> dict[str, Any]:
    """The members' common Adam hyperparameters (one param group each, same kernel)."""
    for optim in optims:
        if type(optim) is not torch.optim.Adam or len(optim.param_groups) != 1:
            raise ValueError(f"grouped runs need one plain Adam param group ({what})")
    groups = [optim.param_groups[0] for optim in optims]
    return {key: _same([g[key] for g in groups], f"{what} Adam {key}") for key in ADAM_KEYS}


def _check_wrappers(algo: SAC) -> None:
    """No gradient clipping or lr schedulers (per-member clipping is not implemented)."""
    for wrapper in (algo.policy_optim, algo.critic_optim, algo.critic2_optim):
        if wrapper._max_grad_norm is not None:
            raise ValueError("grouped runs do not support gradient clipping")
    if algo.lr_schedulers:
        raise ValueError("grouped runs do not support learning-rate schedulers")
    if algo.n_step_return_horizon != 1:
        raise ValueError("grouped runs compute 1-step returns only")


# ------------------------------------------------------------------------------ math


NARROW, WIDE = 16, 64
"""In a group of K > 1, a layer with one width up to ``NARROW`` and the other at least ``WIDE``
(actor heads, critic outputs, first layers of the paper's 256-wide networks) goes through
:class:`StackedLinear`: MKL's batched GEMM runs those shapes 3-10x below its rate
(``docs/throughput.md``). At K = 1 its Python-level backward costs what it saves (the update
was 1.1-1.2 ms slower with it in two interleaved A/B runs on an AMD EPYC), and small layers
everywhere (the tests' 16-wide networks) are dispatch-bound: both stay on ``torch.baddbmm``."""


def _t(x: torch.Tensor) -> torch.Tensor:
    return x.transpose(1, 2)


class StackedLinear(torch.autograd.Function):
    """``x @ weight + bias`` per member (``[K, B, in] x [K, in, out] + [K, 1, out]``) with its
    own backward, so that each of the three products runs in the layout MKL does fast:

    * forward: ``baddbmm``; for a narrow ``out`` (heads, critic outputs) the transposed
      product ``(bias^T + weight^T x^T)^T``;
    * input gradient ``g weight^T``: for ``out = 1`` the broadcast product (a one-term sum is a
      single multiply); for a narrow ``in`` (the first layers) ``(weight g^T)^T``;
    * weight gradient ``x^T g``: for a narrow ``out`` ``(g^T x)^T``;
    * bias gradient: ``g`` summed over the batch, as autograd reduces ``baddbmm``'s.

    Each is the same sum of the same products as ``torch.baddbmm`` and its autograd backward;
    only the GEMM kernel (and so the order of the additions inside it) differs.
    """

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> Any:
        ctx.save_for_backward(x, weight)
        if weight.shape[2] <= NARROW:
            out = torch.baddbmm(_t(bias), _t(weight).contiguous(), _t(x))
            return _t(out).clone(memory_format=torch.contiguous_format)  # never a view
        return torch.baddbmm(bias, x, weight)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> Any:
        x, weight = ctx.saved_tensors
        fan_in, fan_out = weight.shape[1], weight.shape[2]
        grad_x = grad_w = grad_b = None
        if ctx.needs_input_grad[0]:
            if fan_out == 1:
                grad_x = grad * _t(weight)
            elif fan_in <= NARROW:
                grad_x = _t(torch.bmm(weight, _t(grad)))
            else:
                grad_x = torch.bmm(grad, _t(weight))
        if ctx.needs_input_grad[1]:
            if fan_out <= NARROW:
                grad_w = _t(torch.bmm(_t(grad), x))
            else:
                grad_w = torch.bmm(_t(x), grad)
        if ctx.needs_input_grad[2]:
            grad_b = grad.sum(1, keepdim=True)
        return grad_x, grad_w, grad_b


def stacked_linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """``x @ weight + bias`` per member: ``[K, B, in] x [K, in, out] + [K, 1, out]``:
    :class:`StackedLinear` for a narrow layer of a group (:data:`NARROW`), else
    ``torch.baddbmm`` and its autograd backward (the same products)."""
    members, fan_in, fan_out = weight.shape
    if members > 1 and min(fan_in, fan_out) <= NARROW and max(fan_in, fan_out) >= WIDE:
        return StackedLinear.apply(x, weight, bias)
    return torch.baddbmm(bias, x, weight)


def stacked_mlp(
    x: torch.Tensor,
    params: Sequence[torch.Tensor],
    relus: Sequence[bool],
    hidden_dtype: torch.dtype | None = None,
    last_hidden: bool = False,
) -> torch.Tensor:
    """Apply stacked layers ``params = [w0, b0, w1, b1, ...]`` with ReLUs after ``relus``.

    ``hidden_dtype`` (``--precision bf16``): the hidden layers -- every layer but the last,
    and the last too when ``last_hidden`` (an actor trunk, whose output feeds the heads) --
    run in that dtype on casts of the fp32 weights, inputs and biases (the casts are part of
    the graph, so the gradients reach the fp32 weights as fp32); the output is float32.
    """
    n = len(relus)
    for i, relu in enumerate(relus):
        w, b = params[2 * i], params[2 * i + 1]
        if hidden_dtype is not None and (i < n - 1 or last_hidden):
            x = stacked_linear(x.to(hidden_dtype), w.to(hidden_dtype), b.to(hidden_dtype))
        else:
            x = stacked_linear(x.float(), w, b)
        if relu:  # in place on the fresh output: same values, one tensor fewer
            x = torch.relu_(x)
    return x.float()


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


def sample_actions(spec: PolicySpec, base: Distribution) -> tuple[torch.Tensor, torch.Tensor]:
    """The training branch of :meth:`FamilySACPolicy.forward` for any batch shape.

    :return: the action ``to_action(z)`` of z ~ ``base`` and log pi(z) summed over the last
        axis with a trailing axis of 1 (minus A log|da/dz| with ``log_prob_jacobian``).
    """
    dist = Independent(base, 1)
    sample = dist.rsample()
    log_prob = dist.log_prob(sample).unsqueeze(-1)
    if spec.log_prob_jacobian and spec.family.log_abs_det:
        log_prob = log_prob - spec.family.log_abs_det * sample.shape[-1]
    return spec.family.to_action(sample), log_prob


def finite_parameters(dist: Distribution) -> torch.Tensor:
    """Per member (leading axis): every distribution parameter finite.

    The per-member form of ``FamilySACPolicy._check``.
    """
    ok = None
    for name in dist.arg_constraints:
        p = getattr(dist, name)
        flags = torch.isfinite(p).flatten(1).all(1)
        ok = flags if ok is None else ok & flags
    assert ok is not None
    return ok


def _neutral(raw: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
    """``raw`` with the rows of members not ``ok`` replaced by zeros."""
    return torch.where(ok.view(-1, 1, 1), raw, torch.zeros_like(raw))


def per_member_sum(tensors: Sequence[torch.Tensor]) -> torch.Tensor:
    """Sum of every tensor's sum per member (the harness's gradient check, per member)."""
    return torch.stack([t.reshape(t.shape[0], -1).sum(1) for t in tensors]).sum(0)


def default_generator(device: torch.device) -> torch.Generator:
    """Torch's global generator of ``device`` (what the distributions draw from)."""
    if device.type == "cuda":
        index = device.index if device.index is not None else torch.cuda.current_device()
        return torch.cuda.default_generators[index]
    return torch.default_generator


@contextmanager
def drawing_from(generator: torch.Generator | None, device: torch.device) -> Iterator[None]:
    """Let the global generator of ``device`` draw from ``generator``'s stream, then advance
    ``generator`` by what was drawn and put the global stream back (``None``: draw from the
    global stream itself)."""
    if generator is None:
        yield
        return
    default = default_generator(device)
    saved = default.get_state()
    default.set_state(generator.get_state())
    try:
        yield
    finally:
        generator.set_state(default.get_state())
        default.set_state(saved)


# ------------------------------------------------------------------------------ the group


class GroupedSAC(nn.Module):
    """K SAC runs of one variant with stacked weights (see the module docstring).

    Build it from K harness algorithms (``build_algorithm`` after
    ``seed_everything(seed_k)``), so member k starts from run k's weights (and Adam state, if
    the algorithms have trained). Tensors, all leading axis K:

    * ``actor``: trunk ``[w, b]`` pairs, then head1 ``w, b``, then head2 ``w, b``;
    * ``critic1``, ``critic2``, ``critic1_target``, ``critic2_target``: ``[w, b]`` pairs;
    * ``log_alpha`` ``[K]`` (automatic alpha) or the fixed ``alpha`` buffer ``[K]``.

    :param noise: ``"shared"`` (one draw for all members) or ``"per_member"`` (each member
        samples from ``generators[k]``; see the module docstring).
    :param fused_adam: the actor's and critics' Adam in torch's fused kernel.
    :param precision: ``"fp32"``, or ``"bf16"``: the hidden layers of every forward and
        backward pass of :meth:`update` in bfloat16 (:func:`stacked_mlp`); parameters, Adam,
        the actor heads, the critics' output layers, Q-values, targets, losses, alpha and the
        distributions stay float32, and :meth:`act` (collection, evaluation) runs in float32.
    """

    def __init__(
        self,
        algos: Sequence[SAC],
        noise: Noise = "shared",
        generators: Sequence[torch.Generator] | None = None,
        precision: str = "fp32",
        fused_adam: bool = False,
    ) -> None:
        super().__init__()
        if precision not in PRECISION_DTYPES:
            raise ValueError(
                f"unknown precision {precision!r}; choose from {list(PRECISION_DTYPES)}"
            )
        if not algos:
            raise ValueError("a group needs at least one member")
        self.k = len(algos)
        self.spec = self._check_members(algos)
        self.precision = precision
        self.hidden_dtype: torch.dtype | None = None  # float32 everywhere outside update()
        self.tau, self.gamma = algos[0].tau, algos[0].gamma
        self.check_finite = self.spec.check_finite
        self._stack_networks(algos)
        self._stack_alpha(algos)
        self._make_optimizers(algos, fused_adam)
        self._load_optimizer_states(algos)
        self.set_noise(noise, generators)
        self.failures: dict[int, str] = {}
        """Member -> the first sampler error that failed it (read and cleared by the engine)."""
        device = self.actor[0].device
        self.register_buffer("active", torch.ones(self.k, dtype=torch.bool, device=device))

    # -- construction -------------------------------------------------------------------
    def _check_members(self, algos: Sequence[SAC]) -> PolicySpec:
        """Same variant everywhere; returns the members' :class:`PolicySpec`."""
        policies = [a.policy for a in algos]
        if not all(isinstance(p, FamilySACPolicy) for p in policies):
            raise ValueError("grouped runs need the harness's FamilySACPolicy")
        _same([p.family.name for p in policies], "the distribution family")
        _same([p.options for p in policies], "the distribution options")
        _same([p.log_prob_jacobian for p in policies], "log_prob_jacobian")
        _same([a.tau for a in algos], "tau")
        _same([a.gamma for a in algos], "gamma")
        _same([isinstance(a.alpha, AutoAlpha) for a in algos], "the alpha kind")
        for algo in algos:
            _check_wrappers(algo)
        _same([p.check_finite for p in policies], "check_finite")
        return PolicySpec.of(policies[0])

    def _stack_networks(self, algos: Sequence[SAC]) -> None:
        actors = [actor_layers(a.policy.actor) for a in algos]
        shapes = [[tuple(lin.weight.shape) for lin, _ in trunk] for trunk, _, _ in actors]
        _same(shapes, "the actor architecture")
        trunk_layers = [[*trunk, (h1, False), (h2, False)] for trunk, h1, h2 in actors]
        self.trunk_relus = [relu for _, relu in actors[0][0]]
        critics = {
            "critic1": [critic_layers(a.critic) for a in algos],
            "critic2": [critic_layers(a.critic2) for a in algos],
            "critic1_target": [critic_layers(_targets(a)[0]) for a in algos],
            "critic2_target": [critic_layers(_targets(a)[1]) for a in algos],
        }
        for name, layers in critics.items():
            _same([[tuple(lin.weight.shape) for lin, _ in ls] for ls in layers], name)
        self.critic_relus = [relu for _, relu in critics["critic1"][0]]
        self.actor = _stack(trunk_layers, requires_grad=True)
        self.critic1 = _stack(critics["critic1"], requires_grad=True)
        self.critic2 = _stack(critics["critic2"], requires_grad=True)
        self.critic1_target = _stack(critics["critic1_target"], requires_grad=False)
        self.critic2_target = _stack(critics["critic2_target"], requires_grad=False)
        names = _module_names(algos[0])
        self.slots: dict[str, list[_Slot]] = {
            "actor": _slots(trunk_layers[0], names),
            **{name: _slots(layers[0], names) for name, layers in critics.items()},
        }

    def _stack_alpha(self, algos: Sequence[SAC]) -> None:
        self.auto_alpha = isinstance(algos[0].alpha, AutoAlpha)
        if self.auto_alpha:
            logs = [a.alpha._log_alpha.detach() for a in algos]
            self.log_alpha = nn.Parameter(torch.stack(logs).contiguous())
            targets = [float(a.alpha._target_entropy) for a in algos]
            target = torch.tensor(targets, device=self.log_alpha.device).view(-1, 1, 1)
            self.register_buffer("target_entropy", target)
            self.alpha_key = _module_names(algos[0])[id(algos[0].alpha)] + "._log_alpha"
        else:
            values = [float(a.alpha.value) for a in algos]
            device = self.actor[0].device
            self.register_buffer("fixed_alpha", torch.tensor(values, device=device))
            self.fixed_alpha64 = torch.tensor(values, dtype=torch.float64)  # stats, as Tianshou

    def _make_optimizers(self, algos: Sequence[SAC], fused: bool) -> None:
        actor_kw = _adam_kwargs([a.policy_optim._optim for a in algos], "actor")
        critic_optims = [a.critic_optim._optim for a in algos]
        critic_optims += [a.critic2_optim._optim for a in algos]
        critic_kw = _adam_kwargs(critic_optims, "critic")
        for kw in (actor_kw, critic_kw):
            if fused:  # --fused-adam: one fused kernel per tensor (last-bit rounding differs)
                kw.update(fused=True, foreach=None)
            elif kw["foreach"] is None and self.actor[0].device.type == "cpu":
                # torch's default on the CPU is the per-tensor loop; its foreach form calls the
                # same per-tensor kernels in one call (bitwise equal, tests/test_update.py)
                kw["foreach"] = True
        self.actor_optim = torch.optim.Adam(list(self.actor), **actor_kw)
        self.critic_params = [*self.critic1, *self.critic2]
        self.critic_optim = torch.optim.Adam(self.critic_params, **critic_kw)
        self.alpha_optim: torch.optim.Adam | None = None
        if self.auto_alpha:
            alpha_kw = _adam_kwargs([a.alpha._optim for a in algos], "alpha")
            self.alpha_optim = torch.optim.Adam([self.log_alpha], **alpha_kw)

    def _optim_links(self, algo: SAC) -> list[OptimLink]:
        """Each group optimiser with ``algo``'s optimiser and the parameters they step."""
        trunk, h1, h2 = actor_layers(algo.policy.actor)
        sources = [
            (self.actor_optim, self.actor, [*trunk, (h1, False), (h2, False)], algo.policy_optim),
            (self.critic_optim, self.critic1, critic_layers(algo.critic), algo.critic_optim),
            (self.critic_optim, self.critic2, critic_layers(algo.critic2), algo.critic2_optim),
        ]
        links: list[OptimLink] = []
        for group_optim, stacked, layers, wrapper in sources:
            pairs = [(s, p, w) for s, (p, w) in zip(stacked, _linear_params(layers))]
            links.append((group_optim, pairs, wrapper._optim))
        if self.alpha_optim is not None:
            pairs = [(self.log_alpha, algo.alpha._log_alpha, None)]
            links.append((self.alpha_optim, pairs, algo.alpha._optim))
        return links

    def _load_optimizer_states(self, algos: Sequence[SAC]) -> None:
        """Stack the members' Adam moments (trained members must share the step count)."""
        per_member = [self._optim_links(a) for a in algos]
        for j, (group_optim, pairs, _) in enumerate(per_member[0]):
            for i, (stacked, _, weight) in enumerate(pairs):
                states = [links[j][2].state.get(links[j][1][i][1], {}) for links in per_member]
                if not any(states):
                    continue
                if not all(states):
                    raise ValueError("members of a group must all be fresh or all trained")
                _same([float(s["step"]) for s in states], "the Adam step count")
                new = {"step": states[0]["step"].clone()}
                for key in states[0]:
                    if key != "step":
                        new[key] = _stacked_layout([s[key] for s in states], weight)
                group_optim.state[stacked] = new

    def set_noise(self, noise: Noise, generators: Sequence[torch.Generator] | None = None) -> None:
        """Choose the noise mode; ``per_member`` needs one generator per member."""
        if noise not in ("shared", "per_member"):
            raise ValueError(f"unknown noise mode {noise!r}")
        if noise == "per_member" and (generators is None or len(generators) != self.k):
            raise ValueError("noise='per_member' needs one torch.Generator per member")
        self.noise = noise
        self.generators = list(generators) if generators is not None else None

    # -- member export ------------------------------------------------------------------
    def member_state_dict(self, k: int) -> dict[str, torch.Tensor]:
        """Member ``k``'s parameters under the keys of ``SAC.state_dict()`` (no optimisers).

        Weights go back to ``nn.Linear``'s ``[out, in]``, biases to ``[out]``; the targets'
        keys are ``critic_old.module.*`` / ``critic2_old.module.*``.
        """
        state: dict[str, torch.Tensor] = {}
        for name, slots in self.slots.items():
            for tensor, slot in zip(getattr(self, name), slots):
                state[slot.key] = _member_view(tensor.detach(), k, slot.weight)
        if self.auto_alpha:
            state[self.alpha_key] = self.log_alpha.detach()[k].clone()
        return state

    def member_policy_state_dict(self, k: int) -> dict[str, torch.Tensor]:
        """Member ``k``'s ``policy.state_dict()`` (what ``policy_*.pt`` stores under
        ``"policy"``)."""
        prefix = "policy."
        state = self.member_state_dict(k)
        return {key[len(prefix) :]: v for key, v in state.items() if key.startswith(prefix)}

    def write_member(self, k: int, algo: SAC) -> None:
        """Copy member ``k`` into ``algo`` (a harness algorithm of the same variant): its
        parameters, targets, alpha and Adam states, so ``algo.state_dict()`` is the single
        run's checkpoint of member k."""
        with torch.no_grad():
            current = dict(algo.state_dict(keep_vars=True))
            for key, value in self.member_state_dict(k).items():
                current[key].copy_(value)
        for group_optim, pairs, member_optim in self._optim_links(algo):
            for stacked, param, weight in pairs:
                state = group_optim.state.get(stacked)
                if not state:
                    member_optim.state.pop(param, None)
                    continue
                new = {"step": state["step"].clone()}
                for key, value in state.items():
                    if key != "step":
                        new[key] = _member_view(value, k, weight)
                member_optim.state[param] = new

    # -- forward passes -----------------------------------------------------------------
    @property
    def alpha(self) -> torch.Tensor:
        """alpha per member, ``[K]`` (float32, as Tianshou's ``alpha.value`` enters the loss)."""
        return self.log_alpha.detach().exp() if self.auto_alpha else self.fixed_alpha

    def actor_raw(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw head outputs ``[K, B, A]`` each for observations ``[K, B, *obs_shape]``."""
        params = list(self.actor)
        n = len(self.trunk_relus)
        trunk = params[: 2 * n]
        features = stacked_mlp(obs.flatten(2), trunk, self.trunk_relus, self.hidden_dtype, True)
        raw1 = stacked_linear(features, params[2 * n], params[2 * n + 1])
        raw2 = stacked_linear(features, params[2 * n + 2], params[2 * n + 3])
        return raw1, raw2

    def q_values(
        self, obs: torch.Tensor, act: torch.Tensor, target: bool = False, detach: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Q1, Q2 ``[K, B, 1]`` of the critics (``target``: their Polyak targets)."""
        x = torch.cat([obs.flatten(2), act.flatten(2)], dim=2)
        nets = (
            (self.critic1_target, self.critic2_target) if target else (self.critic1, self.critic2)
        )
        out = []
        for net in nets:
            params = [p.detach() for p in net] if detach else list(net)
            out.append(stacked_mlp(x, params, self.critic_relus, self.hidden_dtype))
        return out[0], out[1]

    def sample(
        self, raw1: torch.Tensor, raw2: torch.Tensor, check: bool
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """a ~ pi, log pi(a) ``[K, B, 1]`` and the per-member mask ``[K]`` of members whose
        distribution parameters were finite and whose sampler raised no
        :class:`NonFiniteGradientError` (Beta-AD's derivative check).

        A member that fails samples from raw outputs 0 instead (its values are discarded:
        such a member is frozen).
        """
        spec, shared = self.spec, self.noise == "shared"
        ok = torch.ones(self.k, dtype=torch.bool, device=raw1.device)
        base = spec.distribution(raw1, raw2) if check or shared else None
        if check:
            ok = finite_parameters(base)
            if not bool(ok.all()):
                raw1, raw2 = _neutral(raw1, ok), _neutral(raw2, ok)
                base = spec.distribution(raw1, raw2)
        if shared:
            try:
                act, log_prob = sample_actions(spec, base)
                return act, log_prob, ok
            except NonFiniteGradientError:
                pass  # find the failing members one by one (global stream)
        acts, log_probs = [], []
        for k, (r1, r2) in enumerate(zip(raw1.unbind(0), raw2.unbind(0))):
            generator = self.generators[k] if self.noise == "per_member" else None
            act, log_prob, fine = self._sample_member(k, r1, r2, generator)
            acts.append(act)
            log_probs.append(log_prob)
            if not fine:
                ok = ok.clone()
                ok[k] = False
        return torch.stack(acts), torch.stack(log_probs), ok

    def _sample_member(
        self, k: int, raw1: torch.Tensor, raw2: torch.Tensor, generator: torch.Generator | None
    ) -> tuple[torch.Tensor, torch.Tensor, bool]:
        """Member ``k``'s ``sample_actions`` (from ``generator``'s stream when given) and
        whether its sampler succeeded; a failure is kept in :attr:`failures` and samples from
        raw outputs 0 instead."""
        spec = self.spec
        with drawing_from(generator, raw1.device):
            try:
                return (*sample_actions(spec, spec.distribution(raw1, raw2)), True)
            except NonFiniteGradientError as exc:
                self.failures.setdefault(k, f"{type(exc).__name__}: {exc}")
                zero1, zero2 = torch.zeros_like(raw1), torch.zeros_like(raw2)
                return (*sample_actions(spec, spec.distribution(zero1, zero2)), False)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        """Actions ``[K, N, A]`` in the policy's output space (before Tianshou's bounding
        and scaling): the family's evaluation action, or a sample as in training."""
        raw1, raw2 = self.actor_raw(obs)
        if not deterministic:
            return self.sample(raw1, raw2, self.check_finite)[0]
        base = self.spec.distribution(raw1, raw2)
        return self.spec.family.to_action(self.spec.family.eval_action(base))

    # -- the update ---------------------------------------------------------------------
    def target_values(self, obs_next: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """min_i Q'_i(s', a') - alpha log pi(a'|s'), ``[K, B, 1]``, and the finite mask."""
        raw1, raw2 = self.actor_raw(obs_next)
        act, log_prob, ok = self.sample(raw1, raw2, self.check_finite)
        q1, q2 = self.q_values(obs_next, act, target=True)
        return torch.min(q1, q2) - self.alpha.view(-1, 1, 1) * log_prob, ok

    def one_step_returns(
        self, target: torch.Tensor, rew: torch.Tensor, terminated: torch.Tensor
    ) -> torch.Tensor:
        """Tianshou's 1-step return per member: float64 ``q * gamma + r``, as float32
        ``[K, B]``."""
        alive = ~terminated.to(device=target.device, dtype=torch.bool)
        q = target.reshape(self.k, -1)
        rew64 = rew.to(device=target.device, dtype=torch.float64)
        return ((q * alive).double() * self.gamma + rew64).to(torch.float32)

    def update(self, batch: GroupBatch) -> GroupedStats:
        """One SAC gradient step of every active member (Tianshou's ``SAC.update`` per member; with
        ``precision="bf16"`` its hidden layers in bfloat16)."""
        self.hidden_dtype = PRECISION_DTYPES[self.precision]
        try:
            return self._update(batch)
        finally:
            self.hidden_dtype = None

    def _update(self, batch: GroupBatch) -> GroupedStats:
        bad = ~self.active.cpu()
        with torch.no_grad():
            target, ok = self.target_values(batch.obs_next)
            returns = self.one_step_returns(target, batch.rew, batch.terminated)
        bad |= ~ok.cpu()
        c1, c2, bad = self._critic_step(batch.obs, batch.act, returns, bad)
        actor_loss, log_prob, bad = self._actor_step(batch.obs, bad)
        alpha_loss, bad = self._alpha_step(log_prob, bad)
        self._guarded(self._polyak, [*self.critic1_target, *self.critic2_target], None, bad)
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
        )

    def _critic_step(
        self, obs: torch.Tensor, act: torch.Tensor, returns: torch.Tensor, bad: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        q1, q2 = self.q_values(obs, act)
        td1, td2 = q1.reshape(self.k, -1) - returns, q2.reshape(self.k, -1) - returns
        c1, c2 = td1.pow(2).mean(1), td2.pow(2).mean(1)
        self.critic_optim.zero_grad()
        (c1.sum() + c2.sum()).backward()
        bad = self._check(bad, [c1, c2], self.critic_params)
        self._guarded(self.critic_optim.step, self.critic_params, self.critic_optim, bad)
        return c1, c2, bad

    def _actor_step(
        self, obs: torch.Tensor, bad: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        raw1, raw2 = self.actor_raw(obs)
        act, log_prob, ok = self.sample(raw1, raw2, self.check_finite)
        bad = bad | ~ok.cpu()
        q1a, q2a = self.q_values(obs, act, detach=True)
        alpha = self.alpha.view(-1, 1)
        q_min = torch.min(q1a.reshape(self.k, -1), q2a.reshape(self.k, -1))
        actor_loss = (alpha * log_prob.reshape(self.k, -1) - q_min).mean(1)
        self.actor_optim.zero_grad()
        actor_loss.sum().backward()
        params = list(self.actor)
        bad = self._check(bad, [actor_loss], params)
        self._guarded(self.actor_optim.step, params, self.actor_optim, bad)
        return actor_loss, log_prob, bad

    def _alpha_step(
        self, log_prob: torch.Tensor, bad: torch.Tensor
    ) -> tuple[torch.Tensor | None, torch.Tensor]:
        """Tianshou's ``AutoAlpha.update`` per member: -(log_alpha (H_target - H)).mean()."""
        if not self.auto_alpha:
            return None, bad
        assert self.alpha_optim is not None
        entropy = -log_prob.detach()
        deficit = self.target_entropy - entropy
        alpha_loss = -(self.log_alpha.view(-1, 1, 1) * deficit).mean((1, 2))
        self.alpha_optim.zero_grad()
        alpha_loss.sum().backward()
        bad = self._check(bad, [alpha_loss], [self.log_alpha])
        self._guarded(self.alpha_optim.step, [self.log_alpha], self.alpha_optim, bad)
        return alpha_loss, bad

    def _check(
        self, bad: torch.Tensor, losses: Sequence[torch.Tensor], params: Sequence[torch.Tensor]
    ) -> torch.Tensor:
        """``bad`` or'ed with non-finite losses or gradient sums (one transfer)."""
        grads = [p.grad for p in params if p.grad is not None]
        flags = [torch.isfinite(loss) for loss in losses]
        if self.check_finite and grads:
            flags.append(torch.isfinite(per_member_sum(grads)))
        ok = torch.stack(flags).all(0).cpu()
        return bad | ~ok

    @torch.no_grad()
    def _polyak(self) -> None:
        """tgt <- tau * src + (1 - tau) * tgt, Tianshou's rounding (three foreach calls)."""
        targets = [*self.critic1_target, *self.critic2_target]
        scaled = torch._foreach_mul(self.critic_params, self.tau)
        torch._foreach_mul_(targets, 1 - self.tau)
        torch._foreach_add_(targets, scaled)

    @torch.no_grad()
    def _guarded(
        self,
        step: Any,
        params: Sequence[torch.Tensor],
        optim: torch.optim.Optimizer | None,
        bad: torch.Tensor,
    ) -> None:
        """Run ``step``; then put the slices of the ``bad`` members (parameters and, for an
        optimiser, its per-element state; new state zero) back as they were."""
        idx = torch.nonzero(bad).flatten().tolist()
        if not idx:
            step()
            return
        saved = [(p, p[idx].clone(), self._state_slices(optim, p, idx)) for p in params]
        step()
        for p, old, states in saved:
            p[idx] = old
            if optim is None:
                continue
            for key, value in optim.state[p].items():
                if key != "step" and value.dim() > 0:
                    value[idx] = states[key] if key in states else 0.0

    @staticmethod
    def _state_slices(
        optim: torch.optim.Optimizer | None, p: torch.Tensor, idx: list[int]
    ) -> dict[str, torch.Tensor]:
        if optim is None:
            return {}
        state = optim.state.get(p, {})
        return {k: v[idx].clone() for k, v in state.items() if k != "step" and v.dim() > 0}

    def freeze(self, members: Sequence[int]) -> None:
        """Stop training ``members`` (their state stays as it is)."""
        self.active[list(members)] = False


# ------------------------------------------------------------------------------ data


def _obs_next(buffer: ReplayBuffer, indices: np.ndarray) -> Any:
    """s' of the transitions ``indices`` (stored, or the next transition's obs)."""
    if buffer._save_obs_next:
        return buffer.get(indices, "obs_next", Batch())
    return buffer.get(buffer.next(indices), "obs", Batch())


def gather_batch(
    buffers: Sequence[ReplayBuffer], indices: Sequence[np.ndarray], device: torch.device
) -> GroupBatch:
    """Member k's mini-batch ``indices[k]`` of ``buffers[k]`` as a :class:`GroupBatch`
    (the arrays Tianshou's ``SAC.update`` reads, with its dtypes)."""

    def stack(key: str, dtype: torch.dtype) -> torch.Tensor:
        arrays = [buf.get(idx, key) for buf, idx in zip(buffers, indices)]
        return torch.as_tensor(np.stack(arrays), device=device, dtype=dtype)

    obs_next = np.stack([_obs_next(buf, idx) for buf, idx in zip(buffers, indices)])
    rew = np.stack([buf.rew[idx] for buf, idx in zip(buffers, indices)])
    term = np.stack([buf.terminated[idx] for buf, idx in zip(buffers, indices)])
    return GroupBatch(
        obs=stack("obs", torch.float32),
        act=stack("act", torch.float32),
        rew=torch.as_tensor(rew, device=device, dtype=torch.float64),
        terminated=torch.as_tensor(term, device=device, dtype=torch.bool),
        obs_next=torch.as_tensor(obs_next, device=device, dtype=torch.float32),
    )
