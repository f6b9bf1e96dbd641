"""Batched reparameterised samples whose member k is drawn from its own random stream.

A group of K runs with per-member noise samples its policy for raw head outputs ``[K, B, A]``:
member k must draw exactly what it would draw alone with generator k's state swapped into
torch's global generator (``harness.streams.drawing_from``). :func:`rsample_streams` samples
all K members from *one* batched distribution (``family.make`` of the ``[K, B, A]`` outputs):
only the random draws are made per member, from ``generators[k]`` through torch's
``generator=`` arguments (no swap of the global state); the rest -- the reparameterisation,
Beta-AD's TensorFlow run, the autograd graph -- is batched. Per family (exact type of the
distribution):

* ``normal`` (torch's ``Normal``): eps_k = ``empty(B, A).normal_(generator=g_k)`` (torch's
  ``_standard_normal``), then ``loc + eps * scale`` on the batch, as ``Normal.rsample``;
* ``tanh_normal`` (:class:`~distributions.normal.TanhNormal`): the same, then ``tanh``
  (remembered for ``log_prob``, as ``TanhNormal.rsample``);
* ``beta_omt`` (:class:`~distributions.beta.BetaOMT`): x_k = ``torch._sample_dirichlet(conc_k,
  generator=g_k)`` (what torch's ``Dirichlet.rsample`` draws), torch's OMT backward
  (``_Dirichlet_backward``) on the batch, then ``select`` and the clamp of ``BetaOMT.rsample``;
* ``beta_ad`` (:class:`~distributions.beta.BetaAD`), TFP backend: member k's seed pair drawn
  from g_k as ``draw_seed`` draws it (:func:`distributions.tfp_bridge.member_seeds`), *one*
  TensorFlow session run for all members (:func:`distributions.tfp_bridge.sample_beta_members`),
  then BetaAD's derivative check, gradient wrapper and clamp on the batch;
* ``beta_ad``, torch backend: one :func:`distributions.gamma_ad.sample_beta_with_grads` call
  per member (``generator=g_k``), stacked, then the same as for TFP.

Exactness (``tests/test_streams.py``). For every family and ablation, the sample, its
``log_prob`` and the gradients w.r.t. the raw outputs equal those of the per-member loop bit
for bit, and each generator ends in the state the loop leaves it in. The batched graph is the
loop's per-member graph with a leading axis (same ops in the same order, so autograd adds the
same terms in the same order); what this rests on is that torch's CPU kernels compute an
element the same way wherever it lies in a tensor. That holds for the ops of these families
(arithmetic, exp, log, tanh, lgamma, digamma, xlogy, clamp) except ``softplus`` (and
``sigmoid``, unused here), whose vectorised body and scalar tail differ in the last bit: with
the ``softplus`` Beta ablation the batched ``family.make`` is bitwise the members' only when
B * A is a multiple of 32 (two AVX-512 vectors of float32; 16 suffices with AVX2), e.g. any
B that is a multiple of 32. A Beta-AD derivative error (``NonFiniteGradientError``, including
``InvalidConcentrationError``) is raised for the whole batch; the generators have advanced by
then (all members' TFP seeds are drawn before the run), so a caller that falls back to the
loop restores their states first.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Any

import torch
from torch.autograd.function import once_differentiable
from torch.distributions import Distribution
from torch.distributions.dirichlet import _Dirichlet_backward

from distributions.beta import BetaAD, BetaOMT, clamp_sample
from distributions.normal import Normal, TanhNormal

__all__ = [
    "POSITION_ROUNDED_HEADS",
    "dirichlet_rsample_streams",
    "register_stream_sampler",
    "rsample_streams",
    "standard_normal_streams",
    "supports_streams",
]

StreamSampler = Callable[[Any, Sequence[torch.Generator]], torch.Tensor]
"""``(dist, generators) -> sample`` of one distribution type (see :func:`rsample_streams`)."""

_SAMPLERS: dict[type, StreamSampler] = {}


def register_stream_sampler(cls: type) -> Callable[[StreamSampler], StreamSampler]:
    """Decorator: the :func:`rsample_streams` of distributions of exactly type ``cls``."""

    def register(fn: StreamSampler) -> StreamSampler:
        _SAMPLERS[cls] = fn
        return fn

    return register


POSITION_ROUNDED_HEADS = frozenset({"softplus"})
"""Ablations whose head rounds an element by where it lies in the tensor (torch's vectorised
``softplus``, see the module docstring): their batched ``family.make`` is not the members' at
every batch size, so a group samples them member by member."""


def supports_streams(dist: Distribution, ablation: Iterable[str] = ()) -> bool:
    """Whether :func:`rsample_streams` samples ``dist``, made by a head with ``ablation``,
    bitwise as the member loop: its exact type is registered and no head of
    :data:`POSITION_ROUNDED_HEADS` made it."""
    return type(dist) in _SAMPLERS and not POSITION_ROUNDED_HEADS.intersection(ablation)


def rsample_streams(dist: Distribution, generators: Sequence[torch.Generator]) -> torch.Tensor:
    """A reparameterised sample of ``dist`` whose index i of the leading batch axis is drawn
    from ``generators[i]``.

    ``z[i]`` equals, bit for bit, what ``dist``'s family makes of member i's parameters alone
    and ``rsample()``-s with ``generators[i]``'s state in torch's global generator of the
    device (and the generators end where those draws leave them); its gradients w.r.t. the
    parameters are those of that member's own ``rsample``. See the module docstring.

    :param dist: a ``Normal``, :class:`TanhNormal`, :class:`BetaOMT` or :class:`BetaAD` (exact
        type) with batch shape ``[K, ...]``.
    :param generators: K generators of ``dist``'s device, one per index of the leading axis.
    :returns: the sample, shape ``dist.batch_shape + dist.event_shape``.
    :raises TypeError: ``dist``'s type has no batched sampler (use a per-member loop).
    :raises ValueError: the batch shape has no leading axis of ``len(generators)``.
    :raises NonFiniteGradientError: Beta-AD's derivative check, for the whole batch.
    """
    sampler = _SAMPLERS.get(type(dist))
    if sampler is None:
        raise TypeError(f"no per-stream sampler for {type(dist).__name__}")
    shape = dist.batch_shape
    if len(shape) == 0 or shape[0] != len(generators):
        raise ValueError(
            f"batch shape {tuple(shape)} needs a leading axis of {len(generators)} (one per "
            "generator)"
        )
    return sampler(dist, tuple(generators))


def _member_shape(dist: Distribution) -> torch.Size:
    """The sample shape of one member: ``batch_shape[1:] + event_shape``."""
    return dist._extended_shape()[1:]


# ----------------------------------------------------------------------------- Gaussians


def standard_normal_streams(
    shape: Sequence[int],
    generators: Sequence[torch.Generator],
    dtype: torch.dtype,
    device: torch.device,
) -> torch.Tensor:
    """``[K, *shape]`` standard normals, row k what torch's ``_standard_normal(shape)`` draws
    with ``generators[k]``'s state in the global generator (one ``normal_`` of ``shape`` per
    member: torch's normal sampler uses the stream differently for other sizes)."""
    rows = [torch.empty(shape, dtype=dtype, device=device).normal_(generator=g) for g in generators]
    return torch.stack(rows)


