#!/usr/bin/env python
"""Training throughput: stock Tianshou SAC, the reference path and the engine (K >= 1 runs).

    python benchmarks/throughput.py                 # stock, beta_omt:reference, beta_omt, group5
    python benchmarks/throughput.py --variants stock beta_omt beta_omt:group5 --steps 300 \
        --repeats 2
    python benchmarks/throughput.py --variants beta_omt beta_omt:foreach beta_omt:group5-shared
    python benchmarks/throughput.py --variants beta_omt beta_omt:group5-bf16   # bf16 if it pays
    python benchmarks/throughput.py --quick --out /tmp/x   # smoke test, tiny nets, ~30 s

Variants (``--variants``):

* ``sb3``: Stable-Baselines3's ``SAC`` (``pip install -e ".[bench]"``; skipped without it) on
  a gymnasium env, with the same networks, batch, learning rates, tau, gamma, fixed alpha and
  one gradient step per env step; timed over ``learn(--steps, reset_num_timesteps=False)``
  after a ``learn`` of the warm-up and burn-in;
* ``plain``: ``benchmarks/plain_sac.py``, a plain eager single-file SAC (EnvPool, a NumPy ring
  buffer, ``torch.optim.Adam``), timed over its ``step()`` calls;
* ``stock``: Tianshou's own SAC as it ships: ``SACPolicy`` with a tanh-Gaussian
  ``ContinuousActorProbabilistic`` (state-dependent sigma, as Tianshou's MuJoCo example),
  twin ``ContinuousCritic`` s, Adam, the paper's learning rates, tau, gamma and alpha,
  Tianshou's ``Collector``, ``ReplayBuffer``, ``OffPolicyTrainer`` and ``TensorboardLogger``;
* ``DIST[@AD_BACKEND][+ABLATION...]:reference``: :class:`harness.reference.ReferenceRun`
  (``mujoco_sac.py --reference-update``);
* ``DIST[@AD_BACKEND][+ABLATION...]``: :class:`harness.engine.Engine` with one seed
  (``mujoco_sac.py --seed S``); ``DIST:foreach`` adds ``--no-fused-adam`` (Adam's foreach
  form instead of the default fused kernel);
* ``DIST:groupK[-bf16][-shared][-foreach]``: the engine with seeds S .. S+K-1
  (``mujoco_sac.py --seeds``), ``--precision bf16``, ``--group-noise shared``,
  ``--no-fused-adam``. A bf16 variant runs only where :func:`harness.machine.resolve_precision`
  allows bf16; elsewhere it is reported as skipped with the probe's one-line reason.

What is timed. Every measurement builds a fresh run in a temporary log directory: the
uniform-random warm-up of ``--warmup`` env steps per run and the run's initial evaluation
(one episode), then ``--burn-in`` untimed training steps, then ``--steps`` timed training
steps. A training step is one env step of every run plus one gradient update of every run
(batch ``--batch-size``, networks ``--hidden-sizes``, one torch thread by default). The
engine is timed over ``Engine.step()`` calls. The reference run and stock are timed over one
Tianshou ``execute_epoch`` of ``--steps`` env steps: the reference's ``train_epoch()`` (with
``cfg.epoch_steps = --steps``) minus the seconds of its evaluation (``trainer.eval_time``);
stock's trainer has no test collector. Evaluation is never counted. Every variant logs to
TensorBoard as the CLI does (1000-step intervals); checkpoints are off.

Repetitions are interleaved: each one measures every variant once, in an order rotated by one
per repetition, so a change of machine load hits all variants alike; every row records
``os.getloadavg()`` before and after, and the CPU share (process CPU seconds over wall
seconds; below 1 means another process took the core). The summary gives per variant the
medians of steps/s per run and in all (K times per run), the ratios to ``stock`` and to the
K = 1 engine run of the same DIST (median over repetitions of the ratio within a repetition),
and the fraction of the matrix-product bound (:func:`run_step_macs` at the 256^3 GEMM rate
measured in the same invocation).

Output: ``--out PREFIX`` writes ``PREFIX.csv`` (one row per measurement, with the machine
columns), ``PREFIX.md`` (the summary) and ``PREFIX.json`` (machine facts, settings, GEMM rates,
bound, skipped variants); default ``benchmarks/results/throughput_<time>`` (git-ignored).
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import math
import os
import re
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import torch  # noqa: E402

import harness  # noqa: E402,F401  (before Tianshou: keeps TensorFlow out of TensorBoard)
from harness.config import Config, UsageError, validate  # noqa: E402

GROUP = re.compile(r"group(\d+)((?:-(?:bf16|shared|foreach))*)$")
PEERS = ("sb3", "plain")
"""The single-run peers a user would pick instead of the harness."""


@dataclass(frozen=True)
class Variant:
    """One thing to measure (see the module docstring)."""

    label: str
    kind: str  # "stock", "sb3", "plain", "reference" or "engine"
    base: str = ""  # DIST[@AD_BACKEND][+ABLATION...]: its K = 1 engine run is labelled so
    dist: str = ""
    ablation: tuple[str, ...] = ()
    ad_backend: str = "tfp"
    members: int = 1
    precision: str = "fp32"
    noise: str = "per_member"
    foreach: bool = False  # Adam's foreach form (--no-fused-adam), not the fused default


def parse_variant(spec: str) -> Variant:
    """``stock``, ``BASE:reference``, ``BASE``, ``BASE:foreach`` or
    ``BASE:groupK[-bf16][-shared][-foreach]`` with ``BASE = DIST[@AD_BACKEND][+ABLATION...]``."""
    if spec in PEERS or spec == "stock":
        return Variant(spec, spec)
    base, _, mode = spec.partition(":")
    name, *ablation = base.split("+")
    dist, _, backend = name.partition("@")
    common: dict[str, Any] = {
        "base": base,
        "dist": dist,
        "ablation": tuple(sorted(ablation)),
        "ad_backend": backend or "tfp",
    }
    if mode == "reference":
        return Variant(spec, "reference", **common)
    if mode in ("", "foreach"):
        return Variant(spec, "engine", foreach=mode == "foreach", **common)
    group = GROUP.match(mode)
    if not group or int(group.group(1)) < 1:
        raise SystemExit(
            f"throughput.py: bad variant {spec!r} (modes: reference, foreach, "
            "groupK[-bf16][-shared][-foreach] with K >= 1)"
        )
    flags = group.group(2).split("-")
    return Variant(
        spec,
        "engine",
        members=int(group.group(1)),
        precision="bf16" if "bf16" in flags else "fp32",
        noise="shared" if "shared" in flags else "per_member",
        foreach="foreach" in flags,
        **common,
    )


@dataclass
class Settings:
    """Everything a measurement needs besides its variant."""

    task: str = "Hopper-v4"
    steps: int = 1000
    warmup: int = 2000
    burn_in: int = 100
    repeats: int = 3
    threads: int = 1
    seed: int = 0
    batch_size: int = 256
    buffer_size: int = 1_000_000
    hidden_sizes: list[int] = field(default_factory=lambda: [256, 256])
    device: str = "cpu"


def config_for(v: Variant, s: Settings, logdir: str) -> Config:
    """The harness ``Config`` of a reference or engine variant: paper defaults, the
    benchmark's sizes, one evaluation episode, no checkpoints."""
    return Config(
        task=s.task,
        dist=v.dist,
        seed=s.seed,
        ablation=list(v.ablation),
        ad_backend=v.ad_backend,
        hidden_sizes=list(s.hidden_sizes),
        batch_size=s.batch_size,
        buffer_size=s.buffer_size,
        start_steps=s.warmup,
        total_steps=s.warmup + s.burn_in + s.steps,
        epoch_steps=s.steps,
        test_episodes=1,
        device=s.device,
        threads=s.threads,
        logdir=logdir,
        checkpoint=False,
        reference_update=v.kind == "reference",
        fused_adam=v.kind != "reference" and not v.foreach,
        precision=v.precision,
        group_noise=v.noise,
    )


