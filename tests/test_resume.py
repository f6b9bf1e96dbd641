"""Runs that survive being killed, diverging and bad checkpoints (checkpoint/resume)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from harness.checkpoint import FAULT_ENV
from tests.helpers import ROOT, TINY, read_progress, run_cli, without_time

LONG = [*TINY, "--total-steps", "1400", "--dist", "beta_omt"]  # 6 epochs after the warm-up
STEPS = list(range(200, 1401, 200))


def _dir(root: Path, variant: str = "beta_omt") -> Path:
    return root / "Hopper-v4" / variant / "seed_0"


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An uninterrupted run to compare against."""
    root = tmp_path_factory.mktemp("ref")
    proc = run_cli(*LONG, "--logdir", str(root))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return _dir(root)


def _check_complete(d: Path) -> list[dict[str, str]]:
    rows = read_progress(d / "progress.csv")
    assert [int(r["env_step"]) for r in rows] == STEPS  # each evaluation exactly once
    result = json.loads((d / "result.json").read_text())
    assert result["status"] == "finished" and result["final_env_step"] == 1400
    assert (d / "policy_final.pt").is_file()
    assert not [p for p in d.iterdir() if p.name.startswith(".tmp-")]
    return rows


KILL_AT_DRAW = 500
"""The mid-epoch SIGKILL: at the 500th mini-batch draw, i.e. the update of env step 700 (one
update per env step after the 200 warm-up steps), between the checkpoints at 600 and 800."""

KILLED_AT_DRAW = """
import os, signal, sys
sys.modules.setdefault("ray", None)  # as mujoco_sac.main: no Ray import
from tianshou.data import ReplayBuffer
original, draws = ReplayBuffer.sample_indices, [0]
def sample_indices(self, batch_size):
    if batch_size:  # 0 asks for every index (Tianshou's NaN scan): no draw
        draws[0] += 1
        if draws[0] == int(os.environ["KILL_AT_DRAW"]):
            print(f"SIGKILL at draw {draws[0]}, {len(self)} transitions", file=sys.stderr)
            sys.stderr.flush()
            os.kill(os.getpid(), signal.SIGKILL)
    return original(self, batch_size)
ReplayBuffer.sample_indices = sample_indices
import mujoco_sac
sys.exit(mujoco_sac.main(sys.argv[1:]))
"""
"""``mujoco_sac.py`` that SIGKILLs itself as it draws its ``KILL_AT_DRAW``-th mini-batch
(``ReplayBuffer.sample_indices``, once per update: ``tests/test_engine.py`` counts the same
draws), so the kill lands at the same update of every run, whatever the machine's speed."""


def test_sigkill_mid_epoch_then_resume(tmp_path: Path, reference: Path) -> None:
    """SIGKILL in the middle of the fourth epoch (the update of env step 700, see
    :data:`KILL_AT_DRAW`): the rows up to 600 are the reference run's, the checkpoint at 600
    is whole; a restart without --resume is refused, and --resume re-simulates the envs to env
    step 600, continues from there and completes every evaluation exactly once, every row the
    uninterrupted run's."""
    d = _dir(tmp_path)
    env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3", "KILL_AT_DRAW": str(KILL_AT_DRAW)}
    cmd = [sys.executable, "-c", KILLED_AT_DRAW, *LONG, "--logdir", str(tmp_path)]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-3000:]  # the draw was reached
    assert f"SIGKILL at draw {KILL_AT_DRAW}, 700 transitions" in proc.stderr  # at env step 700
    killed_rows = read_progress(d / "progress.csv")
    assert [int(r["env_step"]) for r in killed_rows] == STEPS[:3]
    assert [int(r["update_step"]) for r in killed_rows] == [0, 200, 400]
    assert without_time(killed_rows) == without_time(read_progress(reference / "progress.csv"))[:3]
    assert (d / "checkpoint.pt").is_file() and not list(d.glob(".tmp-*"))  # not mid-checkpoint
    assert len(list((d / "buffer").glob("chunk_*.pt"))) == 3  # the chunks of 200, 400, 600
    assert not (d / "result.json").exists()

    again = run_cli(*LONG, "--logdir", str(tmp_path))
    assert again.returncode == 2 and "--resume" in again.stderr  # no silent restart

    resumed = run_cli(*LONG, "--logdir", str(tmp_path), "--resume")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "resumed" in resumed.stdout and "at env step 600 " in resumed.stdout
    assert "resume: seed 0: envs re-simulated through 600 env steps (exact)" in resumed.stdout
    rows = _check_complete(d)
    assert without_time(rows[:3]) == without_time(killed_rows)  # nothing rewritten
    # Exact resume: the epochs after the resume are the uninterrupted run's too.
    assert without_time(rows) == without_time(read_progress(reference / "progress.csv"))
    assert json.loads((d / "result.json").read_text())["inexact_resumes"] == 0
    config = json.loads((d / "config.json").read_text())
    assert len(config["launches"]) == 2


