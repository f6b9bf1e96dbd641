"""Every use of a name Tianshou keeps private, in one place.

The harness reads and writes a few of Tianshou 2.0.1's private attributes: the replay buffer's
insertion index, arrays, sampler and episode bookkeeping; the optimiser wrappers' inner
``torch.optim`` objects; ``AutoAlpha``'s ``log_alpha``, target entropy and optimiser; the
off-policy trainer's counters and two of its hooks. They may change in any release, so this
module is the only one that touches them, and it refuses any other Tianshou version at import
(:class:`TianshouVersionError`, one line, exit code 2 from the entry points).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

import tianshou
import torch
from tianshou.algorithm import SAC
from tianshou.algorithm.modelfree.sac import AutoAlpha
from tianshou.data import Batch, ReplayBuffer, VectorReplayBuffer
from tianshou.trainer import OffPolicyTrainer

from harness.exits import TianshouVersionError
from harness.runstate import Counters

TIANSHOU_VERSION = "2.0.1"
"""The release whose private names this module was written against."""


if tianshou.__version__ != TIANSHOU_VERSION:
    raise TianshouVersionError(
        f"tianshou {tianshou.__version__} is installed; the harness needs tianshou=="
        f"{TIANSHOU_VERSION} (pip install -r requirements.txt)"
    )


# ----------------------------------------------------------------------------- replay buffer


def insertion_index(buffer: ReplayBuffer) -> int:
    """Where ``buffer`` writes its next transition."""
    return int(buffer._insertion_idx)


def stored(buffer: ReplayBuffer) -> Batch:
    """The ``Batch`` of ``buffer``'s arrays (all ``maxsize`` slots, written or not)."""
    return buffer._meta


def saves_obs_next(buffer: ReplayBuffer) -> bool:
    """Whether ``buffer`` stores ``obs_next`` (else s' is the next slot's ``obs``)."""
    return bool(buffer._save_obs_next)


def sampler_state(buffer: ReplayBuffer) -> dict[str, Any]:
    """The state of ``buffer``'s index sampler (its ``numpy`` ``RandomState``)."""
    return buffer._random_state.get_state()


def set_sampler_state(buffer: ReplayBuffer, state: Any) -> None:
    buffer._random_state.set_state(state)


def reserve_slot(buffer: ReplayBuffer, rew: float, done: bool) -> tuple[int, float, int, int]:
    """Tianshou's bookkeeping of one ``add``: the slot to write, the episode's return and
    length so far and its start (the values written afterwards in place)."""
    return buffer._update_state_pre_add(rew, done)


def set_size(buffer: ReplayBuffer, size: int) -> None:
    """Mark the first ``size`` slots of ``buffer`` (filled by ``set_batch``) as stored."""
    buffer._size = size


def cut_episode(buffer: ReplayBuffer) -> None:
    """End the episode in flight: its last transition truncated, the next one a new start."""
    if len(buffer) == 0:
        return
    last = (buffer._insertion_idx - 1) % buffer.maxsize
    buffer.truncated[last] = True
    buffer.done[last] = True
    buffer._ep_return, buffer._ep_len = 0.0, 0
    buffer._ep_start_idx = buffer._insertion_idx


def set_episode_bookkeeping(
    buffer: ReplayBuffer, ep_return: float, ep_len: int, start: int
) -> None:
    """Set the episode in flight's return and length so far and its first slot (Tianshou
    keeps them across ``add`` calls; a buffer rebuilt from chunks starts without them)."""
    buffer._ep_return, buffer._ep_len, buffer._ep_start_idx = ep_return, ep_len, start


def episode_bookkeeping(buffer: ReplayBuffer) -> tuple[float, int, int]:
    """The episode in flight: its return and length so far and its first slot."""
    return float(buffer._ep_return), int(buffer._ep_len), int(buffer._ep_start_idx)


def next_observation(collector: Any) -> Any:
    """The observation a Tianshou ``Collector`` acts on next."""
    return collector._pre_collect_obs_RO


OPTIMIZERS_KEY = "_optimizers"
"""The key of the optimisers' states in ``Algorithm.state_dict()``."""


class LazyVectorBuffer(VectorReplayBuffer):
    """Tianshou's ``VectorReplayBuffer`` without the eager numba compilation of its index
    helpers at construction (numba compiles them on first use)."""

    def _compile(self) -> None:
        return None


class LazyCompile:
    """A mixin for a Tianshou ``Policy``: its ``__init__`` numba-compiles the return helpers
    eagerly (seconds per process); numba compiles them on their first use instead."""

    @staticmethod
    def _compile() -> None:
        return None


