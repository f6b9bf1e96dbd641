"""Lean collection: one transition at a time into a member's Tianshou ``ReplayBuffer``.

:class:`StepCollector` does, for a vector env of one environment, what Tianshou's
``Collector.collect(n_step=...)`` does per env step, in the same order and with the same
arrays, without building a ``Batch`` per step:

* the action: the policy's output ``act`` (stored) and ``policy.map_action(act)`` (sent to the
  env); in the warm-up (``random=True``) a uniform draw of the env's action space (sent) and
  ``policy.map_action_inverse`` of it (stored), as Tianshou's ``_compute_action_policy_hidden``;
* the step: ``env.step(act_normalized, ready_env_ids)``, ``done = terminated | truncated``;
* storing: :func:`harness.tianshou_compat.reserve_slot` (Tianshou's own bookkeeping of the
  insertion index, size, episode return, length and start), then the values written in place
  into the buffer's arrays: ``obs``, ``act``, ``rew``, ``terminated``, ``truncated``, ``done``,
  ``obs_next`` and every ``info`` entry (EnvPool's dict of arrays or gymnasium's per-env
  dicts). The first transition, and any whose ``info`` keys the buffer has not allocated, go
  through ``buffer.add`` itself, which allocates the arrays with Tianshou's dtypes;
* episode ends: the env is reset (``env.reset(env_id=...)``), the episode's return and
  length (``len(buffer.get_buffer_indices(start, stop))``, as the collector measures it) are
  kept for the step's :class:`CollectStats`, and the reset observation becomes the next one.

``tests/test_collect.py`` feeds the same actions to Tianshou's ``Collector`` and to this one and
finds the same buffer (every key), the same episode returns and lengths and the same next
observation, for EnvPool and gymnasium envs.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from copy import copy
from typing import Any

import numpy as np
from tianshou.data import Batch, ReplayBuffer
from tianshou.data.collector import CollectStats

from harness import tianshou_compat as compat


class StepCollector:
    """Step ``env`` (a Tianshou vector env or an EnvPool env of one environment) with a
    ``policy``'s action mapping and store each transition into ``buffer`` (see the module
    docstring). Tianshou's ``Collector`` takes a plain ``ReplayBuffer`` for one env only; so
    does this one.

    The counters ``collect_step``, ``collect_episode`` and ``collect_time`` are those of
    Tianshou's ``Collector`` (the trainer's ``info/`` scalars read them).
    """

    def __init__(self, policy: Any, env: Any, buffer: ReplayBuffer) -> None:
        if len(env) != 1:
            raise ValueError(f"a StepCollector steps one env, not {len(env)}")
        self.policy = policy
        self.env = env
        self.buffer = buffer
        self.ids = np.arange(1)
        self.obs: np.ndarray | None = None
        self.returns: list[float] = []
        self.lens: list[int] = []
        self.last_time = 0.0
        self.reset_stat()

    def reset_stat(self) -> None:
        self.collect_step, self.collect_episode, self.collect_time = 0, 0, 0.0

    def reset(self, reset_buffer: bool = True) -> None:
        """Reset the env (and the buffer and counters), as ``Collector.reset``."""
        self.obs = self.env.reset()[0]
        if reset_buffer:
            self.buffer.reset()
        self.reset_stat()

    def random_action(self) -> tuple[np.ndarray, np.ndarray]:
        """(stored, sent) actions ``[1, A]`` of a uniform-random step (Tianshou's warm-up)."""
        spaces = self.env.action_space
        space = spaces[0] if isinstance(spaces, list) else spaces  # EnvPool: one space
        sent = np.array([space.sample()])
        return self.policy.map_action_inverse(sent), sent

    def step(self, act: np.ndarray | None = None) -> None:
        """One env step with the policy-space action ``act`` ``[1, A]`` (``None``: a
        uniform-random one), stored in the buffer (an ended episode's env is reset)."""
        t = time.time()
        if act is None:
            act, sent = self.random_action()
        else:
            sent = self.policy.map_action(act)
        obs_next, rew, terminated, truncated, info = self.env.step(sent, self.ids)
        info = _index(info, 0) if isinstance(info, Mapping) else info[0]  # EnvPool: dict
        done = bool(terminated[0] or truncated[0])
        transition = {
            "obs": self.obs[0],
            "act": act[0],
            "obs_next": obs_next[0],
            "rew": rew[0],
            "terminated": terminated[0],
            "truncated": truncated[0],
            "done": done,
            "info": info,
        }
        self._store(transition)
        self.obs = copy(obs_next)
        self.collect_step += 1
        if done:
            self.obs[0] = self.env.reset(env_id=self.ids)[0][0]
            self.collect_episode += 1
        self.last_time = time.time() - t
        self.collect_time += self.last_time

    def replay(self, warmup: int, space: Any) -> bool:
        """Re-simulate the env through the buffer's transitions, from the env's first reset
        (an exact resume, ``docs/checkpoints.md#resume``); whether the env now stands where
        the last stored transition left it.

        The sent actions are the warm-up's uniform draws again for the first ``warmup`` steps
        (``space``: the action space seeded as at creation) and ``policy.map_action`` of the
        stored actions after them (float32, as the policy gave them; the buffer's dtype,
        that of the first warm-up action, holds them exactly), as :meth:`step` sent them.
        Every step's observations, reward and flags must equal the stored ones, so a buffer
        that does not begin at the env's first reset fails at its first step; it must save
        ``obs_next``. On success the buffer's episode bookkeeping is that of the uninterrupted
        run; on failure the env stands anywhere and must be reset."""
        buf, n = self.buffer, len(self.buffer)
        if n == 0 or compat.insertion_index(buf) != n % buf.maxsize:
            return False
        if not compat.saves_obs_next(buf) or warmup > n:
            return False
        self.obs = self.env.reset()[0]
        ep_return, ep_len, ep_start = 0.0, 0, 0
        for i in range(n):
            if i < warmup:
                sent = np.array([space.sample()])
            else:
                sent = self.policy.map_action(buf.act[i : i + 1].astype(np.float32))
            obs_next, rew, terminated, truncated, _ = self.env.step(sent, self.ids)
            done = bool(terminated[0] or truncated[0])
            same = (
                np.array_equal(self.obs[0], buf.obs[i])
                and np.array_equal(obs_next[0], buf.obs_next[i])
                and rew[0] == buf.rew[i]
                and (bool(terminated[0]), done) == (bool(buf.terminated[i]), bool(buf.done[i]))
            )
            if not same:
                return False
            ep_return, ep_len = ep_return + rew[0], ep_len + 1
            self.obs = copy(obs_next)
            if done:
                self.obs[0] = self.env.reset(env_id=self.ids)[0][0]
                ep_return, ep_len, ep_start = 0.0, 0, (i + 1) % buf.maxsize
        compat.set_episode_bookkeeping(buf, ep_return, ep_len, ep_start)
        return True

    def collect_random(self, n_step: int) -> None:
        """``n_step`` uniform-random steps (the warm-up)."""
        for _ in range(n_step):
            self.step(None)

    def _store(self, values: dict[str, Any]) -> None:
        """One transition: Tianshou's bookkeeping, then in-place writes (``buffer.add``
        itself while the arrays of some key are not allocated)."""
        buf, meta = self.buffer, compat.stored(self.buffer)
        self.returns, self.lens = [], []
        if not _allocated(meta, values["info"]):
            batch = Batch(
                obs=values["obs"][None],
                act=values["act"][None],
                policy=Batch(),
                obs_next=values["obs_next"][None],
                rew=np.array([values["rew"]]),
                terminated=np.array([values["terminated"]]),
                truncated=np.array([values["truncated"]]),
                done=np.array([values["done"]]),
                info=np.array([values["info"]], dtype=object),
            )
            idx, ep_return, _, start = (int(x[0]) for x in buf.add(batch, buffer_ids=[0]))
        else:
            idx, ep_return, _, start = compat.reserve_slot(buf, values["rew"], values["done"])
            for key, value in values.items():
                if key == "info":
                    _write_info(meta.info, idx, value)
                elif key != "obs_next" or compat.saves_obs_next(buf):
                    meta[key][idx] = value
        if values["done"]:
            self.returns.append(float(ep_return))
            self.lens.append(len(buf.get_buffer_indices(int(start), idx + 1)))

    def stats(self) -> CollectStats:
        """The last step's statistics, as Tianshou's ``Collector.collect(n_step=1)`` returns
        them."""
        returns, lens = np.array(self.returns, dtype=float), np.array(self.lens, dtype=int)
        stats = CollectStats.with_autogenerated_stats(
            returns, lens, n_collected_episodes=len(self.returns), n_collected_steps=1
        )
        stats.set_collect_time(max(self.last_time, 1e-9), update_collect_speed=True)
        return stats


def _index(info: Mapping[str, Any], i: int) -> dict[str, Any]:
    """Env ``i``'s entries of EnvPool's dict of arrays (nested dicts too)."""
    return {k: _index(v, i) if isinstance(v, Mapping) else v[i] for k, v in info.items()}


def _allocated(meta: Batch, info: Mapping[str, Any]) -> bool:
    """Whether the buffer holds arrays for every key of a transition with ``info``."""
    return "info" in meta.get_keys() and _has_keys(meta.info, info)


def _has_keys(stored: Any, info: Mapping[str, Any]) -> bool:
    if not isinstance(stored, Batch):
        return False
    keys = stored.get_keys()
    for key, value in info.items():
        if key not in keys or (isinstance(value, Mapping) and not _has_keys(stored[key], value)):
            return False
    return True


def _write_info(stored: Batch, idx: int, info: Mapping[str, Any]) -> None:
    for key, value in info.items():
        if isinstance(value, Mapping):
            _write_info(stored[key], idx, value)
        else:
            stored[key][idx] = value
