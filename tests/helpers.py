"""Shared helpers for the tests: the CLI in a subprocess with tiny settings, Hopper fixtures."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
TINY = [
    "--task", "Hopper-v4",
    "--total-steps", "600",
    "--start-steps", "200",
    "--epoch-steps", "200",
    "--test-episodes", "2",
    "--batch-size", "32",
    "--buffer-size", "5000",
    "--hidden-sizes", "16", "16",
    "--threads", "1",
]  # fmt: skip
TINY_CONFIG: dict = dict(
    task="Hopper-v4",
    total_steps=600,
    start_steps=200,
    epoch_steps=200,
    test_episodes=2,
    batch_size=32,
    buffer_size=5000,
    hidden_sizes=[16, 16],
    threads=1,
    device="cpu",
)
"""``TINY`` as ``harness.config.Config`` fields."""


EPS32 = 2.0**-23
"""float32's machine epsilon."""
ULPS_PER_UPDATE = 64
"""Relative float32 rounding one SAC update may add (``tests/test_update.py`` explains)."""


def tolerance(n_updates: int) -> float:
    """Relative (and absolute, for values near 0) float32 rounding allowed between the engine
    and the reference path after ``n_updates`` updates: ``n * 64 * eps32`` (3.8e-4 at 50)."""
    return n_updates * ULPS_PER_UPDATE * EPS32


def run_cli(
    *args: str, timeout: float = 300, env: dict | None = None
) -> subprocess.CompletedProcess:
    """Run the CLI from the repository root; returns the completed process (text output)."""
    full_env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3", **(env or {})}
    return subprocess.run(
        [sys.executable, str(ROOT / "mujoco_sac.py"), *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=full_env,
    )


def run_python(code: str) -> None:
    """Run ``code`` in a fresh interpreter from the repository root; it must print ``ok``."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "TF_CPP_MIN_LOG_LEVEL": "3"}
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, env=env
    )
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr[-2000:]


def read_progress(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def without_time(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]


def hopper_envs() -> Any:
    """One-thread torch and a Hopper-v4 ``EnvBundle`` (seed 0, one test env) for unit tests."""
    import torch

    from harness.envs import make_envs

    torch.set_num_threads(1)
    torch.distributions.Distribution.set_default_validate_args(False)
    return make_envs("Hopper-v4", 0, 1, True)


def random_replay(envs: Any, n: int = 1500) -> Any:
    """``n`` uniform-random transitions (with episode ends) in a fresh ``ReplayBuffer``."""
    import torch
    from tianshou.data import Collector, ReplayBuffer

    from harness.config import Config
    from harness.policy import build_algorithm
    from harness.seeding import seed_everything

    seed_everything(0)
    buffer = ReplayBuffer(5000)
    algo = build_algorithm(Config(hidden_sizes=[16, 16]), envs, torch.device("cpu"))
    collector = Collector(algo, envs.train, buffer)
    collector.reset()
    collector.collect(n_step=n, random=True)
    assert buffer.terminated[: len(buffer)].any()
    return buffer


def train_updates(algo: Any, buffer: Any, n: int, seed: int = 123) -> Any:
    """``n`` updates of ``algo`` from a private copy of ``buffer`` (its sampler state
    included) after ``torch.manual_seed(seed)``; the per-update loss statistics (n x 5)."""
    import copy

    import numpy as np
    import torch
    from tianshou.utils.torch_utils import policy_within_training_step

    buffer = copy.deepcopy(buffer)
    torch.manual_seed(seed)
    rows = []
    with policy_within_training_step(algo.policy):
        for _ in range(n):
            s = algo.update(buffer, 256)
            rows.append([s.actor_loss, s.critic1_loss, s.critic2_loss, s.alpha, s.alpha_loss or 0])
    return np.array(rows, dtype=np.float64)