# ----------------------------------------------------------------------------- measuring


def timed(phase: Callable[[], Any]) -> dict[str, Any]:
    """Run ``phase()``: wall and CPU seconds, load average before and after."""
    load_before = os.getloadavg()
    cpu0, t0 = time.process_time(), time.perf_counter()
    phase()
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    return {"wall": wall, "cpu": cpu, "before": load_before, "after": os.getloadavg()}


def build_stock(s: Settings, envs: Any) -> Any:
    """Tianshou's SAC with ``SACPolicy`` and ``ContinuousActorProbabilistic`` (as shipped)."""
    from tianshou.algorithm import SAC
    from tianshou.algorithm.modelfree.sac import SACPolicy
    from tianshou.algorithm.optim import AdamOptimizerFactory
    from tianshou.utils.net.common import Net
    from tianshou.utils.net.continuous import ContinuousActorProbabilistic, ContinuousCritic

    obs_dim = int(math.prod(envs.observation_space.shape))
    act_dim = int(math.prod(envs.action_space.shape))
    d = Config()
    actor = ContinuousActorProbabilistic(
        preprocess_net=Net(state_shape=obs_dim, hidden_sizes=s.hidden_sizes),
        action_shape=act_dim,
        unbounded=True,
        conditioned_sigma=True,
    )
    policy = SACPolicy(
        actor=actor, action_space=envs.action_space, observation_space=envs.observation_space
    )

    def critic() -> ContinuousCritic:
        net = Net(
            state_shape=obs_dim, action_shape=act_dim, hidden_sizes=s.hidden_sizes, concat=True
        )
        return ContinuousCritic(preprocess_net=net)

    device = torch.device(s.device)
    actor.to(device)
    return SAC(
        policy=policy,
        policy_optim=AdamOptimizerFactory(lr=d.actor_lr),
        critic=critic().to(device),
        critic_optim=AdamOptimizerFactory(lr=d.critic_lr),
        critic2=critic().to(device),
        critic2_optim=AdamOptimizerFactory(lr=d.critic_lr),
        tau=d.tau,
        gamma=d.gamma,
        alpha=d.alpha,
        n_step_return_horizon=1,
    )


