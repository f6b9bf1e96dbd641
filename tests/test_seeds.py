"""Independent seeds: each run's minibatches come from its own generator, kept across resume.

Tianshou's ``ReplayBuffer`` samples indices with its own ``RandomState`` (seed 42 unless
told), which ``np.random.seed`` does not touch. These tests watch that generator from outside
the harness: a wrapper script patches ``ReplayBuffer.sample_indices`` to log the first indices
of every minibatch it returns, then runs the CLI.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from tianshou.data import Batch

from harness.checkpoint import FAULT_ENV
from tests.helpers import ROOT, TINY

RECORDER = """
import sys
from tianshou.data import ReplayBuffer

log = open(sys.argv[1], "a")
sample_indices = ReplayBuffer.sample_indices

def recorded(self, batch_size):
    idx = sample_indices(self, batch_size)
    if batch_size:  # 0 lists every index (buffer copies on resume); it draws nothing
        log.write(" ".join(map(str, idx[:6])) + "\\n")
        log.flush()
    return idx

ReplayBuffer.sample_indices = recorded
import mujoco_sac
sys.exit(mujoco_sac.main(sys.argv[2:]))
"""

LONG = [*TINY, "--total-steps", "800"]  # updates at env steps 201..800 (600 minibatches)


def _recorded(tmp: Path, log: str, *args: str, env: dict | None = None) -> tuple[int, list[str]]:
    """Run the CLI under the recorder; (return code, one line per sampled minibatch)."""
    path = tmp / log
    full_env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3", **(env or {})}
    proc = subprocess.run(
        [sys.executable, "-c", RECORDER, str(path), *LONG, "--logdir", str(tmp), *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env=full_env,
    )
    lines = path.read_text().splitlines() if path.exists() else []
    return proc.returncode, lines


@pytest.fixture(scope="module")
def seed0(tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    tmp = tmp_path_factory.mktemp("seed0")
    rc, lines = _recorded(tmp, "a.log", "--seed", "0")
    assert rc == 0
    assert len(lines) == 600
    return lines


def test_seeds_draw_different_minibatches(seed0: list[str], tmp_path: Path) -> None:
    rc, other = _recorded(tmp_path, "b.log", "--seed", "1")
    assert rc == 0 and len(other) == len(seed0)
    same = sum(a == b for a, b in zip(seed0, other, strict=True))
    assert same == 0, f"{same} of {len(other)} minibatches equal across seeds"


def test_same_seed_same_minibatches_across_kill_and_resume(
    seed0: list[str], tmp_path: Path
) -> None:
    # Checkpoints at 200 (after the warm-up), 400, 600: die while writing the one at 600.
    rc, before = _recorded(tmp_path, "c.log", "--seed", "0", env={FAULT_ENV: "3"})
    assert rc == -signal.SIGKILL
    assert before == seed0[: len(before)] and len(before) == 400
    rc, after = _recorded(tmp_path, "d.log", "--seed", "0", "--resume")
    assert rc == 0
    # Resumed from the checkpoint at env step 400: update 200 onwards, same generator state.
    assert after == seed0[200:]


def test_refill_after_resume_samples_from_pi(tmp_path: Path) -> None:
    """With ``--no-checkpoint-buffer`` the refilled transitions are draws from pi, not the
    deterministic evaluation action (the policy's mean) that it takes outside a training step.
    """
    from harness.config import parse_command
    from harness.engine import Engine
    from harness.runfiles import prepare

    args = [*LONG, "--no-checkpoint-buffer", "--logdir", str(tmp_path)]
    env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3", FAULT_ENV: "3"}
    proc = subprocess.run(
        [sys.executable, str(ROOT / "mujoco_sac.py"), *args], cwd=ROOT, env=env, timeout=300
    )
    assert proc.returncode == -signal.SIGKILL
    command = parse_command([*args, "--resume"])
    cfg = command.config
    state = prepare(cfg, command.seeds, Engine.ENGINE)
    assert isinstance(state, dict)
    engine = Engine(cfg, command.seeds)
    engine.resume(state)
    (member,) = engine.members
    run, policy = member.run, member.policy
    n = len(run.buffer)
    assert n == run.state.refill_steps == 200
    obs, act = run.buffer.obs[:n], run.buffer.act[:n]
    policy.load_state_dict(engine.group.member_policy_state_dict(0))
    with torch.no_grad():
        mean_act = policy(Batch(obs=obs, info=None)).act.numpy()
    assert not policy.is_within_training_step  # so the call above took the mean
    close = np.isclose(act, mean_act, atol=1e-3).all(axis=1)
    assert close.mean() < 0.05, f"{close.mean():.0%} of refilled actions are the mean action"
