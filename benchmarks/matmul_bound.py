"""The matrix-product bound of ``throughput.py``: the multiply-adds of one run-step
(:func:`run_step_macs`), the layers of one member's update (:func:`update_products`), and the
rates that turn them into steps/s: a 256^3 GEMM's (:func:`gemm_rate`) and the update's own
stacked products' (:func:`shape_rate`)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import torch


def run_step_macs(
    obs_dim: int, act_dim: int, hidden: list[int], batch: int, updates: int = 1
) -> int:
    """Multiply-adds of the matrix products of one run-step: ``updates`` SAC updates on a
    mini-batch of ``batch`` plus the actor's forward pass on one observation (collection).

    With o = ``obs_dim``, a = ``act_dim`` and widths h_1 .. h_n, the forward MACs per sample:

        A = o h_1 + sum_i h_i h_(i+1) + 2 a h_n     (actor: trunk and its two heads)
        C = (o + a) h_1 + sum_i h_i h_(i+1) + h_n    (one critic on [s, a])

    and a linear layer's backward costs its forward once for the weight gradient and once for
    the input gradient (none into data: observations, or [s, a] in the critic step). Per sample:

        target  A + 2C                      actor at s', both target critics; no backward
        critics 2C + 2C + (2C - 2(o+a)h_1)  forward, weight grads, input grads
        actor   A + 2C + 2C + (2A - o h_1)  actor and both critics forward; the critics' input
                                            grads only (weights detached); the actor's grads
        sum     4A + 12C - 2(o+a)h_1 - o h_1

    so MACs = ``updates`` x ``batch`` x (4A + 12C - 2(o+a)h_1 - o h_1) + A. Hopper-v4
    (o = 11, a = 3), 256x256, batch 256: A = 69,888, C = 69,376, 282,202,368 (282.2 M).
    Tianshou's own ``SAC.update`` also computes the critics' weight gradients in the actor
    step (+2C per sample, 35.5 M on Hopper) and discards them; the bound counts the useful work.
    """
    h = list(hidden)
    inner = sum(x * y for x, y in zip(h, h[1:]))
    actor = obs_dim * h[0] + inner + 2 * act_dim * h[-1]
    critic = (obs_dim + act_dim) * h[0] + inner + h[-1]
    per_sample = 4 * actor + 12 * critic - 2 * (obs_dim + act_dim) * h[0] - obs_dim * h[0]
    return updates * batch * per_sample + actor


def gemm_rate(
    dtype: str,
    threads: int,
    n: int = 256,
    reps: int = 40,
    rounds: int = 5,
    device: str = "cpu",
) -> float:
    """Multiply-adds per second of an ``n``^3 ``torch.mm`` (the best of ``rounds``)."""
    torch.set_num_threads(threads)
    dt = {"fp32": torch.float32, "bf16": torch.bfloat16}[dtype]
    gen = torch.Generator().manual_seed(0)
    a = torch.randn(n, n, generator=gen).to(device=device, dtype=dt)
    b = torch.randn(n, n, generator=gen).to(device=device, dtype=dt)
    with torch.inference_mode():
        return n**3 / _best(lambda: torch.mm(a, b), reps, rounds)


def update_products(
    obs_dim: int, act_dim: int, hidden: list[int]
) -> list[tuple[int, int, int, int, int]]:
    """The linear layers of one member's update as ``(in, out, forwards, weight grads, input
    grads)`` per layer, the counts of :func:`run_step_macs` (both critics listed)."""
    h = list(hidden)
    trunk = list(zip([obs_dim, *h[:-1]], h))
    layers = [(i, o, 2, 1, 0 if n == 0 else 1) for n, (i, o) in enumerate(trunk)]
    layers += [(h[-1], act_dim, 2, 1, 1)] * 2  # the two heads
    critic = list(zip([obs_dim + act_dim, *h], [*h, 1]))
    for _ in range(2):
        layers += [(i, o, 3, 1, 1 if n == 0 else 2) for n, (i, o) in enumerate(critic)]
    return layers


def _sync() -> None:
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        torch.cuda.synchronize()


def _best(fn: Callable[[], Any], reps: int, rounds: int) -> float:
    """Seconds per call of ``fn``: the best of ``rounds`` means over ``reps`` calls (CUDA
    work is waited for)."""
    for _ in range(3):
        fn()
    best = math.inf
    for _ in range(rounds):
        _sync()
        t = time.perf_counter()
        for _ in range(reps):
            fn()
        _sync()
        best = min(best, (time.perf_counter() - t) / reps)
    return best


def _layer_times(
    x: torch.Tensor, w: torch.Tensor, b: torch.Tensor, g: torch.Tensor, reps: int, rounds: int
) -> tuple[float, float, float]:
    """Seconds of one stacked layer's forward, weight (and bias) gradient and input gradient
    through :func:`harness.stacked_ops.stacked_linear`."""
    from harness.stacked_ops import stacked_linear

    with torch.no_grad():
        t_fwd = _best(lambda: stacked_linear(x, w, b), reps, rounds)
    ws, bs = w.clone().requires_grad_(), b.clone().requires_grad_()
    out_w = stacked_linear(x, ws, bs)
    t_w = _best(lambda: torch.autograd.grad(out_w, (ws, bs), g, retain_graph=True), reps, rounds)
    xs = x.clone().requires_grad_()
    out_x = stacked_linear(xs, w, b)
    t_x = _best(lambda: torch.autograd.grad(out_x, (xs,), g, retain_graph=True), reps, rounds)
    return t_fwd, t_w, t_x


def shape_rate(
    obs_dim: int,
    act_dim: int,
    hidden: list[int],
    batch: int,
    members: int,
    threads: int,
    reps: int = 10,
    rounds: int = 5,
    device: str = "cpu",
) -> float:
    """Multiply-adds per second of the update's own products at ``members`` = K: each layer of
    :func:`update_products` on ``[K, batch, in] x [K, in, out]`` through
    :func:`harness.stacked_ops.stacked_linear` (the engine's kernels), its forward, its weight
    gradient and its input gradient timed apart (best of ``rounds``), summed with the
    update's counts."""
    torch.set_num_threads(threads)
    gen = torch.Generator().manual_seed(0)
    total_time = total_macs = 0.0
    for fan_in, fan_out, n_fwd, n_w, n_x in update_products(obs_dim, act_dim, hidden):
        shapes = [(batch, fan_in), (fan_in, fan_out), (1, fan_out), (batch, fan_out)]
        x, w, b, g = (torch.randn(members, *sh, generator=gen).to(device) for sh in shapes)
        t_fwd, t_w, t_x = _layer_times(x, w, b, g, reps, rounds)
        total_time += n_fwd * t_fwd + n_w * t_w + n_x * t_x
        total_macs += (n_fwd + n_w + n_x) * members * batch * fan_in * fan_out
    return total_macs / total_time
