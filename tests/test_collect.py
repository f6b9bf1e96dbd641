"""Lean collection (``harness.collect.StepCollector``) against Tianshou's ``Collector``.

Both are fed the same actions -- a uniform-random warm-up from the same seeded action space,
then the same policy-space actions -- on envs built with the same seed; they must store the
same transitions (every key of the buffer, ``info`` included, same dtypes), count the same
episodes with the same returns and lengths, and leave the same next observation. Episodes
end by termination (Hopper falls) and by truncation (a short time limit).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from tianshou.data import Batch, Collector, ReplayBuffer

from harness import tianshou_compat as compat
from harness.collect import StepCollector
from harness.config import Config
from harness.envs import envpool_available, make_envs, seed_action_spaces
from harness.policy import build_algorithm
from harness.seeding import seed_everything

STEPS, WARMUP = 700, 300


class FedPolicy(torch.nn.Module):
    """What Tianshou's collector calls: it returns :attr:`action` and maps actions with the
    harness policy (scaling, bounding; the inverse for the random warm-up)."""

    def __init__(self, policy: Any) -> None:
        super().__init__()
        self.__dict__["member"] = policy  # not a submodule
        self.action: np.ndarray | None = None

    def forward(self, batch: Any, state: Any = None, **kwargs: Any) -> Batch:
        assert self.action is not None
        act, self.action = self.action, None
        return Batch(act=act, state=None)

    def map_action(self, act: Any) -> np.ndarray:
        return self.member.map_action(act)

    def map_action_inverse(self, act: Any) -> np.ndarray:
        return self.member.map_action_inverse(act)


def leaves(batch: Batch, prefix: str = "") -> dict[str, np.ndarray]:
    """Every array of a (nested) Batch by its dotted key."""
    out: dict[str, np.ndarray] = {}
    for key in batch.get_keys():
        value = batch[key]
        if isinstance(value, Batch):
            out.update(leaves(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out


def short_limit(task: str, backend: str, seed: int) -> Any:
    """A one-env training env of ``task`` whose episodes are cut at 40 steps."""
    if backend == "envpool":
        import envpool

        return envpool.make_gymnasium(task, num_envs=1, seed=seed, max_episode_steps=40)
    from tianshou.env import DummyVectorEnv

    envs = DummyVectorEnv([lambda: gym.make(task, max_episode_steps=40)])
    envs.seed(seed)
    return envs


def run_both(backend: str, truncate: bool) -> tuple[Any, Any, Any, Any]:
    """Tianshou's collector and the step collector, each on its own env and buffer of the
    same seed, fed the same actions; (collector, its stats, step collector, its stats)."""
    cfg = Config(task="Hopper-v4", dist="beta_omt", hidden_sizes=[8], envpool=backend == "envpool")
    results = []
    for lean in (False, True):
        seed_everything(0)
        envs = make_envs(cfg.task, 0, 1, cfg.envpool)
        if truncate:
            envs.train = short_limit(cfg.task, envs.backend, 0)
            seed_action_spaces(envs.train, 0)
        assert envs.backend == backend
        algo = build_algorithm(cfg, envs, torch.device("cpu"))
        buffer = ReplayBuffer(500)  # smaller than the run: the ring wraps
        feed = FedPolicy(algo.policy)
        actions = np.random.default_rng(1).uniform(-1, 1, size=(STEPS, 1, 3))
        stats: list[tuple[int, list[float], list[int]]] = []
        if lean:
            collector: Any = StepCollector(algo.policy, envs.train, buffer)
            collector.reset()
            collector.collect_random(WARMUP)
            for act in actions:
                collector.step(act)
                s = collector.stats()
                stats.append((s.n_collected_episodes, list(s.returns), list(s.lens)))
        else:
            collector = Collector(feed, envs.train, buffer)
            collector.reset()
            collector.collect(n_step=WARMUP, random=True)
            for act in actions:
                feed.action = act
                s = collector.collect(n_step=1)
                stats.append((s.n_collected_episodes, list(s.returns), list(s.lens)))
        results += [collector, stats]
    return tuple(results)  # type: ignore[return-value]


BACKENDS = ["gymnasium"] + (["envpool"] if envpool_available() else [])


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("truncate", [False, True], ids=["terminated", "truncated"])
def test_step_collector_stores_what_tianshou_stores(backend: str, truncate: bool) -> None:
    ref, ref_stats, lean, lean_stats = run_both(backend, truncate)
    assert lean_stats == ref_stats
    episodes = sum(n for n, _, _ in ref_stats)
    assert episodes >= 5  # episode ends were exercised
    assert (lean.collect_step, lean.collect_episode) == (ref.collect_step, ref.collect_episode)
    a, b = ref.buffer, lean.buffer
    assert (len(a), compat.insertion_index(a)) == (len(b), compat.insertion_index(b))
    assert compat.episode_bookkeeping(a) == compat.episode_bookkeeping(b)
    ref_arrays, lean_arrays = leaves(compat.stored(a)), leaves(compat.stored(b))
    assert list(ref_arrays) == list(lean_arrays)  # same keys, same order
    for key, value in ref_arrays.items():
        assert lean_arrays[key].dtype == value.dtype, key
        np.testing.assert_array_equal(lean_arrays[key], value, err_msg=key)
    np.testing.assert_array_equal(lean.obs, compat.next_observation(ref))
    if truncate:
        assert a.truncated.any()
    assert a.terminated.any() or truncate


def test_step_collector_refuses_several_envs() -> None:
    from tianshou.env import DummyVectorEnv

    envs = DummyVectorEnv([lambda: gym.make("Pendulum-v1") for _ in range(2)])
    with pytest.raises(ValueError, match="one env"):
        StepCollector(None, envs, ReplayBuffer(10))


def lean_run(backend: str, size: int, steps: int) -> tuple[Any, StepCollector, np.ndarray]:
    """The algorithm, and a step collector after ``WARMUP`` uniform steps and ``steps``
    float32 policy-space actions (as the engine's sampler gives) into a buffer of ``size``,
    on a training env of seed 0 whose episodes are cut at 40 steps; and the actions."""
    cfg = Config(task="Hopper-v4", dist="beta_omt", hidden_sizes=[8], envpool=backend == "envpool")
    seed_everything(0)
    envs = make_envs(cfg.task, 0, 1, cfg.envpool)
    train = short_limit(cfg.task, envs.backend, 0)
    seed_action_spaces(train, 0)
    algo = build_algorithm(cfg, envs, torch.device("cpu"))
    actions = np.random.default_rng(1).uniform(0, 1, size=(steps + 1, 1, 3)).astype(np.float32)
    collector = StepCollector(algo.policy, train, ReplayBuffer(size))
    collector.reset()
    collector.collect_random(WARMUP)
    for act in actions[:-1]:
        collector.step(act)
    return algo, collector, actions[-1]


@pytest.mark.parametrize("backend", BACKENDS)
def test_replay_puts_a_fresh_env_where_the_buffer_left_it(backend: str) -> None:
    """A fresh env of the same seed, replayed through the buffer (the exact resume), stands
    where the collecting env stands: same next observation and episode bookkeeping, and the
    next step stores the same transition. A buffer that has wrapped, or one action changed,
    cannot be replayed."""
    from harness.envs import action_spaces, warmup_space

    algo, done, last = lean_run(backend, 1000, 400)
    fresh = short_limit("Hopper-v4", backend, 0)
    buffer = done.buffer
    bookkeeping = compat.episode_bookkeeping(buffer)
    compat.set_episode_bookkeeping(buffer, 0.0, 0, 0)  # as a buffer rebuilt from chunks
    again = StepCollector(algo.policy, fresh, buffer)
    space = warmup_space(action_spaces(done.env)[0], 0)  # drawn from since its seeding
    assert again.replay(WARMUP, space)
    assert buffer.truncated.any() and buffer.terminated.any()  # both episode ends replayed
    np.testing.assert_array_equal(again.obs, done.obs)
    assert compat.episode_bookkeeping(buffer) == bookkeeping
    twin = ReplayBuffer(1000)
    twin.update(buffer)
    compat.set_episode_bookkeeping(twin, *bookkeeping)
    again.buffer = twin
    done.step(last)
    again.step(last)
    n = WARMUP + 400  # the new transition's slot
    for key in ("obs", "act", "rew", "obs_next", "terminated", "truncated"):
        np.testing.assert_array_equal(getattr(twin, key)[n], getattr(buffer, key)[n], err_msg=key)
    np.testing.assert_array_equal(again.obs, done.obs)

    _, wrapped, _ = lean_run(backend, 500, 400)  # 700 transitions in 500 slots
    assert not StepCollector(
        algo.policy, short_limit("Hopper-v4", backend, 0), wrapped.buffer
    ).replay(WARMUP, warmup_space(space, 0))
    buffer.act[WARMUP + 10] += 1e-3
    assert not StepCollector(algo.policy, short_limit("Hopper-v4", backend, 0), buffer).replay(
        WARMUP, warmup_space(space, 0)
    )
