"""The measurements of ``throughput.py``: one variant timed in a fresh temporary log
directory (:func:`measure`; what is timed is in ``throughput.py``'s docstring), and the
interleaved repetitions of every variant (:func:`run_interleaved`)."""

from __future__ import annotations

import math
import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from benchmarks.variants import Settings, Variant, config_for
from harness.config import Config

ROOT = Path(__file__).resolve().parent.parent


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