def measure_stock(s: Settings, logdir: str) -> dict[str, Any]:
    """Stock Tianshou SAC: warm-up, ``execute_epoch`` of the burn-in, then the timed epoch."""
    from tianshou.data import Collector, ReplayBuffer
    from tianshou.trainer import OffPolicyTrainer, OffPolicyTrainerParams
    from tianshou.utils import TensorboardLogger
    from torch.utils.tensorboard import SummaryWriter

    from harness.envs import make_envs
    from harness.seeding import seed_everything

    torch.set_num_threads(s.threads)
    seed_everything(s.seed)
    envs = make_envs(s.task, s.seed, 1, True)
    algo = build_stock(s, envs)
    collector = Collector(algo, envs.train, ReplayBuffer(s.buffer_size))
    collector.reset()
    if s.warmup > 0:
        collector.collect(n_step=s.warmup, random=True)
    logger = TensorboardLogger(SummaryWriter(logdir))
    params = OffPolicyTrainerParams(
        training_collector=collector,
        test_collector=None,
        max_epochs=2,
        epoch_num_steps=s.steps,
        collection_step_num_env_steps=1,
        batch_size=s.batch_size,
        update_step_num_gradient_steps_per_sample=1.0,
        logger=logger,
        show_progress=False,
        verbose=False,
    )
    trainer = OffPolicyTrainer(algo, params)
    trainer.reset(reset_collectors=False)
    try:
        if s.burn_in > 0:
            trainer.params.epoch_num_steps = s.burn_in
            trainer.execute_epoch()
        trainer.params.epoch_num_steps = s.steps
        return timed(trainer.execute_epoch)
    finally:
        logger.finalize()


def measure_reference(v: Variant, s: Settings, logdir: str) -> dict[str, Any]:
    """``ReferenceRun``: ``start()``, an epoch of the burn-in, then the timed epoch of
    ``--steps`` env steps without its evaluation."""
    from harness.reference import ReferenceRun

    cfg = config_for(v, s, logdir)
    os.makedirs(cfg.run_dir)  # what mujoco_sac.py's directory rules leave behind
    run = ReferenceRun(cfg)
    run.run.log.open(None)  # as ``train()`` opens it
    try:
        run.start()
        trainer = run.trainer
        assert trainer is not None
        if s.burn_in > 0:
            cfg.epoch_steps = s.burn_in
            run.train_epoch()
        cfg.epoch_steps = s.steps
        eval_before = trainer.eval_time
        timing = timed(run.train_epoch)
    finally:
        run.run.log.close()
    timing["eval"] = trainer.eval_time - eval_before
    timing["wall"] -= timing["eval"]
    return timing


