"""The reference path (``--reference-update``): the paper's stack, Tianshou's own code.

One run trained by Tianshou 2.0's ``SAC`` (its ``update``), ``Collector``, ``ReplayBuffer``
and ``OffPolicyTrainer``, fed the harness policy (:func:`harness.policy.build_algorithm`).
It is the oracle the engine (:mod:`harness.engine`) is tested against, and it writes its
outputs, checkpoints and directory refusals through :mod:`harness.outputs`, so its run
directory has the engine's format. Same protocol (paper, Sec. 4.2, Table 3): 10^4
uniform-random warm-up steps, one update per env step, an evaluation with the distribution
mean every ``epoch_steps`` env steps; ``env_step`` counts the warm-up.

What is not Tianshou's: the trainer subclass starts at given counters (the warm-up offset, a
resume), times the evaluations and raises on a non-finite loss, and the optimisers get a
pre-step hook that raises on a non-finite gradient (both only stop a run). Tianshou's trainer
scans the whole replay buffer for NaN after every env step (``buffer.hasnull()``), so a long
run slows down as its buffer fills: the path is meant for tests and short comparisons.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict
from typing import Any

import torch
from tianshou.algorithm import SAC
from tianshou.algorithm.modelfree.sac import AutoAlpha
from tianshou.data import Collector, ReplayBuffer
from tianshou.data.buffer.buffer_base import MalformedBufferError
from tianshou.trainer import OffPolicyTrainer, OffPolicyTrainerParams
from tianshou.utils.torch_utils import policy_within_training_step

from distributions import NonFiniteGradientError
from harness import checkpoint as ckpt
from harness import outputs
from harness.config import Config, resolve_device, resolve_threads
from harness.envs import action_spaces, make_envs
from harness.exits import EXIT_DIVERGED, EXIT_OK
from harness.outputs import LOSS_COLUMNS, RunRecord
from harness.policy import NonFiniteParameterError, build_algorithm
from harness.seeding import derive_seed, seed_everything, set_rng_state

ENGINE = "reference"


class DivergenceError(FloatingPointError):
    """A loss or a gradient became NaN or infinite."""


DIVERGENCE = (DivergenceError, NonFiniteParameterError, NonFiniteGradientError)
DIVERGENCE += (MalformedBufferError,)


def install_gradient_checks(algo: SAC) -> None:
    """Raise :class:`DivergenceError` before any optimiser applies a NaN/inf gradient."""

    def check(name: str) -> Any:
        def hook(optimizer: torch.optim.Optimizer, args: Any, kwargs: Any) -> None:
            params = [p for group in optimizer.param_groups for p in group["params"]]
            grads = [p.grad.sum() for p in params if p.grad is not None]
            if grads and not bool(torch.isfinite(torch.stack(grads)).all()):
                raise DivergenceError(f"non-finite gradient of the {name}")

        return hook

    names = ["actor", "critic1", "critic2"]
    for name, opt in zip(names, [algo.policy_optim, algo.critic_optim, algo.critic2_optim]):
        opt._optim.register_step_pre_hook(check(name))


class ReferenceTrainer(OffPolicyTrainer):
    """Tianshou's off-policy trainer that (1) starts at given counters, (2) raises on a
    non-finite loss, (3) logs update statistics against ``env_step`` and (4) times the
    evaluations; training, collection, testing and logging are Tianshou's."""

    eval_time = 0.0

    def start(self, env_step: int, epoch: int, update_step: int, best: dict[str, Any]) -> None:
        self._env_step, self._epoch, self._start_epoch = env_step, epoch, epoch
        self._current_update_step = update_step
        self._start_time = time.time()
        self._stop_fn_flag = False
        self._env_episode = 0
        self._best_score, self._best_reward = best["score"], best["reward"]
        self._best_reward_std, self._best_epoch = best["reward_std"], best["epoch"]

    def best(self) -> dict[str, Any]:
        return {
            "score": self._best_score,
            "reward": self._best_reward,
            "reward_std": self._best_reward_std,
            "epoch": self._best_epoch,
        }

    def _test_step(self, *args: Any, **kwargs: Any) -> Any:
        t = time.time()
        try:
            return super()._test_step(*args, **kwargs)
        finally:
            self.eval_time += time.time() - t

    def initial_test(self) -> Any:
        return self._test_step(force_update_best=True, log_msg_prefix="Initial test step")[0]

    def _update_moving_avg_stats_and_log_update_data(self, update_stat: Any) -> None:
        losses = update_stat.get_loss_stats_dict()
        for key, value in losses.items():
            if value is not None and not math.isfinite(value):
                raise DivergenceError(f"non-finite {key} ({value}) at env step {self._env_step}")
        update_stat.smoothed_loss = self._update_moving_avg_stats_and_get_averaged_data(losses)
        self._logger.log_update_data(asdict(update_stat), self._env_step)


