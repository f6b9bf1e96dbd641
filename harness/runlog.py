"""A run's log: ``progress.csv``, its TensorBoard events and its console lines.

The engine (:mod:`harness.engine`) and the reference path (:mod:`harness.reference`) log
through :class:`RunLog`, so a ``--seed`` run, a member of a ``--seeds`` group and a
``--reference-update`` run write one format. ``progress.csv`` has one row per evaluation (the
columns of :data:`harness.io.PROGRESS_COLUMNS`); TensorBoard gets Tianshou's ``train/``,
``update/``, ``test/`` and ``info/`` scalars at Tianshou's intervals.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from collections.abc import Callable
from typing import Any

from harness.checkpoint import SNAPSHOT
from harness.io import ProgressCSV
from harness.runstate import Counters, RunState

LOSS_COLUMNS = ("actor_loss", "critic1_loss", "critic2_loss", "alpha", "alpha_loss")
LOG_INTERVAL = 1000
"""Env steps between the ``train/`` and ``update/`` scalars of TensorBoard (Tianshou's)."""


class RunLog:
    """The log of run ``seed`` in ``run_dir`` (``group``: a member of a group of several, whose
    console lines name their seed)."""

    def __init__(self, run_dir: str, seed: int, start_steps: int, group: bool) -> None:
        self.dir = run_dir
        self.seed = seed
        self.start_steps = start_steps
        self.prefix = f"seed {seed} " if group else ""
        self.progress = ProgressCSV(os.path.join(run_dir, "progress.csv"))
        self.tensorboard: Any = None

    # -- TensorBoard --------------------------------------------------------------------
    def open(self, purge_step: int | None) -> Any:
        """Tianshou's ``TensorboardLogger`` on the run's directory (events past
        ``purge_step`` of an interrupted launch are dropped)."""
        from tianshou.utils import TensorboardLogger
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(self.dir, purge_step=purge_step)
        self.tensorboard = TensorboardLogger(
            writer, training_interval=LOG_INTERVAL, update_interval=LOG_INTERVAL
        )
        return self.tensorboard

    def close(self) -> None:
        if self.tensorboard is not None:
            self.tensorboard.finalize()

    def training(self, stats: Callable[[], Any], env_step: int) -> None:
        """A collection's ``train/`` scalars: ``stats()`` (its ``CollectStats``) is built only
        when the logger's interval is due (it would drop them otherwise)."""
        logger = self.tensorboard
        if logger is not None and env_step - logger.last_log_training_step >= LOG_INTERVAL:
            logger.log_training_data(dataclasses.asdict(stats()), env_step)

    def update(self, stats: dict[str, float | None], env_step: int) -> None:
        if self.tensorboard is not None:
            self.tensorboard.log_update_data(stats, env_step)

    def info(self, info: Any, epoch: int) -> None:
        """The ``info/`` scalars Tianshou's trainer writes at an epoch's end."""
        if self.tensorboard is not None:
            self.tensorboard.log_info_data(dataclasses.asdict(info), epoch)

    # -- progress.csv and the console ---------------------------------------------------
    def evaluation(
        self,
        counters: Counters,
        wall: float,
        test: Any,
        state: RunState,
        alpha: float,
        tensorboard: bool,
    ) -> dict[str, Any]:
        """Append the ``progress.csv`` row of evaluation ``test`` at ``counters`` with the last
        update's losses (``alpha`` alone before any), write its ``test/`` scalars
        (``tensorboard``) and print the console line; the row."""
        row: dict[str, Any] = {
            "env_step": counters.env_step,
            "update_step": counters.update_step,
            "epoch": counters.epoch,
            "wall_time_s": round(wall, 3),
            "test_return_mean": float(test.returns_stat.mean),
            "test_return_std": float(test.returns_stat.std),
            "test_length_mean": float(test.lens_stat.mean),
        }
        if state.last_stats is not None and counters.epoch > 0:
            row.update(state.last_stats)
        else:
            row["alpha"] = alpha
        self.progress.append(row)
        if tensorboard and self.tensorboard is not None:
            self.tensorboard.log_test_data(dataclasses.asdict(test), counters.env_step)
        trained = counters.env_step - self.start_steps
        speed = f"{trained / state.train_time:6.1f} steps/s" if state.train_time else "warm-up done"
        print(
            f"{self.prefix}env_step {counters.env_step:>8d} | test return "
            f"{row['test_return_mean']:9.2f} +- {row['test_return_std']:7.2f} | length "
            f"{row['test_length_mean']:6.1f} | {speed}",
            flush=True,
        )
        return row

    def finished(self, result: dict[str, Any]) -> None:
        speed = result["steps_per_s"]
        print(
            f"finished {result['task']} {result['variant']} seed {self.seed}: final return "
            f"{result['final_return_mean']:.1f} at step {result['final_env_step']}"
            + (f", {speed:.1f} steps/s" if speed else "")
            + f" -> {self.dir}",
            flush=True,
        )

    def diverged(self, reason: str, step: int, group: bool) -> None:
        others = " (the group goes on)" if group else " (last good checkpoint kept)"
        print(
            f"mujoco_sac.py: seed {self.seed} diverged at env step {step}: {reason}{others}",
            file=sys.stderr,
            flush=True,
        )


def resumed(run_dir: str, counters: Counters, from_snapshot: bool = False) -> None:
    source = f" from {SNAPSHOT}" if from_snapshot else ""
    print(f"resumed {run_dir}{source} at env step {counters.env_step} (epoch {counters.epoch})")


def replayed(seed: int, steps: int, train: bool, test: bool) -> None:
    """The resume's line per member: whether its train env was re-simulated and its test
    envs rewound (both: exact)."""
    if train and test:
        print(f"resume: seed {seed}: envs re-simulated through {steps} env steps (exact)")
        return
    missing = [
        *([] if train else ["the train env (the episode in flight is cut)"]),
        *([] if test else ["the test envs (more episodes than envs)"]),
    ]
    print(
        f"resume: seed {seed}: not re-simulated: {' and '.join(missing)}; later epochs "
        "differ from an uninterrupted run's"
    )


def refilling(n: int) -> None:
    print(
        f"resume: replay buffer not checkpointed; refilling {n} steps with the current "
        "policy (not counted in env_step)",
        flush=True,
    )


def snapshot_written(path: str, env_step: int, size: int) -> None:
    """The line of each ``--snapshot-every`` snapshot."""
    print(f"snapshot {path} at env step {env_step} ({size / 1e6:.2f} MB)", flush=True)