def measure_engine(v: Variant, s: Settings, logdir: str) -> dict[str, Any]:
    """``Engine``: its members' TensorBoard loggers (as ``train()`` opens them), ``start()``,
    the burn-in, then ``--steps`` timed ``step()`` calls."""
    from harness.engine import Engine

    cfg = config_for(v, s, logdir)
    engine = Engine(cfg, list(range(s.seed, s.seed + v.members)))
    for run in engine.runs:
        run.log.open(None)
    try:
        engine.start()
        for _ in range(s.burn_in):
            engine.step()

        def steps() -> None:
            for _ in range(s.steps):
                engine.step()

        timing = timed(steps)
    finally:
        for run in engine.runs:
            run.log.close()
    stopped = [run.cfg.seed for run in engine.runs if not run.running]
    if stopped:
        raise RuntimeError(f"{v.label}: the runs of seeds {stopped} diverged while measured")
    return timing


def measure_plain(s: Settings) -> dict[str, Any]:
    """``benchmarks/plain_sac.py``: its warm-up and burn-in, then ``--steps`` timed steps."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from plain_sac import Args, PlainSAC

    args = Args(
        task=s.task,
        seed=s.seed,
        buffer_size=s.buffer_size,
        batch_size=s.batch_size,
        hidden=_one_width(s),
        threads=s.threads,
    )
    agent = PlainSAC(args)
    agent.warmup(s.warmup)
    for _ in range(s.burn_in):
        agent.step()

    def steps() -> None:
        for _ in range(s.steps):
            agent.step()

    return timed(steps)


def measure_sb3(s: Settings) -> dict[str, Any]:
    """Stable-Baselines3's SAC on identical settings: ``learn`` of the warm-up (uniform
    actions, ``learning_starts``) and the burn-in, then the timed ``learn`` of ``--steps``."""
    import gymnasium as gym
    from stable_baselines3 import SAC as SB3SAC

    d = Config()
    model = SB3SAC(
        "MlpPolicy",
        gym.make(s.task),
        learning_rate=d.actor_lr,
        buffer_size=s.buffer_size,
        learning_starts=s.warmup,
        batch_size=s.batch_size,
        tau=d.tau,
        gamma=d.gamma,
        train_freq=1,
        gradient_steps=1,
        ent_coef=d.alpha,
        policy_kwargs={"net_arch": list(s.hidden_sizes)},
        seed=s.seed,
        device=s.device,
    )
    model.learn(s.warmup + s.burn_in)
    return timed(lambda: model.learn(s.steps, reset_num_timesteps=False))


def _one_width(s: Settings) -> int:
    if len(set(s.hidden_sizes)) != 1 or len(s.hidden_sizes) != 2:
        raise SystemExit("throughput.py: plain takes two hidden layers of one width")
    return s.hidden_sizes[0]


def measure(v: Variant, s: Settings) -> dict[str, Any]:
    """One measurement of ``v`` in a fresh temporary log directory; its CSV row."""
    with tempfile.TemporaryDirectory(prefix="throughput-") as logdir:
        if v.kind == "plain":
            timing = measure_plain(s)
        elif v.kind == "sb3":
            timing = measure_sb3(s)
        elif v.kind == "stock":
            timing = measure_stock(s, logdir)
        elif v.kind == "reference":
            timing = measure_reference(v, s, logdir)
        else:
            timing = measure_engine(v, s, logdir)
    per_run = s.steps / timing["wall"]
    before, after = timing["before"], timing["after"]
    return {
        "variant": v.label,
        "kind": v.kind,
        "members": v.members,
        "precision": v.precision,
        "noise": v.noise if v.kind == "engine" else "",
        "steps": s.steps,
        "train_s": round(timing["wall"], 4),
        "eval_s_excluded": round(timing.get("eval", 0.0), 4),
        "steps_per_s": round(per_run, 3),
        "total_steps_per_s": round(v.members * per_run, 3),
        "cpu_share": round(timing["cpu"] / (timing["wall"] + timing.get("eval", 0.0)), 3),
        "load1_before": round(before[0], 2),
        "load1_after": round(after[0], 2),
        "load5_after": round(after[1], 2),
        "load15_after": round(after[2], 2),
    }


def run_interleaved(
    variants: list[Variant], s: Settings, log: Callable[[str], None] = print
) -> list[dict[str, Any]]:
    """``s.repeats`` repetitions, each measuring every variant once (order rotated by one)."""
    rows = []
    for rep in range(s.repeats):
        k = rep % len(variants)
        for position, v in enumerate(variants[k:] + variants[:k]):
            row = {"rep": rep, "position": position, **measure(v, s)}
            rows.append(row)
            log(
                f"rep {rep} {v.label:>24}: {row['total_steps_per_s']:8.1f} steps/s in all, "
                f"{row['steps_per_s']:7.1f} per run (cpu share {row['cpu_share']:.2f}, "
                f"load {row['load1_before']:.2f} -> {row['load1_after']:.2f})"
            )
    return rows


# ----------------------------------------------------------------------------- the bound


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


# ----------------------------------------------------------------------------- reporting


def machine_line(facts: dict[str, Any]) -> str:
    """Where it ran: CPU, torch's CPU capability, threads, torch / MKL / oneDNN versions."""
    from harness.machine import describe_cpu

    return (
        f"Machine: {describe_cpu(facts)}; torch CPU capability {facts['cpu_capability']}; "
        f"{facts['torch_threads']} torch thread(s) of {facts['logical_cores']} logical cores; "
        f"torch {facts['torch_version']}, MKL {facts['mkl_version'] or '-'}, "
        f"oneDNN {facts['mkldnn_version'] or '-'}, NumPy {facts['numpy_version']}"
    )


