"""The reference path (``--reference-update``): the paper's stack, Tianshou's own code.

One run trained by Tianshou 2.0's ``SAC`` (its ``update``), ``Collector``, ``ReplayBuffer``
and ``OffPolicyTrainer``, fed the harness policy (:func:`harness.policy.build_algorithm`).
It is the oracle the engine (:mod:`harness.engine`) is tested against; it runs in the same driver
(:mod:`harness.driver`: outputs, checkpoints, resume, directory refusals), so its run
directory has the engine's format. Same protocol (paper, Sec. 4.2, Table 3): 10^4
uniform-random warm-up steps, one update per env step, an evaluation with the distribution
mean every ``epoch_steps`` env steps; ``env_step`` counts the warm-up.

What is not Tianshou's: the trainer subclass (:class:`harness.tianshou_compat.CountedTrainer`)
starts at given counters (the warm-up offset, a resume) and times the evaluations; it calls
:func:`check_losses`, which raises on a non-finite loss, and the optimisers get a
pre-step hook that raises on a non-finite gradient (both only stop a run). Tianshou's trainer
scans the whole replay buffer for NaN after every env step (``buffer.hasnull()``), so a long
run slows down as its buffer fills: the path is meant for tests and short comparisons.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import torch
from tianshou.algorithm import SAC
from tianshou.data import Collector, ReplayBuffer
from tianshou.data.buffer.buffer_base import MalformedBufferError
from tianshou.trainer import OffPolicyTrainerParams
from tianshou.utils.torch_utils import policy_within_training_step

from distributions import NonFiniteGradientError
from harness import tianshou_compat as compat
from harness.config import Config
from harness.driver import Driver, Run, launch
from harness.envs import make_envs
from harness.policy import NonFiniteParameterError, build_algorithm
from harness.runlog import LOSS_COLUMNS, format_duration
from harness.runstate import Counters
from harness.seeding import derive_seed, seed_everything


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
        compat.torch_optimizer(opt).register_step_pre_hook(check(name))


def check_losses(losses: dict[str, Any], env_step: int) -> None:
    """Raise :class:`DivergenceError` on a non-finite loss of an update."""
    for key, value in losses.items():
        if value is not None and not math.isfinite(value):
            raise DivergenceError(f"non-finite {key} ({value}) at env step {env_step}")


class ReferenceRun(Driver):
    """One run on Tianshou's stack (see the module docstring)."""

    ENGINE = "reference"

    def __init__(self, cfg: Config, seeds: Sequence[int] = ()) -> None:
        if list(seeds or [cfg.seed]) != [cfg.seed]:
            raise ValueError("the reference path trains one run: seeds must be [cfg.seed]")
        super().__init__(cfg, [cfg.seed])
        seed_everything(cfg.seed)
        self.envs = make_envs(cfg.task, cfg.seed, min(cfg.test_episodes, 10), cfg.envpool)
        self.algo = build_algorithm(cfg, self.envs, self.device)
        if cfg.check_finite:
            install_gradient_checks(self.algo)
        # Tianshou's buffer samples minibatch indices from its own generator (seed 42 unless
        # told): seeded from the run's seed, as in the engine.
        buffer = ReplayBuffer(cfg.buffer_size, random_seed=derive_seed(cfg.seed, "buffer"))
        self.train_collector = Collector(self.algo, self.envs.train, buffer)
        self.test_collector = Collector(self.algo, self.envs.test)
        self.run = self.make_run(0, cfg, buffer, self.envs)
        self.runs.append(self.run)
        self.trainer: compat.CountedTrainer | None = None
        self.pending_counters = Counters()
        """Where the run stands before its trainer exists (a fresh start or a resume)."""

    @staticmethod
    def describe(cfg: Config, seeds: Sequence[int]) -> str:
        return f"run {cfg.run_dir}"

    def _make_trainer(self, counters: Counters) -> compat.CountedTrainer:
        params = OffPolicyTrainerParams(
            training_collector=self.train_collector,
            test_collector=self.test_collector,
            max_epochs=self.cfg.n_epochs,
            epoch_num_steps=self.cfg.epoch_steps,
            collection_step_num_env_steps=1,
            test_step_num_episodes=self.cfg.test_episodes,
            batch_size=self.cfg.batch_size,
            update_step_num_gradient_steps_per_sample=self.cfg.updates_per_step,
            logger=self.run.log.tensorboard,
            save_best_fn=lambda algo: self.run.files.save_weights(
                "policy_best.pt", self.policy_state(self.run)
            ),
            show_progress=self.cfg.progress_bar,
            verbose=False,
        )
        eta = self.eta_text if self.cfg.progress_bar else None
        trainer = compat.CountedTrainer(self.algo, params, check_losses, eta)
        trainer.start(counters, self.run.state.best)
        return trainer

    def eta_text(self, env_step: int) -> str:
        """The run's time left at ``env_step`` (``--`` before a rate), for Tianshou's bar:
        ``ETA=3h07m`` in its postfix."""
        seconds = self.pace.eta_now(env_step)
        return "--" if seconds is None else format_duration(seconds)

    # -- the path's part of the driver --------------------------------------------------
    def counters(self) -> Counters:
        return self.pending_counters if self.trainer is None else self.trainer.counters

    def set_counters(self, counters: Counters) -> None:
        self.pending_counters = counters

    def policy_state(self, run: Run) -> dict[str, Any]:
        return self.algo.policy.state_dict()

    def restored(self, run: Run) -> None:
        """New episodes: this path does not re-simulate Tianshou's ``Collector`` (an inexact
        resume, ``docs/checkpoints.md#resume``)."""
        run.state.inexact_resumes += 1
        compat.cut_episode(run.buffer)
        self.train_collector.reset(reset_buffer=False)

    def resumed(self) -> None:
        self.trainer = self._make_trainer(self.pending_counters)

    def save_checkpoint(self) -> None:
        """The driver's checkpoint, unless the run diverged: Tianshou's update has then
        applied the failing step, so the last good checkpoint stays."""
        if self.run.running:
            super().save_checkpoint()

    def start(self) -> None:
        """Warm-up, then the initial evaluation by Tianshou's trainer."""
        self.run.log.progress.rewrite([])
        self.train_collector.reset()
        if self.cfg.start_steps > 0:  # Tianshou refuses n_step=0
            self.train_collector.collect(n_step=self.cfg.start_steps, random=True)
        self.trainer = self._make_trainer(Counters(self.cfg.start_steps))
        try:
            test = self.trainer.initial_test()
        except DIVERGENCE as exc:
            self.diverge(self.run, str(exc))
            return
        self.run.state.test_time += self.trainer.eval_time
        self._evaluated(test)

    def train_epoch(self) -> None:
        """One epoch of Tianshou's trainer (the last one shorter) and its row."""
        trainer, state = self.trainer, self.run.state
        assert trainer is not None
        trainer.params.epoch_num_steps = self.cfg.epoch_length(trainer.counters.env_step)
        t, test_before = time.time(), trainer.eval_time
        try:
            stats = trainer.execute_epoch()
            test_dt = trainer.eval_time - test_before
            state.train_time += time.time() - t - test_dt
            state.test_time += test_dt
            if not self.check_weights(self.run, self.algo.named_parameters()):
                return
        except DIVERGENCE as exc:
            self.diverge(self.run, str(exc))
            return
        training = stats.training_stat
        if training is not None:
            state.last_stats = {k: getattr(training, k) for k in LOSS_COLUMNS}
        self._evaluated(stats.test_collect_stat)

    def _evaluated(self, test: Any) -> None:
        assert self.trainer is not None
        self.run.state.best = self.trainer.best()
        self.run.state.added = self.trainer.counters.env_step
        self.evaluated(self.run, test, self.algo.alpha.value, tensorboard=False)

    def model_state(self) -> dict[str, Any]:
        return {
            "algorithm": self.algo.state_dict(),
            "alpha_optim": compat.alpha_optimizer_state(self.algo),
        }

    def load_model_state(self, model: dict[str, Any]) -> None:
        self.algo.load_state_dict(model["algorithm"])
        compat.load_alpha_optimizer_state(self.algo, model["alpha_optim"])

    def refill(self, runs: list[Run], n: int) -> None:
        """``n`` steps drawn from pi, as training collects (not counted in ``env_step``)."""
        with policy_within_training_step(self.algo.policy):
            self.train_collector.collect(n_step=n)


def execute(cfg: Config) -> int:
    """Run (or resume) one configuration on the reference path; the exit code."""
    return launch(ReferenceRun, cfg, [cfg.seed])