class ReferenceRun:
    """One run on Tianshou's stack (see the module docstring)."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.device = resolve_device(cfg.device)
        self.threads = resolve_threads(cfg.threads)
        torch.set_num_threads(self.threads)
        torch.distributions.Distribution.set_default_validate_args(False)
        seed_everything(cfg.seed)
        self.envs = make_envs(cfg.task, cfg.seed, min(cfg.test_episodes, 10), cfg.envpool)
        self.algo = build_algorithm(cfg, self.envs, self.device)
        if cfg.check_finite:
            install_gradient_checks(self.algo)
        # Tianshou's buffer samples minibatch indices from its own generator (seed 42 unless
        # told): seeded from the run's seed, as in the engine.
        self.buffer = ReplayBuffer(cfg.buffer_size, random_seed=derive_seed(cfg.seed, "buffer"))
        self.train_collector = Collector(self.algo, self.envs.train, self.buffer)
        self.test_collector = Collector(self.algo, self.envs.test)
        self.record = RunRecord(cfg, [cfg.seed])
        self.where = (str(self.device), self.threads, self.envs.backend)
        self.wall_offset = 0.0
        self.t0 = time.time()

    @property
    def spaces(self) -> list[Any]:
        return action_spaces(self.envs.train)

    def wall(self) -> float:
        return self.wall_offset + time.time() - self.t0

    def make_trainer(self, purge_step: int | None) -> ReferenceTrainer:
        params = OffPolicyTrainerParams(
            training_collector=self.train_collector,
            test_collector=self.test_collector,
            max_epochs=self.cfg.n_epochs,
            epoch_num_steps=self.cfg.epoch_steps,
            collection_step_num_env_steps=1,
            test_step_num_episodes=self.cfg.test_episodes,
            batch_size=self.cfg.batch_size,
            update_step_num_gradient_steps_per_sample=self.cfg.updates_per_step,
            logger=self.record.open_logger(purge_step),
            save_best_fn=lambda algo: self.save_weights("policy_best.pt"),
            show_progress=self.cfg.progress_bar,
            verbose=False,
        )
        return ReferenceTrainer(self.algo, params)

    def save_weights(self, name: str) -> None:
        self.record.save_weights(self.algo.policy.state_dict(), name)

    # -- main loop ---------------------------------------------------------------------
    def train(self, resume_state: dict[str, Any] | None) -> int:
        self.t0 = time.time()
        trainer = self._resume(resume_state) if resume_state else self.start()
        try:
            while trainer._env_step < self.cfg.total_steps:
                self.epoch(trainer)
        except DIVERGENCE as exc:
            self.record.diverge(str(exc), trainer._env_step, self.wall(), self.where)
            self.record.close_logger()
            return EXIT_DIVERGED
        self.save_weights("policy_final.pt")
        self.record.finish(trainer._env_step, self.wall(), self.where)
        self.record.close_logger()
        if not self.cfg.keep_buffer:
            ckpt.remove_resume_state(self.record.dir)
        return EXIT_OK

    def start(self) -> ReferenceTrainer:
        """Fresh start: warm-up, initial evaluation, first checkpoint; the trainer."""
        cfg = self.cfg
        self.record.progress.rewrite([])
        trainer = self.make_trainer(purge_step=None)
        self.train_collector.reset()
        if cfg.start_steps > 0:  # Tianshou refuses n_step=0
            self.train_collector.collect(n_step=cfg.start_steps, random=True)
        trainer.start(cfg.start_steps, 0, 0, self.record.best)
        test = trainer.initial_test()
        self.record.test_time += trainer.eval_time
        self._after_evaluation(trainer, test)
        self.save_checkpoint(trainer)
        return trainer

    def epoch(self, trainer: ReferenceTrainer) -> None:
        """One epoch of Tianshou's trainer (the last one shorter), its row and checkpoint."""
        trainer.params.epoch_num_steps = self.cfg.epoch_length(trainer._env_step)
        t, test_before = time.time(), trainer.eval_time
        stats = trainer.execute_epoch()
        test_dt = trainer.eval_time - test_before
        self.record.train_time += time.time() - t - test_dt
        self.record.test_time += test_dt
        self._check_parameters()
        training = stats.training_stat
        if training is not None:
            self.record.last_stats = {k: getattr(training, k) for k in LOSS_COLUMNS}
        self._after_evaluation(trainer, stats.test_collect_stat)
        self.save_checkpoint(trainer)

    def _after_evaluation(self, trainer: ReferenceTrainer, test: Any) -> None:
        self.record.best = trainer.best()
        counters = (trainer._env_step, trainer._current_update_step, trainer._epoch)
        self.record.record(counters, self.wall(), test, self.algo.alpha.value, log=False)

    def _check_parameters(self) -> None:
        if not self.cfg.check_finite:
            return
        for name, p in self.algo.named_parameters():
            if not bool(torch.isfinite(p).all()):
                raise DivergenceError(f"non-finite parameter {name}")

    # -- checkpoints -------------------------------------------------------------------
    def save_checkpoint(self, trainer: ReferenceTrainer) -> None:
        if not self.cfg.checkpoint:
            return
        alpha = self.algo.alpha
        model = {
            "algorithm": self.algo.state_dict(),
            "alpha_optim": alpha._optim.state_dict() if isinstance(alpha, AutoAlpha) else None,
        }
        self.record.added = trainer._env_step
        members = [self.record.state(self.buffer, self.spaces)]
        counters = (trainer._env_step, trainer._epoch, trainer._current_update_step)
        state = outputs.checkpoint_state(
            ENGINE, self.cfg, [self.cfg.seed], counters, self.wall(), members, model
        )
        ckpt.save(outputs.checkpoint_path(self.cfg, [self.cfg.seed]), state)

    def _resume(self, state: dict[str, Any]) -> ReferenceTrainer:
        model, c = state["model"], state["counters"]
        self.algo.load_state_dict(model["algorithm"])
        if model["alpha_optim"] is not None:
            self.algo.alpha._optim.load_state_dict(model["alpha_optim"])
        self.wall_offset = state["wall"]
        saved = state["members"][0]
        self.record.restore(saved, c["env_step"], self.spaces)
        refill = self.record.restore_buffer(saved, self.buffer)
        trainer = self.make_trainer(purge_step=c["env_step"] + 1)
        self.train_collector.reset(reset_buffer=False)
        set_rng_state(state["rng"])
        if refill:
            self.refill(outputs.announce_refill(self.cfg))
        trainer.start(c["env_step"], c["epoch"], c["update_step"], self.record.best)
        print(f"resumed {self.record.dir} at env step {c['env_step']} (epoch {c['epoch']})")
        return trainer

    def refill(self, n: int) -> None:
        """Refill the buffer with ``n`` steps drawn from pi (as training collects; not
        counted in ``env_step``)."""
        with policy_within_training_step(self.algo.policy):
            self.train_collector.collect(n_step=n)
        self.record.refill_steps += n


def execute(cfg: Config) -> int:
    """Run (or resume) one configuration on the reference path; the exit code."""
    seeds = [cfg.seed]
    state = outputs.prepare(cfg, seeds, ENGINE)
    if state is False:
        print(f"run {cfg.run_dir} already finished; nothing to resume", flush=True)
        return EXIT_OK
    outputs.reset_dirs(cfg, seeds, state if isinstance(state, dict) else None)
    run = ReferenceRun(cfg)
    outputs.write_config(cfg, seeds, outputs.placement(run.device, run.threads, run.envs))
    return run.train(state if isinstance(state, dict) else None)
