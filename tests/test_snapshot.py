"""Snapshots (:mod:`harness.snapshot`): what they keep at each precision, a resume from one
where ``checkpoint.pt`` and the buffers are gone, and the campaign runner's own snapshot and
resume in a scratch repository whose ignored files are deleted mid-group."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from harness import checkpoint as ckpt
from harness import snapshot
from tests.helpers import ROOT, TINY, read_progress, run_cli, without_time

GROUP = [*TINY, "--dist", "beta_omt", "--seeds", "0", "1", "--total-steps", "1000"]
KILL_AT_THIRD = {ckpt.FAULT_ENV: "3"}  # start (200), 400, then killed writing 600's


def _run_dir(root: Path, seed: int) -> Path:
    return root / "Hopper-v4" / "beta_omt" / f"seed_{seed}"


def _drop_ignored(root: Path) -> None:
    """What a new machine lacks: the checkpoint and the buffer chunks."""
    for seed in (0, 1):
        d = _run_dir(root, seed)
        shutil.rmtree(d / ckpt.BUFFER_DIR, ignore_errors=True)
        if (d / ckpt.CHECKPOINT).exists():
            (d / ckpt.CHECKPOINT).unlink()


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("whole")
    proc = run_cli(*GROUP, "--logdir", str(root))
    assert proc.returncode == 0, proc.stderr
    return root


def test_precisions_keep_what_they_say(uninterrupted: Path, tmp_path: Path) -> None:
    root = tmp_path / "runs"
    proc = run_cli(*GROUP, "--logdir", str(root), "--keep-buffer")
    assert proc.returncode == 0, proc.stderr
    path = _run_dir(root, 0) / ckpt.CHECKPOINT
    state = ckpt.load(str(path))
    snapshot.make(str(path), str(tmp_path / "fp32.pt.xz"), "fp32")
    snapshot.make(str(path), str(tmp_path / "bf16.pt.xz"), "bf16")
    full, small = (
        snapshot.load(str(tmp_path / "fp32.pt.xz")),
        snapshot.load(str(tmp_path / "bf16.pt.xz")),
    )
    assert (tmp_path / "bf16.pt.xz").stat().st_size < (tmp_path / "fp32.pt.xz").stat().st_size
    group, g32, g16 = state["model"]["group"], full["model"]["group"], small["model"]["group"]
    for key, value in group.items():
        assert torch.equal(g32[key], value)  # fp32: every bit
        if value.is_floating_point() and "_target." not in key:
            assert g16[key].dtype == torch.float32
            torch.testing.assert_close(g16[key], value, rtol=2**-8, atol=1e-6)
    critic, target = group["critic1.2"], group["critic1_target.2"]
    assert not torch.equal(critic, target)
    # the target goes as a difference from its critic: its error is the critic's rounding
    assert (g16["critic1_target.2"] - target).abs().max() <= (critic.abs().max() * 2**-8)
    adam = small["model"]["optim"]["critic"]["state"][0]
    assert not adam["exp_avg"].any()  # the first moment restarts from zero
    torch.testing.assert_close(
        adam["exp_avg_sq"], state["model"]["optim"]["critic"]["state"][0]["exp_avg_sq"],
        rtol=2**-8, atol=0,
    )  # fmt: skip
    assert all(m["chunks"] is None for m in small["members"])
    assert small["counters"] == state["counters"]


def test_resume_from_a_snapshot_without_checkpoint(uninterrupted: Path, tmp_path: Path) -> None:
    root = tmp_path / "runs"
    args = [*GROUP, "--logdir", str(root), "--snapshot-every", "400"]
    killed = run_cli(*args, env=KILL_AT_THIRD)
    assert killed.returncode != 0
    snap = _run_dir(root, 0) / snapshot.SNAPSHOT
    assert snap.exists()
    _drop_ignored(root)
    resumed = run_cli(*args, "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert f"from {snapshot.SNAPSHOT} at env step 400" in resumed.stdout
    for seed in (0, 1):
        result = json.loads((_run_dir(root, seed) / "result.json").read_text())
        assert result["status"] == "finished" and result["last_step"] == 1000
        assert result["snapshot_resumes"] == [
            {"env_step": 400, "buffer_size": 200, "precision": "fp32"}
        ]  # the buffer refilled with --start-steps draws of the restored policy
        rows = read_progress(_run_dir(root, seed) / "progress.csv")
        whole = read_progress(_run_dir(uninterrupted, seed) / "progress.csv")
        assert [int(r["env_step"]) for r in rows] == [200, 400, 600, 800, 1000]
        assert without_time(rows[:2]) == without_time(whole[:2])  # up to the snapshot
    assert not snap.exists()  # a finished run keeps no snapshot


def test_bad_snapshot_is_one_line(tmp_path: Path) -> None:
    root = tmp_path / "runs"
    args = [*GROUP, "--logdir", str(root), "--snapshot-every", "200"]
    assert run_cli(*args, env=KILL_AT_THIRD).returncode != 0
    _drop_ignored(root)
    (_run_dir(root, 0) / snapshot.SNAPSHOT).write_bytes(b"not xz")
    proc = run_cli(*args, "--resume")
    assert proc.returncode == 2 and "unreadable snapshot" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def _git(repo: Path, *args: str) -> str:
    out = subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True)
    return out.stdout.decode().strip()


def _scratch_project(tmp_path: Path) -> Path:
    """The project's tracked files (as they are in the working tree) in a new repository."""
    repo = tmp_path / "repo"
    files = _git(ROOT, "ls-files", "--cached", "--others", "--exclude-standard").splitlines()
    for rel in files:
        if rel.startswith("results/") or not (ROOT / rel).is_file():
            continue
        (repo / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, repo / rel)
    _git(repo.parent, "init", "-q", "-b", "main", str(repo))
    _git(repo, "config", "user.email", "test@example.com")
    _git(repo, "config", "user.name", "test")
    _git(repo, "add", ".")
    _git(repo, "commit", "-q", "-m", "the project")
    return repo


