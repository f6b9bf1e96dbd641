"""A run's state: counters, status, times, best and last evaluation, as plain dataclasses.

:class:`RunState` is what a checkpoint keeps of one run besides its weights and buffer, and
only the driver that trains the run changes it (:class:`harness.driver.Driver` and its path,
:mod:`harness.engine` or :mod:`harness.reference`). :class:`Counters` and
:class:`Placement` are the named values that travel with it: where the run stands and where it
runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Counters:
    """Where a command stands: env steps (the warm-up counted), epochs, gradient steps."""

    env_step: int = 0
    epoch: int = 0
    update_step: int = 0

    def to_dict(self) -> dict[str, int]:
        return {"env_step": self.env_step, "epoch": self.epoch, "update_step": self.update_step}

    @classmethod
    def from_dict(cls, saved: dict[str, int]) -> Counters:
        return cls(saved["env_step"], saved["epoch"], saved["update_step"])


@dataclass(frozen=True)
class Placement:
    """Where a run trains: device, torch threads, env backend and the env's dimensions."""

    device: str
    threads: int
    env_backend: str
    observation_dim: int
    action_dim: int

    @classmethod
    def of(cls, device: Any, threads: int, envs: Any) -> Placement:
        return cls(
            device=str(device),
            threads=threads,
            env_backend=envs.backend,
            observation_dim=int(math.prod(envs.observation_space.shape)),
            action_dim=int(math.prod(envs.action_space.shape)),
        )

    def config_fields(self) -> dict[str, Any]:
        """The keys ``config.json`` records them under."""
        return {
            "resolved_device": self.device,
            "resolved_threads": self.threads,
            "env_backend": self.env_backend,
            "observation_dim": self.observation_dim,
            "action_dim": self.action_dim,
        }


def fresh_best() -> dict[str, Any]:
    """Tianshou's trainer's best before any evaluation."""
    return {"score": 0.0, "reward": 0.0, "reward_std": 0.0, "epoch": 0}


def test_summary(test: Any, env_step: int) -> dict[str, Any]:
    """``RunState.last_test`` of an evaluation's ``CollectStats`` at ``env_step``."""
    returns = test.returns_stat
    return {"mean": float(returns.mean), "std": float(returns.std), "env_step": env_step}


def best_of(test: Any, epoch: int) -> dict[str, Any]:
    """``RunState.best`` of an evaluation at ``epoch`` (Tianshou's trainer's best)."""
    reward = float(test.returns_stat.mean)
    std = float(test.returns_stat.std)
    return {"score": reward, "reward": reward, "reward_std": std, "epoch": epoch}


@dataclass
class RunState:
    """One run's bookkeeping (see the module docstring).

    ``added``: transitions ever stored in its buffer (warm-up and refills included);
    ``null_checked``: Tianshou's whole-buffer NaN scan was done once; ``last_test``: the last
    evaluation's mean, std and env step; ``last_stats``: the last update's losses;
    ``inexact_resumes``: resumes whose envs started new episodes instead of standing where the
    checkpoint left them (0: every epoch is the uninterrupted run's); ``snapshot_resumes``: the
    resumes from a snapshot (:mod:`harness.snapshot`), each with its env step, the buffer's
    size after the refill and the snapshot's precision.
    """

    status: str = "running"
    reason: str | None = None
    stop_step: int | None = None
    added: int = 0
    null_checked: bool = False
    train_time: float = 0.0
    test_time: float = 0.0
    refill_steps: int = 0
    inexact_resumes: int = 0
    snapshot_resumes: list[dict[str, Any]] = field(default_factory=list)
    last_test: dict[str, Any] = field(default_factory=dict)
    last_stats: dict[str, float | None] | None = None
    best: dict[str, Any] = field(default_factory=fresh_best)

    @property
    def running(self) -> bool:
        return self.status == "running"

    def to_checkpoint(self) -> dict[str, Any]:
        """The keys a checkpoint stores for the run (with its RNG states and chunks)."""
        return {
            "status": self.status,
            "reason": self.reason,
            "stop_step": self.stop_step,
            "added": self.added,
            "null_checked": self.null_checked,
            "times": {"train": self.train_time, "test": self.test_time},
            "refill_steps": self.refill_steps,
            "inexact_resumes": self.inexact_resumes,
            "snapshot_resumes": self.snapshot_resumes,
            "last_test": self.last_test,
            "last_stats": self.last_stats,
            "best": self.best,
        }

    @classmethod
    def from_checkpoint(cls, saved: dict[str, Any]) -> RunState:
        return cls(
            status=saved["status"],
            reason=saved["reason"],
            stop_step=saved["stop_step"],
            added=saved["added"],
            null_checked=saved["null_checked"],
            train_time=saved["times"]["train"],
            test_time=saved["times"]["test"],
            refill_steps=saved["refill_steps"],
            inexact_resumes=saved.get("inexact_resumes", 0),
            snapshot_resumes=list(saved.get("snapshot_resumes", [])),
            last_test=saved["last_test"],
            last_stats=saved["last_stats"],
            best=saved["best"],
        )