@register_stream_sampler(Normal)
def _normal(dist: Normal, generators: Sequence[torch.Generator]) -> torch.Tensor:
    """``Normal.rsample``: loc + eps * scale, eps drawn per member."""
    eps = standard_normal_streams(_member_shape(dist), generators, dist.loc.dtype, dist.loc.device)
    return dist.loc + eps * dist.scale


@register_stream_sampler(TanhNormal)
def _tanh_normal(dist: TanhNormal, generators: Sequence[torch.Generator]) -> torch.Tensor:
    """``TanhNormal.rsample``: tanh of the base Normal's sample (remembered for log_prob)."""
    return dist.squash(_normal(dist.base, generators))


# ----------------------------------------------------------------------------- Betas


class _DirichletStreams(torch.autograd.Function):
    """torch's ``_Dirichlet`` (``Dirichlet.rsample``) with row k drawn from generator k.

    Forward: ``torch._sample_dirichlet`` per row with ``generator=`` (the draw of the global
    generator in that state), stacked. Backward: torch's OMT implicit gradient
    ``_Dirichlet_backward`` on the whole batch (element-wise in the batch).
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: Any, concentration: torch.Tensor, generators: Sequence[torch.Generator]
    ) -> torch.Tensor:
        rows = [
            torch._sample_dirichlet(c, generator=g)
            for c, g in zip(concentration, generators, strict=True)
        ]
        x = torch.stack(rows)
        ctx.save_for_backward(x, concentration)
        return x

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad_output: torch.Tensor) -> tuple[torch.Tensor, None]:  # type: ignore[override]
        x, concentration = ctx.saved_tensors
        return _Dirichlet_backward(x, concentration, grad_output), None


def dirichlet_rsample_streams(
    concentration: torch.Tensor, generators: Sequence[torch.Generator]
) -> torch.Tensor:
    """torch's ``Dirichlet(concentration).rsample()`` (``[K, ..., C]``) with row k drawn from
    ``generators[k]``, OMT gradient."""
    return _DirichletStreams.apply(concentration, tuple(generators))  # type: ignore[no-any-return]


@register_stream_sampler(BetaOMT)
def _beta_omt(dist: BetaOMT, generators: Sequence[torch.Generator]) -> torch.Tensor:
    """``BetaOMT.rsample``: clamp(Dirichlet([alpha, beta]).rsample()[..., 0]), as torch's
    ``Beta.rsample`` (on the Beta's own stacked concentration tensor, so that autograd adds
    its gradient terms as for the members' samples)."""
    dirichlet = dist._dirichlet
    concentration = dirichlet.concentration.expand(dirichlet._extended_shape())
    return clamp_sample(dirichlet_rsample_streams(concentration, generators).select(-1, 0))


def _tfp_members(generators: Sequence[torch.Generator]) -> Any:
    """Beta-AD sampler (``(a, b, need_grad) -> (z, da, db)``) of the TFP backend: member k's
    seed from ``generators[k]`` (as ``draw_seed`` draws it), one session run for all."""
    from distributions import tfp_bridge

    def sample(a: torch.Tensor, b: torch.Tensor, need_grad: bool) -> Any:
        seeds = tfp_bridge.member_seeds(generators)
        return tfp_bridge.sample_beta_members(a, b, need_grad, seeds)

    return sample


def _torch_members(generators: Sequence[torch.Generator]) -> Any:
    """Beta-AD sampler of the torch backend: one call per member with ``generator=``."""
    from distributions import gamma_ad

    def sample(a: torch.Tensor, b: torch.Tensor, need_grad: bool) -> Any:
        draws = [
            gamma_ad.sample_beta_with_grads(a_k, b_k, need_grad, generator=g)
            for a_k, b_k, g in zip(a, b, generators, strict=True)
        ]
        z = torch.stack([d[0] for d in draws])
        if not need_grad:
            return z, None, None
        return z, torch.stack([d[1] for d in draws]), torch.stack([d[2] for d in draws])

    return sample


@register_stream_sampler(BetaAD)
def _beta_ad(dist: BetaAD, generators: Sequence[torch.Generator]) -> torch.Tensor:
    """``BetaAD.rsample`` with a sampler that draws member k from ``generators[k]``."""
    members = _tfp_members if dist.backend == "tfp" else _torch_members
    return dist.rsample_with(members(generators), dist._extended_shape())