def test_kill_during_checkpoint_write_resumes_from_previous(tmp_path: Path) -> None:
    d = _dir(tmp_path)
    # Checkpoint 1 follows the warm-up; die halfway through writing checkpoint 3 (step 600).
    proc = run_cli(*LONG, "--logdir", str(tmp_path), env={FAULT_ENV: "3"})
    assert proc.returncode == -signal.SIGKILL
    assert [int(r["env_step"]) for r in read_progress(d / "progress.csv")] == STEPS[:3]
    assert list(d.glob(".tmp-*checkpoint.pt")), "expected a torn temporary checkpoint"
    assert len(list((d / "buffer").glob("chunk_*.pt"))) == 3  # chunk of the torn checkpoint

    resumed = run_cli(*LONG, "--logdir", str(tmp_path), "--resume")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "resumed" in resumed.stdout and "env step 400" in resumed.stdout
    assert "envs re-simulated through 400 env steps (exact)" in resumed.stdout
    _check_complete(d)


def test_resume_without_buffer_checkpoint_refills(tmp_path: Path) -> None:
    d = _dir(tmp_path)
    args = [*LONG, "--logdir", str(tmp_path), "--no-checkpoint-buffer"]
    proc = run_cli(*args, env={FAULT_ENV: "3"})
    assert proc.returncode == -signal.SIGKILL
    assert not (d / "buffer").exists()
    resumed = run_cli(*args, "--resume")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "refilling" in resumed.stdout
    assert "resume: seed 0: not re-simulated: the train env" in resumed.stdout  # no buffer
    _check_complete(d)
    result = json.loads((d / "result.json").read_text())
    assert result["refill_steps"] == 200 and result["inexact_resumes"] == 1


def test_divergence_stops_with_exit_3_and_keeps_checkpoint(tmp_path: Path) -> None:
    args = [*LONG, "--logdir", str(tmp_path), "--ablation", "no_clip"]
    proc = run_cli(*args, "--actor-lr", "1e30", "--critic-lr", "1e30")
    assert proc.returncode == 3, proc.stderr[-3000:]
    assert "diverged at env step" in proc.stderr and "non-finite" in proc.stderr
    d = _dir(tmp_path, "beta_omt-no_clip")
    result = json.loads((d / "result.json").read_text())
    assert result["status"] == "diverged" and result["last_step"] >= 200
    assert "non-finite" in result["reason"]
    assert (d / "checkpoint.pt").is_file()


def test_reference_divergence_keeps_the_last_good_checkpoint(tmp_path: Path) -> None:
    """On ``--reference-update`` Tianshou's update has applied the failing step when the
    divergence is seen: the checkpoint stays the one of the last epoch boundary, finite."""
    args = [*TINY, "--reference-update", "--logdir", str(tmp_path), "--ablation", "no_clip"]
    proc = run_cli(*args, "--actor-lr", "1e30", "--critic-lr", "1e30")
    assert proc.returncode == 3, proc.stderr[-3000:]
    d = _dir(tmp_path, "beta_omt-no_clip")
    result = json.loads((d / "result.json").read_text())
    assert result["status"] == "diverged"
    state = torch.load(d / "checkpoint.pt", weights_only=False)
    assert state["members"][0]["status"] == "running"
    assert state["counters"]["env_step"] <= result["last_step"]
    assert state["counters"]["env_step"] % 200 == 0  # an epoch boundary of TINY
    weights = state["model"]["algorithm"]
    assert all(bool(torch.isfinite(v).all()) for v in weights.values() if torch.is_tensor(v))