# ----------------------------------------------------------------------------- optimisers, alpha


def torch_optimizer(wrapper: Any) -> torch.optim.Optimizer:
    """The ``torch.optim`` object inside an ``Algorithm.Optimizer`` wrapper or ``AutoAlpha``."""
    return wrapper._optim


def torch_optimizers(algo: SAC) -> list[torch.optim.Optimizer]:
    """Every ``torch.optim`` object of ``algo``, in its order, an automatic alpha's last."""
    optims = [wrapper._optim for wrapper in algo._optimizers]
    if isinstance(algo.alpha, AutoAlpha):
        optims.append(algo.alpha._optim)
    return optims


def clips_gradients(wrapper: Any) -> bool:
    """Whether an ``Algorithm.Optimizer`` wrapper clips the gradient norm."""
    return wrapper._max_grad_norm is not None


def log_alpha(alpha: AutoAlpha) -> torch.nn.Parameter:
    return alpha._log_alpha


def target_entropy(alpha: AutoAlpha) -> float:
    return float(alpha._target_entropy)


def log_alpha_key(algo: SAC) -> str:
    """The state-dict key of ``algo``'s ``log_alpha`` (automatic alpha)."""
    names = {id(m): name for name, m in algo.named_modules()}
    return names[id(algo.alpha)] + "._log_alpha"


def alpha_optimizer_state(algo: SAC) -> dict[str, Any] | None:
    """The state dict of an automatic alpha's optimiser (``None`` for a fixed alpha)."""
    alpha = algo.alpha
    return alpha._optim.state_dict() if isinstance(alpha, AutoAlpha) else None


def load_alpha_optimizer_state(algo: SAC, state: dict[str, Any] | None) -> None:
    if state is not None:
        algo.alpha._optim.load_state_dict(state)


# ----------------------------------------------------------------------------- trainer


class CountedTrainer(OffPolicyTrainer):
    """Tianshou's off-policy trainer that starts at given :class:`Counters` and best, reports
    them, times its evaluations, checks each update's losses with ``check_losses(losses,
    env_step)`` (raising stops the run), logs the update statistics against the env step and
    shows ``eta(env_step)`` on its progress bar; training, collection and testing are
    Tianshou's."""

    eval_time = 0.0

    def __init__(
        self,
        algorithm: Any,
        params: Any,
        check_losses: Callable[[dict[str, Any], int], None] | None = None,
        eta: Callable[[int], str] | None = None,
    ) -> None:
        super().__init__(algorithm, params)
        self.check_losses = check_losses
        self.eta = eta

    def _create_epoch_pbar_data_dict(self, training_step_result: Any) -> dict[str, str]:
        """Tianshou's bar postfix, with ``ETA``: ``eta(env_step)``, the run's time left."""
        data = super()._create_epoch_pbar_data_dict(training_step_result)
        if self.eta is not None:
            data["ETA"] = self.eta(self._env_step)
        return data

    def start(self, counters: Counters, best: dict[str, Any]) -> None:
        self._env_step, self._epoch = counters.env_step, counters.epoch
        self._start_epoch = counters.epoch
        self._current_update_step = counters.update_step
        self._start_time = time.time()
        self._stop_fn_flag = False
        self._env_episode = 0
        self._best_score, self._best_reward = best["score"], best["reward"]
        self._best_reward_std, self._best_epoch = best["reward_std"], best["epoch"]

    @property
    def counters(self) -> Counters:
        return Counters(self._env_step, self._epoch, self._current_update_step)

    def best(self) -> dict[str, Any]:
        return {
            "score": self._best_score,
            "reward": self._best_reward,
            "reward_std": self._best_reward_std,
            "epoch": self._best_epoch,
        }

    def initial_test(self) -> Any:
        """The evaluation before training (it always sets the best)."""
        return self._test_step(force_update_best=True, log_msg_prefix="Initial test step")[0]

    def _test_step(self, *args: Any, **kwargs: Any) -> Any:
        t = time.time()
        try:
            return super()._test_step(*args, **kwargs)
        finally:
            self.eval_time += time.time() - t

    def _update_moving_avg_stats_and_log_update_data(self, update_stat: Any) -> None:
        losses = update_stat.get_loss_stats_dict()
        if self.check_losses is not None:
            self.check_losses(losses, self._env_step)
        update_stat.smoothed_loss = self._update_moving_avg_stats_and_get_averaged_data(losses)
        self._logger.log_update_data(asdict(update_stat), self._env_step)
