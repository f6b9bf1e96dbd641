"""Runs that survive being killed, diverging and bad checkpoints (checkpoint/resume)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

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


def test_sigkill_mid_epoch_then_resume(tmp_path: Path, reference: Path) -> None:
    d = _dir(tmp_path)
    env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3"}
    cmd = [sys.executable, str(ROOT / "mujoco_sac.py"), *LONG, "--logdir", str(tmp_path)]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    deadline = time.time() + 240
    while time.time() < deadline:  # wait for the evaluation at step 600, then kill mid-epoch
        if (d / "progress.csv").exists() and len(read_progress(d / "progress.csv")) >= 3:
            break
        time.sleep(0.2)
    time.sleep(1.0)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_rows = read_progress(d / "progress.csv")
    assert 3 <= len(killed_rows) < len(STEPS), "kill landed outside the run"
    assert not (d / "result.json").exists()

    again = run_cli(*LONG, "--logdir", str(tmp_path))
    assert again.returncode == 2 and "--resume" in again.stderr  # no silent restart

    resumed = run_cli(*LONG, "--logdir", str(tmp_path), "--resume")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "resumed" in resumed.stdout
    rows = _check_complete(d)
    ref_rows = read_progress(reference / "progress.csv")
    n_before = len(killed_rows)
    assert without_time(rows[:n_before]) == without_time(ref_rows[:n_before])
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
    _check_complete(d)
    assert json.loads((d / "result.json").read_text())["refill_steps"] == 200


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
    names = {p.name for p in reference.iterdir() if not p.name.startswith("events.out")}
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
