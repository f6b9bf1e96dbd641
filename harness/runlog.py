"""A run's log: ``progress.csv``, its TensorBoard events and its console lines.

The engine (:mod:`harness.engine`) and the reference path (:mod:`harness.reference`) log
through :class:`RunLog`, so a ``--seed`` run, a member of a ``--seeds`` group and a
``--reference-update`` run write one format. ``progress.csv`` has one row per evaluation (the
columns of :data:`harness.io.PROGRESS_COLUMNS`); TensorBoard gets Tianshou's ``train/``,
``update/``, ``test/`` and ``info/`` scalars at Tianshou's intervals; with ``--logger wandb``
each run also has a W&B run (:mod:`harness.tracking`), which gets every row and the result.

The console line of an evaluation ends with the command's ETA (:class:`Pace`): the time left to
``--total-steps`` at the rate of the last :data:`PACE_WINDOW` epochs, one figure for a group.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol

from harness.checkpoint import SNAPSHOT
from harness.io import ProgressCSV
from harness.runstate import Counters, RunState

LOSS_COLUMNS = ("actor_loss", "critic1_loss", "critic2_loss", "alpha", "alpha_loss")
LOG_INTERVAL = 1000
"""Env steps between the ``train/`` and ``update/`` scalars of TensorBoard (Tianshou's)."""
PACE_WINDOW = 5
"""Epochs over which :class:`Pace` measures the recent rate."""


class Tracker(Protocol):
    """An experiment tracker's run beside the files (:class:`harness.tracking.WandbRun`)."""

    @property
    def id(self) -> str: ...

    def evaluation(self, row: dict[str, Any]) -> None: ...

    def finished(self, result: dict[str, Any]) -> None: ...

    def diverged(self, result: dict[str, Any]) -> None: ...

    def close(self, error: BaseException | None = None) -> None: ...


def format_duration(seconds: float) -> str:
    """``42s``, ``12m05s``, ``3h07m``, ``2d04h``: at most two units."""
    s = max(0, round(seconds))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    if s < 86400:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    return f"{s // 86400}d{s % 86400 // 3600:02d}h"


class Pace:
    """A command's recent rate and the time left to ``total_steps`` (its ETA).

    The driver marks the env step at the start of each epoch (:meth:`mark`); the rate is env
    steps per wall-clock second since the oldest of the last ``window`` marks, so it counts
    what the run spends besides training (evaluations, checkpoints) and not the warm-up, a
    resume's refill or the time before the launch. One figure for a group: the members share
    the env step.
    """

    def __init__(
        self,
        total_steps: int,
        window: int = PACE_WINDOW,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.total_steps = total_steps
        self.clock = clock
        self.marks: deque[tuple[int, float]] = deque(maxlen=window)
        self._cached: tuple[int, float | None] | None = None

    def mark(self, env_step: int) -> None:
        self.marks.append((env_step, self.clock()))

    def eta_now(self, env_step: int) -> float | None:
        """Seconds left at ``env_step`` now; ``None`` before any rate (the warm-up's line)."""
        if env_step >= self.total_steps:
            return 0.0
        if not self.marks:
            return None
        step0, t0 = self.marks[0]
        elapsed = self.clock() - t0
        if env_step <= step0 or elapsed <= 0:
            return None
        return (self.total_steps - env_step) * elapsed / (env_step - step0)

    def eta(self, env_step: int) -> float | None:
        """:meth:`eta_now` at the first call for ``env_step``, the same figure after it (every
        member's line of one evaluation round shows one ETA)."""
        if self._cached is None or self._cached[0] != env_step:
            self._cached = (env_step, self.eta_now(env_step))
        return self._cached[1]


def eta_text(seconds: float | None) -> str:
    """``ETA 3h07m`` (``ETA --`` without a rate yet)."""
    return "ETA --" if seconds is None else f"ETA {format_duration(seconds)}"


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
        self.tracker: Tracker | None = None
        self.tracker_id: str | None = None
        """The tracker run's id (kept in the checkpoint: ``--resume`` reopens that run)."""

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

    def track(self, tracker: Tracker) -> None:
        """Log the rows and the result to ``tracker`` too."""
        self.tracker, self.tracker_id = tracker, tracker.id

    def close(self, error: BaseException | None = None) -> None:
        """Close the logs (``error``: what ended the launch, if it did not end normally)."""
        if self.tensorboard is not None:
            self.tensorboard.finalize()
        if self.tracker is not None:
            self.tracker.close(error)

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
        eta: float | None = None,
    ) -> dict[str, Any]:
        """Append the ``progress.csv`` row of evaluation ``test`` at ``counters`` with the last
        update's losses (``alpha`` alone before any), write its ``test/`` scalars
        (``tensorboard``) and the tracker's row, and print the console line with ``eta``
        (seconds left); the row."""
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
        if self.tracker is not None:
            self.tracker.evaluation(row)
        trained = counters.env_step - self.start_steps
        speed = f"{trained / state.train_time:6.1f} steps/s" if state.train_time else "warm-up done"
        print(
            f"{self.prefix}env_step {counters.env_step:>8d} | test return "
            f"{row['test_return_mean']:9.2f} +- {row['test_return_std']:7.2f} | length "
            f"{row['test_length_mean']:6.1f} | {speed} | {eta_text(eta)}",
            flush=True,
        )
        return row

    def finished(self, result: dict[str, Any]) -> None:
        if self.tracker is not None:
            self.tracker.finished(result)
        speed = result["steps_per_s"]
        print(
            f"finished {result['task']} {result['variant']} seed {self.seed}: final return "
            f"{result['final_return_mean']:.1f} at step {result['final_env_step']}"
            + (f", {speed:.1f} steps/s" if speed else "")
            + f" -> {self.dir}",
            flush=True,
        )

    def diverged(
        self, reason: str, step: int, group: bool, result: dict[str, Any] | None = None
    ) -> None:
        """The line of a divergence; the tracker's run ends failed with ``result``."""
        if self.tracker is not None and result is not None:
            self.tracker.diverged(result)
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