def paired(rows: list[dict[str, Any]], label: str, ref: str) -> float | None:
    """Median over repetitions of total steps/s of ``label`` / ``ref`` in the same repetition
    (both ran back to back, so a load change between repetitions cancels)."""
    by_rep: dict[int, dict[str, float]] = {}
    for r in rows:
        by_rep.setdefault(r["rep"], {})[r["variant"]] = r["total_steps_per_s"]
    ratios = [x[label] / x[ref] for x in by_rep.values() if label in x and ref in x]
    return statistics.median(ratios) if ratios else None


def paired_peer(rows: list[dict[str, Any]], label: str) -> float | None:
    """Median over repetitions of total steps/s of ``label`` / the fastest single-run peer
    (:data:`PEERS`) of the same repetition."""
    by_rep: dict[int, dict[str, float]] = {}
    for r in rows:
        by_rep.setdefault(r["rep"], {})[r["variant"]] = r["total_steps_per_s"]
    ratios = [
        x[label] / max(x[p] for p in PEERS if p in x)
        for x in by_rep.values()
        if label in x and any(p in x for p in PEERS)
    ]
    return statistics.median(ratios) if ratios else None


def _f(x: float | None, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def summarize(
    rows: list[dict[str, Any]],
    variants: list[Variant],
    skipped: dict[str, str],
    macs: int,
    rates: dict[str, float],
    shapes: dict[int, float] | None = None,
) -> str:
    """The Markdown table of medians, ratios and fractions of the bound, then the bound and
    the skipped variants."""
    out = [
        "| variant | K | steps/s per run | steps/s in all | range in all | x stock "
        "| x fastest peer | x K=1 engine | fraction of bound | cpu share | load1 | n |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    labels = {r["variant"] for r in rows}
    for v in variants:
        mine = [r for r in rows if r["variant"] == v.label]
        if not mine:
            continue
        total = [r["total_steps_per_s"] for r in mine]
        engine1 = v.base if v.base in labels and v.label != v.base and v.kind != "stock" else None
        rate = rates.get(v.precision)
        bound = rate / macs if rate else None
        out.append(
            f"| {v.label} | {v.members} "
            f"| {statistics.median(r['steps_per_s'] for r in mine):.1f} "
            f"| {statistics.median(total):.1f} | {min(total):.1f}-{max(total):.1f} "
            f"| {_f(paired(rows, v.label, 'stock') if 'stock' in labels else None)} "
            f"| {_f(paired_peer(rows, v.label))} "
            f"| {_f(paired(rows, v.label, engine1) if engine1 else None)} "
            f"| {_f(statistics.median(total) / bound if bound else None, '.3f')} "
            f"| {statistics.median(r['cpu_share'] for r in mine):.2f} "
            f"| {statistics.median(r['load1_before'] for r in mine):.2f} | {len(mine)} |"
        )
    out += [
        "",
        f"Matrix-product bound: {macs / 1e6:.1f} M multiply-adds per run-step; 256^3 GEMM "
        + ", ".join(
            f"{p} {r / 1e9:.1f} G multiply-adds/s ({r / macs:.0f} run-steps/s)"
            for p, r in rates.items()
        )
        + ". x stock, x fastest peer (the faster of sb3 and plain in each repetition) and x "
        "K=1 engine: median over repetitions of the ratio of total steps/s within a "
        "repetition.",
    ]
    if shapes:
        best = rates["fp32"]
        out.append(
            "The update's own products (fp32, the engine's kernels, each layer's forward and "
            "gradients timed apart): "
            + ", ".join(
                f"K = {k} {r / 1e9:.1f} G multiply-adds/s ({r / best:.2f} of the 256^3 rate)"
                for k, r in shapes.items()
            )
            + "."
        )
    for label, why in skipped.items():
        out.append(f"\nSkipped {label}: {why}")
    return "\n".join(out)


def write_results(prefix: Path, rows: list[dict[str, Any]], md: str, meta: dict[str, Any]) -> None:
    """``PREFIX.csv`` (every row), ``PREFIX.md`` (the summary), ``PREFIX.json`` (``meta``)."""
    prefix.parent.mkdir(parents=True, exist_ok=True)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(f"{prefix}.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
    Path(f"{prefix}.md").write_text(md + "\n")
    Path(f"{prefix}.json").write_text(json.dumps(meta, indent=2) + "\n")


# ----------------------------------------------------------------------------- CLI


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="throughput.py",
        description="Training steps/s of stock Tianshou SAC, the reference path and the engine.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    d = Settings()
    a = p.add_argument
    a("--task", default=d.task)
    a(
        "--variants",
        nargs="+",
        default=["sb3", "plain", "stock", "beta_omt:reference", "beta_omt", "beta_omt:group5"],
    )
    a("--steps", type=int, default=d.steps, help="timed training steps per measurement")
    a("--warmup", type=int, default=d.warmup, help="uniform-random warm-up steps per run")
    a("--burn-in", type=int, default=d.burn_in, help="untimed training steps before timing")
    a("--repeats", "--reps", type=int, default=d.repeats, help="interleaved repetitions")
    a("--threads", type=int, default=d.threads, help="torch threads")
    a("--seed", type=int, default=d.seed, help="seed of a run; a group has seeds S .. S+K-1")
    a("--batch-size", type=int, default=d.batch_size)
    a("--buffer-size", type=int, default=d.buffer_size)
    a("--hidden-sizes", type=int, nargs="+", default=d.hidden_sizes)
    a("--out", default=None, help="output prefix (default benchmarks/results/throughput_<time>)")
    a("--device", default=d.device, help="cpu or cuda (the runs, the GEMM rates)")
    a("--quick", action="store_true", help="smoke test: 32x32 nets, batch 64, 30 steps, 1 repeat")
    return p


def settings_from(ns: argparse.Namespace) -> Settings:
    """The settings of the parsed command line (``--quick``: tiny ones)."""
    if ns.quick:
        ns.steps, ns.warmup, ns.burn_in, ns.repeats = 30, 300, 5, 1
        ns.batch_size, ns.buffer_size, ns.hidden_sizes = 64, 5000, [32, 32]
    return Settings(**{f.name: getattr(ns, f.name) for f in fields(Settings)})


def check_variants(
    variants: list[Variant], s: Settings, threads: int
) -> tuple[list[Variant], dict[str, str]]:
    """Validate each variant's config (a bad one exits); drop the bf16 variants the
    hardware probe refuses, with the probe's one-line reason."""
    from harness.machine import PrecisionError, resolve_precision

    runnable, skipped, bf16_refusal = [], {}, None
    for v in variants:
        if v.kind == "sb3" and importlib.util.find_spec("stable_baselines3") is None:
            skipped[v.label] = 'stable-baselines3 is not installed (pip install -e ".[bench]")'
            continue
        if v.kind in ("reference", "engine"):
            try:
                validate(config_for(v, s, tempfile.gettempdir()), members=v.members)
            except UsageError as exc:
                raise SystemExit(f"throughput.py: {v.label}: {exc}") from None
        if v.precision == "bf16":
            if bf16_refusal is None:
                try:
                    resolve_precision("bf16", s.device, threads)
                    bf16_refusal = ""
                except PrecisionError as exc:
                    bf16_refusal = str(exc)
            if bf16_refusal:
                skipped[v.label] = bf16_refusal
                continue
        runnable.append(v)
    return runnable, skipped


def main(argv: list[str] | None = None) -> int:
    from harness.envs import probe_spaces
    from harness.machine import describe_cpu, machine_facts

    ns = build_parser().parse_args(argv)
    s = settings_from(ns)
    torch.set_num_threads(s.threads)
    # the harness's setting (Engine and ReferenceRun set it), for every variant alike
    torch.distributions.Distribution.set_default_validate_args(False)
    variants, skipped = check_variants([parse_variant(x) for x in ns.variants], s, s.threads)
    if len({v.label for v in variants}) != len(variants):
        raise SystemExit("throughput.py: a variant is listed twice")
    facts = machine_facts(s.device, s.threads)
    obs_space, act_space = probe_spaces(s.task)
    obs_dim, act_dim = int(math.prod(obs_space.shape)), int(math.prod(act_space.shape))
    macs = run_step_macs(obs_dim, act_dim, s.hidden_sizes, s.batch_size)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    prefix = Path(ns.out) if ns.out else ROOT / "benchmarks" / "results" / f"throughput_{stamp}"
    header = [
        f"# Throughput {stamp}",
        "",
        machine_line(facts),
        "",
        f"{s.task} (obs {obs_dim}, act {act_dim}), hidden {s.hidden_sizes}, batch "
        f"{s.batch_size}, buffer {s.buffer_size}; {s.steps} timed steps after {s.warmup} "
        f"warm-up and {s.burn_in} burn-in steps; {s.repeats} interleaved repetition(s); "
        f"command: {' '.join(sys.argv)}",
    ]
    print("\n".join(header), flush=True)
    load_start = os.getloadavg()
    precisions = ["fp32"] + (["bf16"] if any(v.precision == "bf16" for v in variants) else [])
    before = {p: gemm_rate(p, s.threads, device=s.device) for p in precisions}
    rows = run_interleaved(variants, s, log=lambda m: print(m, flush=True)) if variants else []
    after = {p: gemm_rate(p, s.threads, device=s.device) for p in precisions}
    rates = {p: max(before[p], after[p]) for p in precisions}
    shape_k = sorted({v.members for v in variants if v.kind == "engine"} or {1})
    shapes = {
        k: shape_rate(obs_dim, act_dim, s.hidden_sizes, s.batch_size, k, s.threads, device=s.device)
        for k in shape_k
    }
    load_end = os.getloadavg()
    machine = {
        "cpu": describe_cpu(facts),
        "cpu_capability": facts["cpu_capability"],
        "torch_threads": facts["torch_threads"],
        "torch": facts["torch_version"],
        "mkl": facts["mkl_version"],
    }
    rows = [{**r, **machine} for r in rows]
    loads = (
        f"Load average (1/5/15 min): {'/'.join(f'{x:.2f}' for x in load_start)} at the start, "
        f"{'/'.join(f'{x:.2f}' for x in load_end)} at the end "
        f"({facts['logical_cores']} logical cores). GEMM rate before/after the measurements: "
        + ", ".join(f"{p} {before[p] / 1e9:.1f}/{after[p] / 1e9:.1f} G" for p in precisions)
        + " multiply-adds/s."
    )
    summary = summarize(rows, variants, skipped, macs, rates, shapes)
    print(f"\n{machine_line(facts)}\n\n{summary}\n\n{loads}", flush=True)
    md = "\n".join([*header, "", summary, "", loads])
    meta = {
        "machine": facts,
        "settings": asdict(s),
        "variants": [asdict(v) for v in variants],
        "skipped": skipped,
        "run_step_macs": macs,
        "gemm_macs_per_s": {"before": before, "after": after, "used": rates},
        "update_shape_macs_per_s": shapes,
        "load_start": load_start,
        "load_end": load_end,
        "command": sys.argv,
    }
    write_results(prefix, rows, md, meta)
    print(f"wrote {prefix}.csv, .md and .json", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