def test_unreadable_and_mismatched_checkpoints_exit_2(tmp_path: Path) -> None:
    d = _dir(tmp_path)
    proc = run_cli(*LONG, "--logdir", str(tmp_path), env={FAULT_ENV: "2"})
    assert proc.returncode == -signal.SIGKILL
    mismatch = run_cli(*LONG, "--logdir", str(tmp_path), "--resume", "--hidden-sizes", "8", "8")
    assert mismatch.returncode == 2 and "checkpoint mismatch: hidden_sizes" in mismatch.stderr
    before = (d / "progress.csv").read_bytes()
    (d / "checkpoint.pt").write_bytes(b"not a checkpoint")
    bad = run_cli(*LONG, "--logdir", str(tmp_path), "--resume")
    assert bad.returncode == 2 and "unreadable checkpoint" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    assert (d / "progress.csv").read_bytes() == before  # nothing overwritten


def test_reference_path_resumes_through_the_same_checkpoints(tmp_path: Path) -> None:
    """``--reference-update`` killed mid-checkpoint resumes from the previous one (the shared
    checkpoint format and refusals); the engine refuses the other path's checkpoint."""
    d = _dir(tmp_path)
    args = [*TINY, "--reference-update", "--logdir", str(tmp_path)]
    assert run_cli(*args, env={FAULT_ENV: "3"}).returncode == -signal.SIGKILL
    other = run_cli(*TINY, "--logdir", str(tmp_path), "--resume")
    assert other.returncode == 2 and "written by the reference path" in other.stderr
    proc = run_cli(*args, "--resume")
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = read_progress(d / "progress.csv")
    assert [int(r["env_step"]) for r in rows] == [200, 400, 600]
    result = json.loads((d / "result.json").read_text())
    assert result["status"] == "finished" and result["last_step"] == 600
    assert json.loads((d / "config.json").read_text())["reference_update"] is True
    assert not (d / "checkpoint.pt").exists() and not (d / "buffer").exists()


def test_finished_run_drops_its_buffer_unless_kept(tmp_path: Path, reference: Path) -> None:
    """A finished run keeps weights, progress, result, config and events only; continuing it
    to more steps is refused with one line. With ``--keep-buffer`` it continues."""
    names = {p.name for p in reference.iterdir() if not p.name.startswith(("events.out", ".lock"))}
    assert names == {"config.json", "progress.csv", "result.json", "policy_best.pt"} | {
        "policy_final.pt"
    }
    more = [*LONG, "--total-steps", "1800", "--logdir", str(reference.parents[2]), "--resume"]
    refused = run_cli(*more)
    assert refused.returncode == 2 and "--keep-buffer" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1

    d = _dir(tmp_path)
    kept = run_cli(*LONG, "--logdir", str(tmp_path), "--keep-buffer")
    assert kept.returncode == 0, kept.stderr[-3000:]
    assert (d / "checkpoint.pt").is_file() and len(list((d / "buffer").glob("chunk_*"))) == 7
    assert json.loads((d / "result.json").read_text())["buffer_kept"] is True
    first = read_progress(d / "progress.csv")
    cont = run_cli(*LONG, "--total-steps", "1800", "--logdir", str(tmp_path), "--resume")
    assert cont.returncode == 0, cont.stderr[-3000:]
    assert "resumed" in cont.stdout and "env step 1400" in cont.stdout
    rows = read_progress(d / "progress.csv")
    assert without_time(rows[: len(first)]) == without_time(first)
    assert [int(r["env_step"]) for r in rows[len(first) :]] == [1600, 1800]
    result = json.loads((d / "result.json").read_text())
    assert result["status"] == "finished" and result["last_step"] == 1800
    assert not (d / "checkpoint.pt").exists() and not (d / "buffer").exists()  # not kept now
