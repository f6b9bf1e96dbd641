"""Training and test environments: EnvPool when installed, gymnasium otherwise.

One training environment (1 update per step, Table 3) and ``min(test_episodes, 10)`` test
environments. Seeds: training envs get ``seed``, test envs ``seed + 1`` (so test episodes
never replay training episodes); both are fixed at creation, so one ``--seed`` determines them.
"""

from __future__ import annotations

import copy
import os
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np


@dataclass
class EnvBundle:
    """The training and test vector environments with the spaces the networks need."""

    train: Any
    test: Any
    observation_space: gym.spaces.Box
    action_space: gym.spaces.Box
    backend: str


def envpool_available() -> bool:
    """Whether EnvPool can be imported."""
    try:
        import envpool  # noqa: F401
    except ImportError:
        return False
    return True


def _gym_envs(task: str, n: int, seed: int) -> Any:
    from tianshou.env import DummyVectorEnv

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        envs = DummyVectorEnv([lambda: gym.make(task) for _ in range(n)])
    envs.seed(seed)
    return envs


def _envpool_envs(task: str, n: int, seed: int) -> Any:
    import envpool

    return envpool.make_gymnasium(task, num_envs=n, seed=seed)


def make_envs(task: str, seed: int, test_envs: int, use_envpool: bool = True) -> EnvBundle:
    """Build the seeded training (1 env) and test (``test_envs``) environments."""
    backend = "envpool" if use_envpool and envpool_available() else "gymnasium"
    make = _envpool_envs if backend == "envpool" else _gym_envs
    train, test = make(task, 1, seed), make(task, test_envs, seed + 1)
    seed_action_spaces(train, seed)
    return EnvBundle(train, test, *probe_spaces(task), backend)


def probe_spaces(task: str) -> tuple[gym.Space, gym.Space]:
    """The (observation, action) spaces of ``task``, from one gymnasium env made and closed."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        probe = gym.make(task)
    spaces = probe.observation_space, probe.action_space
    probe.close()
    return spaces


def spaces_only(task: str) -> EnvBundle:
    """An :class:`EnvBundle` with the spaces of ``task`` and no environments (to build the
    networks of a saved run without simulating)."""
    return EnvBundle(None, None, *probe_spaces(task), "none")


def action_spaces(envs: Any) -> list[Any]:
    """The action space(s) of a vector env, which Tianshou samples the warm-up from."""
    spaces = envs.action_space
    return list(spaces) if isinstance(spaces, list) else [spaces]


def seed_action_spaces(envs: Any, seed: int) -> None:
    """Seed the action space(s) Tianshou samples the uniform-random warm-up from."""
    for i, space in enumerate(action_spaces(envs)):
        space.seed(seed + i)


def warmup_space(space: Any, seed: int) -> Any:
    """A copy of a training env's action ``space`` as :func:`seed_action_spaces` left it
    (one env: ``seed + 0``), whatever ``space`` has drawn since: the warm-up's draws again."""
    fresh = copy.deepcopy(space)
    fresh.seed(seed)
    return fresh


def rewind_test_envs(envs: Any, episodes: int, evaluations: int) -> bool:
    """Reset the test ``envs`` as ``evaluations`` evaluations of ``episodes`` episodes reset
    them (an exact resume, ``docs/checkpoints.md#resume``); whether that is exact.

    An environment draws from its generator only when reset, and an evaluation resets each
    env three times when it runs one episode on each: the engine's ``collector.reset``, the
    reset after the episode ends (Tianshou's ``Collector`` drops an env only once it is done)
    and the collector's ``reset_env`` after ``collect(n_episode=...)``. With more episodes
    than envs, which env runs more depends on the policy: nothing is reset."""
    if episodes != len(envs):
        return False
    ids = np.arange(len(envs))
    for _ in range(evaluations):
        envs.reset()
        envs.reset(env_id=ids)
        envs.reset()
    return True


MUJOCO_LOG = "MUJOCO_LOG.TXT"
"""The file MuJoCo appends its warnings to, in the working directory."""


@contextmanager
def mujoco_log_into(run_dir: str) -> Iterator[None]:
    """Move what MuJoCo writes to ``MUJOCO_LOG.TXT`` in the working directory meanwhile (Ant's
    deprecation warning, say) into ``{run_dir}/mujoco_log.txt``, leaving the working
    directory as it was."""
    before = os.path.getsize(MUJOCO_LOG) if os.path.exists(MUJOCO_LOG) else None
    try:
        yield
    finally:
        if os.path.exists(MUJOCO_LOG) and os.path.getsize(MUJOCO_LOG) > (before or 0):
            with open(MUJOCO_LOG, "rb") as fh:
                fh.seek(before or 0)
                new = fh.read()
            with open(os.path.join(run_dir, "mujoco_log.txt"), "ab") as out:
                out.write(new)
            if before is None:
                os.unlink(MUJOCO_LOG)
            else:
                os.truncate(MUJOCO_LOG, before)
