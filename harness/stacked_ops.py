"""Stacked linear layers: K members' ``nn.Linear`` layers applied as one batched product.

A stacked layer holds a weight ``[K, in, out]`` (the transpose of ``nn.Linear``'s ``[out, in]``)
and a bias ``[K, 1, out]`` and maps inputs ``[K, B, in]`` to ``[K, B, out]``, member by member:
every op here is per member, so member k's values never depend on another member's.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

NARROW, WIDE = 16, 64
"""The rule of :func:`stacked_linear`: in a group of K > 1, a layer with one width up to
``NARROW`` and the other at least ``WIDE`` (actor heads, critic outputs, first layers of the
paper's 256-wide networks) goes through :class:`StackedLinear`, whose products run in the
layouts MKL's batched GEMM does fast for such shapes. A group of one, and layers that are small
in both widths, use ``torch.baddbmm`` and its autograd backward. ``docs/throughput.md`` has the
measurements behind the thresholds."""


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


def per_member_sum(tensors: Sequence[torch.Tensor]) -> torch.Tensor:
    """Sum of every tensor's sum per member (the harness's gradient check, per member)."""
    return torch.stack([t.reshape(t.shape[0], -1).sum(1) for t in tensors]).sum(0)