def _campaign(repo: Path, command: str, env: dict | None = None) -> subprocess.CompletedProcess:
    environ = {**os.environ, "CAMPAIGN_POLL_S": "0.5", "TF_CPP_MIN_LOG_LEVEL": "3", **(env or {})}
    folder = str(repo / "results" / "scratch")
    return subprocess.run(
        [sys.executable, "-m", "campaign", command, folder],
        cwd=ROOT,
        env=environ,
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_campaign_resumes_from_its_snapshot_on_a_new_machine(tmp_path: Path) -> None:
    repo = _scratch_project(tmp_path)
    here = repo / "results" / "scratch"
    here.mkdir(parents=True)
    flags = ", ".join(f'"{f}"' for f in [*TINY[2:], "--total-steps", "1000"])
    (here / "campaign.toml").write_text(
        f'pinned = "{_git(repo, "rev-parse", "HEAD")}"\njobs = 1\nthreads = 1\nseeds = [0, 1]\n'
        f'[[groups]]\ntasks = ["Hopper-v4"]\ndists = ["beta_omt"]\nflags = [{flags}]\n'
        'snapshot = true\n[snapshots]\nprecision = "bf16"\nbudget_mb = 10\n'
    )
    _git(repo, "add", ".")
    _git(repo, "commit", "-q", "-m", "the scratch campaign")
    cut = _campaign(repo, "run", KILL_AT_THIRD)  # the session ends mid-group
    assert cut.returncode == 0, cut.stderr
    saved = _campaign(repo, "save")
    assert saved.returncode == 0, saved.stderr
    runs = here / "runs" / "Hopper-v4" / "beta_omt"
    committed = _git(repo, "ls-files", str(runs)).splitlines()
    assert sorted(Path(f).name for f in committed) == sorted(
        ["config.json", "progress.csv"] * 2 + [snapshot.SNAPSHOT]
    )
    _git(repo, "clean", "-fdqX", str(here))  # a new machine: only what is committed
    assert not (runs / "seed_0" / ckpt.CHECKPOINT).exists()
    done = _campaign(repo, "run")
    assert done.returncode == 0, done.stderr
    for seed in (0, 1):
        result = json.loads((runs / f"seed_{seed}" / "result.json").read_text())
        assert result["status"] == "finished" and result["last_step"] == 1000
        assert result["snapshot_resumes"] == [
            {"env_step": 400, "buffer_size": 200, "precision": "bf16"}
        ]
    assert _git(repo, "status", "--porcelain", str(here)) == ""
    final = _git(repo, "ls-files", str(runs)).splitlines()
    assert snapshot.SNAPSHOT not in {Path(f).name for f in final}  # removed once it ended
    assert "Hopper-v4/beta_omt (commit" in _git(repo, "log", "-1", "--format=%s")
