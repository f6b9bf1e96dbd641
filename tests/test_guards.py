"""The guards against silent wrong results, through the real command lines and processes:

* a run's settings are fixed once it starts (:mod:`harness.settings`): the sweep never skips
  or resumes a run made with other settings, ``--resume`` refuses another hyperparameter and
  accepts another ``--threads``;
* one writer per run directory (:mod:`harness.runlock`): a second process on a run that is
  training is refused (``evaluate.py`` reads only its ``policy_best.pt``, and says so), a
  ``kill -9`` leaves no stale lock, a group with a member held takes no lock and writes
  nothing, a second sweep is refused.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from harness.runlock import LOCK
from tests.helpers import ROOT, TINY, read_progress, run_cli

QUICK = [*TINY, "--dist", "beta_omt", "--seed", "0"]
SWEEP_FLAGS = TINY[2:]  # what the sweep passes after '--' (it sets --task itself)


def _sweep(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["bash", str(ROOT / "run_all.sh"), *args],
        cwd=ROOT,
        env={**os.environ, "PYTHON": sys.executable, "TF_CPP_MIN_LOG_LEVEL": "3"},
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _evaluate(run_dir: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(ROOT / "evaluate.py"), str(run_dir), "--episodes", "1", *args]
    env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3"}
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


def _run_dir(root: Path, seed: int = 0) -> Path:
    return root / "Hopper-v4" / "beta_omt" / f"seed_{seed}"


def _popen(*args: str) -> subprocess.Popen:
    env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3"}
    cmd = [sys.executable, str(ROOT / "mujoco_sac.py"), *args]
    return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True)


def _wait_for(path: Path, timeout: float = 120) -> None:
    end = time.time() + timeout
    while not path.exists():
        assert time.time() < end, f"{path} never appeared"
        time.sleep(0.1)


# -- settings ------------------------------------------------------------------------------
def test_quick_start_then_the_grid_is_refused_and_the_same_command_skipped(
    tmp_path: Path,
) -> None:
    root = tmp_path / "experiments"
    assert run_cli(*QUICK, "--logdir", str(root)).returncode == 0
    grid = ["--tasks", "Hopper-v4", "--dists", "beta_omt", "--logdir", str(root)]
    for extra in (["--dry-run"], []):
        proc = _sweep(*grid, *extra)
        assert proc.returncode == 2, proc.stdout + proc.stderr
        assert "  Hopper-v4/beta_omt/seed_0: " in proc.stderr
        assert "--start-steps 200 on disk, 10000 now" in proc.stderr
        assert "--total-steps 600 on disk, 1000000 now" in proc.stderr
        assert "--overwrite" in proc.stderr and "Traceback" not in proc.stderr
    assert sorted(p.name for p in (root / "Hopper-v4" / "beta_omt").iterdir()) == ["seed_0"]
    same = _sweep(*grid, "--seeds", "0", "--", *SWEEP_FLAGS)
    assert same.returncode == 0, same.stderr
    assert "1 already ended (skipped), 0 to resume, 0 new" in same.stdout


def test_resume_refuses_another_alpha_and_accepts_other_threads(tmp_path: Path) -> None:
    root = tmp_path / "runs"
    args = [*QUICK, "--logdir", str(root), "--keep-buffer"]
    first = run_cli(*args, "--total-steps", "400")
    assert first.returncode == 0, first.stderr
    config = _run_dir(root) / "config.json"
    before = config.read_bytes()
    other = run_cli(*args, "--resume", "--total-steps", "600", "--alpha", "0.1")
    assert other.returncode == 2
    assert "alpha is 0.2 in the checkpoint, 0.1 now" in other.stderr
    assert len(other.stderr.strip().splitlines()) == 1
    assert config.read_bytes() == before  # never rewritten with what it did not train with
    threads = run_cli(*args, "--resume", "--total-steps", "600", "--threads", "2")
    assert threads.returncode == 0, threads.stderr
    saved = json.loads(config.read_text())
    assert saved["alpha"] == 0.2 and saved["total_steps"] == 600
    assert saved["launches"][-1]["changed"] == {"resume": True, "threads": 2, "total_steps": 600}
    note = run_cli(*args, "--resume", "--total-steps", "600", "--gamma", "0.9")
    assert note.returncode == 0
    assert "already finished (made with other settings: --gamma 0.99 on disk, 0.9 now)" in (
        note.stdout
    )


# -- one writer ----------------------------------------------------------------------------
def test_resume_beside_a_training_run_is_refused(tmp_path: Path) -> None:
    root = tmp_path / "runs"
    args = [*QUICK, "--logdir", str(root), "--total-steps", "2000"]
    first = _popen(*args)
    try:
        _wait_for(_run_dir(root) / "progress.csv")
        second = run_cli(*args, "--resume")
        assert second.returncode == 2
        assert f"run {_run_dir(root)} is in use by pid {first.pid} on host" in second.stderr
        assert len(second.stderr.strip().splitlines()) == 1
        _wait_for(_run_dir(root) / "policy_best.pt")
        final = _evaluate(_run_dir(root), "--weights", "final")
        assert final.returncode == 2 and "is training (pid" in final.stderr
        best = _evaluate(_run_dir(root), "--weights", "best")
        assert best.returncode == 0, best.stderr
        assert "is training" in best.stdout and "policy_best.pt as it stands now" in best.stdout
    finally:
        first.wait(timeout=300)
    assert first.returncode == 0
    steps = [int(r["env_step"]) for r in read_progress(_run_dir(root) / "progress.csv")]
    assert steps == sorted(set(steps)) and steps[-1] == 2000  # strictly increasing
    assert len(json.loads((_run_dir(root) / "config.json").read_text())["launches"]) == 1


def test_kill_9_leaves_no_stale_lock(tmp_path: Path) -> None:
    root = tmp_path / "runs"
    args = [*QUICK, "--logdir", str(root), "--total-steps", "2000"]
    first = _popen(*args)
    _wait_for(_run_dir(root) / "checkpoint.pt")
    os.kill(first.pid, signal.SIGKILL)
    first.wait()
    assert (_run_dir(root) / LOCK).exists()
    resumed = run_cli(*args, "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert "resumed" in resumed.stdout


def test_a_group_with_one_member_held_takes_nothing(tmp_path: Path) -> None:
    root = tmp_path / "runs"
    # seed 1 trains long enough to be held while the group starts (killed afterwards)
    held_args = [*TINY, "--dist", "beta_omt", "--seed", "1", "--total-steps", "100000"]
    held = _popen(*held_args, "--logdir", str(root))
    try:
        _wait_for(_run_dir(root, 1) / "config.json")
        group = run_cli(*TINY, "--dist", "beta_omt", "--seeds", "0", "1", "--logdir", str(root))
        assert group.returncode == 2 and "seed_1 is in use by pid" in group.stderr
        assert not _run_dir(root, 0).exists()  # seed 0 was neither made nor locked
    finally:
        held.kill()
        held.wait(timeout=60)


def test_a_second_sweep_on_the_same_logdir_is_refused(tmp_path: Path) -> None:
    root = tmp_path / "runs"
    grid = ["--tasks", "Hopper-v4", "--dists", "beta_omt", "--seeds", "0", "--logdir", str(root)]
    flags = ["--", *SWEEP_FLAGS, "--total-steps", "2000"]
    env = {**os.environ, "PYTHON": sys.executable, "TF_CPP_MIN_LOG_LEVEL": "3"}
    first = subprocess.Popen(
        ["bash", str(ROOT / "run_all.sh"), *grid, *flags],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        _wait_for(_run_dir(root) / "progress.csv")
        second = _sweep(*grid, *flags)
        assert second.returncode == 2
        assert "sweep: error: run" in second.stderr and "is in use by pid" in second.stderr
    finally:
        first.wait(timeout=300)
    assert first.returncode == 0
